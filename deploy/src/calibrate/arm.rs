//! `bgbg calibrate arm ARM`: the arm's base in the table frame and its tool
//! tag's offset, from joint poses the arm visits. The poses are chosen
//! here ([`super::poses`]); each is sent to the arm's bridge as joint
//! targets (`bgbg.JointTarget`, 20 a second) until the measured joints
//! (`<prefix>/arm/<arm>/joints`) settle, the camera's frames of the tool
//! tag are taken there, and the hand-eye problem `A = Z B X` is solved
//! (`tag_filter::calibrate::hand_eye`). The bridge's own safety applies
//! throughout (joint limits, clearance, e-stop); Ctrl-C stops sending and
//! the bridge's watchdog holds the arm. At the end the arm is sent back to
//! the joints it started at.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use bus::{JointStateMsg, JointTarget, Keys, Node, Queue, Role, TypedPublisher, TypedSubscriber};
use kinova_bridge::gen3::{ArmModel, Joints, DOF};
use nalgebra::Isometry3;
use tag_filter::calibrate::hand_eye::{solve_hand_eye, HandEyeFit, HandEyeSample};
use tag_filter::calibrate::FitOptions;
use tag_filter::camera::Intrinsics;
use world_state::scenario::{CalibrationUpdates, MountUpdate};
use world_state::{ArmSpec, CameraSpec, Scenario, ToolTagSpec};

use super::frames::FrameFeed;
use super::poses::{choose_poses, PoseOptions, PoseProblem};
use super::{change, show_pose, show_sigma, OutputArgs};
use crate::cell::join_as_tool;

/// Options of `bgbg calibrate arm`.
#[derive(Debug, Clone, clap::Args)]
pub struct ArmArgs {
    /// The arm (its name in the scenario).
    pub arm: String,
    /// The scenario, the output and the cell.
    #[command(flatten)]
    pub output: OutputArgs,
    /// Joint poses to visit (at least 3).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(3..=100))]
    pub poses: u32,
    /// Frames of the tool tag taken at each pose.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub frames: u32,
    /// The camera that sees the tool tag (default: the fixed camera that
    /// sees it at the most candidate poses).
    #[arg(long)]
    pub camera: Option<String>,
    /// Give up on reaching a pose after this many seconds (wall clock) and
    /// go on to the next.
    #[arg(long, default_value_t = 30.0)]
    pub pose_timeout: f64,
}

/// Joint targets go out this often.
const SEND_PERIOD: Duration = Duration::from_millis(50);

/// Joints within this of the target (rad) have arrived ...
const ARRIVED_RAD: f64 = 2e-3;
/// ... and joints slower than this (rad/s) are at rest ...
const AT_REST_RAD_S: f64 = 5e-3;
/// ... for this long: settled. An arm that stopped short (the bridge held
/// it for clearance) settles after [`STOPPED_S`] at rest.
const SETTLE_S: f64 = 0.3;
/// See [`SETTLE_S`].
const STOPPED_S: f64 = 1.5;

/// How long to wait for the arm's first joints.
const JOINTS_WAIT: Duration = Duration::from_secs(10);

/// The arm, its mount and its tool tag.
fn arm_of<'a>(scenario: &'a Scenario, name: &str) -> Result<(&'a ArmSpec, &'a ToolTagSpec)> {
    let arm = scenario
        .arms
        .iter()
        .find(|a| a.name == name)
        .with_context(|| {
            let known: Vec<&str> = scenario.arms.iter().map(|a| a.name.as_str()).collect();
            format!(
                "no arm `{name}` in the scenario (it has: {})",
                known.join(", ")
            )
        })?;
    let mount = arm.mount.as_ref().with_context(|| {
        format!("arm `{name}` has no [arm.mount]: only a mounted arm (a Gen3) can be calibrated")
    })?;
    let tag = mount.tool_tag.as_ref().with_context(|| {
        format!(
            "arm `{name}` carries no tool tag: add `tool_tag = {{ id, size, offset }}` to its \
             [arm.mount] (docs/scenarios.md)"
        )
    })?;
    Ok((arm, tag))
}

/// Refuse while an agent runs for the arm (it would send hand targets that
/// take over from the joint targets), or when the bridge is not on a
/// joint-space backend.
async fn check_cell(node: &Node, keys: &Keys, arm: &str) -> Result<()> {
    let alive = keys.alive(Role::Arm, arm);
    let replies = node
        .session()
        .liveliness()
        .get(&alive)
        .timeout(Duration::from_millis(500))
        .await
        .map_err(|e| anyhow::anyhow!("liveliness query {alive}: {e}"))?;
    if replies.recv_async().await.is_ok() {
        bail!(
            "an agent is running for arm `{arm}` ({alive}): its hand targets would take over \
             from the calibration's joint targets. Stop it, or start the cell for calibration \
             (`bgbg launch --calibration`)"
        );
    }
    let statuses = crate::cell::statuses(node.session(), keys, Duration::from_millis(500))
        .await
        .unwrap_or_default();
    let key = keys.status(Role::Bridge, arm);
    if let Some((_, text)) = statuses.iter().find(|(k, _)| *k == key) {
        let backend = serde_json::from_str::<serde_json::Value>(text)
            .ok()
            .and_then(|v| v.get("backend").and_then(|b| b.as_str()).map(str::to_owned));
        if backend.as_deref() == Some("sim-point") {
            bail!(
                "arm `{arm}`'s bridge drives a point hand (`sim-point`): calibrating a base needs \
                 a joint-space backend (sim-gen3 or ros2; the scenario's [arm.mount])"
            );
        }
    }
    Ok(())
}

/// The arm's joints as measured, with velocities.
async fn joints(sub: &TypedSubscriber<JointStateMsg>, arm: &str) -> Result<JointStateMsg> {
    let msg = tokio::time::timeout(JOINTS_WAIT, sub.recv())
        .await
        .ok()
        .flatten()
        .with_context(|| {
            format!(
                "no joints from arm `{arm}`'s bridge for {} s: is it running, on a joint-space \
                 backend (sim-gen3, ros2)?",
                JOINTS_WAIT.as_secs()
            )
        })?;
    if msg.position.len() != DOF || msg.velocity.len() != DOF {
        bail!("arm `{arm}`'s joints are {}, not {DOF}", msg.position.len());
    }
    Ok(msg)
}

fn as_joints(v: &[f64]) -> Joints {
    Joints::from_iterator(v.iter().copied())
}

/// Sends joint targets and watches the joints.
struct Driver {
    arm: String,
    id: u16,
    targets: TypedPublisher<JointTarget>,
    joints: TypedSubscriber<JointStateMsg>,
    seq: u64,
}

/// Where a move ended.
#[derive(Debug, Clone, Copy)]
struct Settled {
    q: Joints,
    at_us: u64,
    arrived: bool,
}

impl Driver {
    async fn send(&mut self, q: &Joints) -> Result<()> {
        self.seq += 1;
        let msg = JointTarget {
            arm: self.id,
            seq: self.seq,
            stamp_us: bus::now_us(),
            position: q.iter().copied().collect(),
        };
        self.targets
            .put(&msg)
            .await
            .map_err(|e| anyhow::anyhow!("publish joint target: {e}"))
    }

    /// Send `q` until the measured joints settle (arrived, or stopped
    /// short); `None` after `timeout`.
    async fn go_to(&mut self, q: &Joints, timeout: Duration) -> Result<Option<Settled>> {
        let start = Instant::now();
        let mut tick = tokio::time::interval(SEND_PERIOD);
        let mut rest_since: Option<Instant> = None;
        let mut last: Option<Joints> = None;
        while start.elapsed() < timeout {
            tick.tick().await;
            self.send(q).await?;
            let m = joints(&self.joints, &self.arm).await?;
            let here = as_joints(&m.position);
            let still = as_joints(&m.velocity).amax() <= AT_REST_RAD_S
                && last.is_none_or(|l| (l - here).amax() < 1e-4);
            last = Some(here);
            rest_since = if still {
                rest_since.or(Some(Instant::now()))
            } else {
                None
            };
            let arrived = (here - q).amax() <= ARRIVED_RAD;
            let held = rest_since.map_or(0.0, |t| t.elapsed().as_secs_f64());
            if (arrived && held >= SETTLE_S) || held >= STOPPED_S {
                return Ok(Some(Settled {
                    q: here,
                    at_us: bus::now_us(),
                    arrived,
                }));
            }
        }
        Ok(None)
    }
}

/// The camera the tool tag is seen by: the one named, else the fixed
/// camera that sees it at the most candidate poses around `seed`.
fn camera_for<'a>(
    scenario: &'a Scenario,
    named: Option<&str>,
    problem: impl Fn(&CameraSpec, &Intrinsics) -> usize,
) -> Result<(&'a CameraSpec, Intrinsics)> {
    let cams = &scenario.perception.cameras;
    if let Some(n) = named {
        let c = cams
            .iter()
            .find(|c| c.name == n)
            .with_context(|| format!("no camera `{n}` in the scenario"))?;
        if c.head.is_some() {
            bail!("camera `{n}` sits on a head: use a fixed camera");
        }
        return Ok((c, Intrinsics::of_camera(c)?));
    }
    let mut best: Option<(usize, &CameraSpec, Intrinsics)> = None;
    for c in cams.iter().filter(|c| c.head.is_none()) {
        let intrinsics = Intrinsics::of_camera(c)?;
        let seen = problem(c, &intrinsics);
        if best.as_ref().is_none_or(|(n, _, _)| seen > *n) {
            best = Some((seen, c, intrinsics));
        }
    }
    best.map(|(_, c, i)| (c, i))
        .context("the scenario has no fixed camera to see the tool tag")
}

/// The poses' problem for `camera`.
fn problem<'a>(
    model: &'a ArmModel,
    base: Isometry3<f64>,
    tag: &ToolTagSpec,
    camera: &CameraSpec,
    intrinsics: &'a Intrinsics,
    table_height: f64,
) -> PoseProblem<'a> {
    PoseProblem {
        model,
        base,
        tag_offset: tag.offset,
        tag_size: tag.size,
        camera: camera.pose,
        intrinsics,
        table_height,
    }
}

fn report(arm: &ArmSpec, tag: &ToolTagSpec, base: &Isometry3<f64>, fit: &HandEyeFit) {
    let (mm, deg) = change(base, &fit.base_in_table);
    let (tmm, tdeg) = change(&tag.offset, &fit.tag_in_tool);
    let s = &fit.sigma_base_translation_m;
    let r = &fit.sigma_base_rotation_deg;
    out!("arm {}: base {}", arm.name, show_pose(&fit.base_in_table));
    out!(
        "  reprojection: rms {:.3} px, max {:.3} px over {} corners of {} poses ({} dropped)",
        fit.rms_px,
        fit.max_px,
        fit.corners_used,
        fit.samples.len(),
        fit.dropped.len()
    );
    out!("  sigma base: {}", show_sigma(s, r));
    for (i, p) in fit.samples.iter().enumerate() {
        out!(
            "  pose {}: rms {:.3} px, tag {:.2} mm / {:.3} deg from Z·B·X",
            i + 1,
            p.rms_px,
            p.position_mm,
            p.angle_deg
        );
    }
    out!(
        "  conditioning: axis spread {:.2}, third axis {:.2}, largest relative rotation {:.0} deg",
        fit.conditioning.axis_spread,
        fit.conditioning.third_axis,
        fit.conditioning.largest_rotation_deg
    );
    out!("  change from the scenario's base: {mm:.1} mm, {deg:.2} deg");
    out!(
        "  tool tag offset found {} ({tmm:.1} mm, {tdeg:.2} deg from the scenario's; not written)",
        show_pose(&fit.tag_in_tool)
    );
}

/// Run `bgbg calibrate arm`.
///
/// # Errors
/// A bad scenario or output; an agent running for the arm; no joints or
/// frames; too few poses seen; a failed solve.
#[allow(clippy::too_many_lines)]
pub async fn calibrate_arm(args: &ArmArgs) -> Result<ExitCode> {
    Keys::check_name(&args.arm)?;
    let (scenario, text) = args.output.load()?;
    let (arm, tag) = arm_of(&scenario, &args.arm)?;
    let base = arm
        .mount
        .as_ref()
        .map_or_else(Isometry3::identity, |m| m.base);
    let model = ArmModel::gen3()?;
    let keys = args.output.cell.keys()?;
    let node = join_as_tool(&keys, &args.output.cell.hub, "calibrate").await?;
    check_cell(&node, &keys, &arm.name).await?;
    let joint_sub = node
        .subscriber::<JointStateMsg>(keys.arm_joints(&arm.name), Queue::Latest(1))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let seed = as_joints(&joints(&joint_sub, &arm.name).await?.position);
    let options = PoseOptions::default();
    let table_height = scenario.sim.table_height;
    let (camera, intrinsics) = camera_for(&scenario, args.camera.as_deref(), |c, i| {
        problem(&model, base, tag, c, i, table_height)
            .candidates(&seed, &options)
            .len()
    })?;
    let poses = choose_poses(
        &problem(&model, base, tag, camera, &intrinsics, table_height),
        &seed,
        args.poses as usize,
        &options,
    )?;
    out!(
        "arm {}: {} joint poses chosen, seen by camera {}",
        arm.name,
        poses.len(),
        camera.name
    );
    let mut feed = FrameFeed::open(&node, &camera.name).await?;
    let mut driver = Driver {
        arm: arm.name.clone(),
        id: arm.id.0,
        targets: node
            .publisher::<JointTarget>(keys.arm_joint_target(&arm.name))
            .await
            .map_err(|e| anyhow::anyhow!("publisher: {e}"))?,
        joints: joint_sub,
        seq: 0,
    };
    let timeout = Duration::from_secs_f64(args.pose_timeout.max(1.0));
    let mut samples = Vec::new();
    let visit = async {
        for (i, pose) in poses.iter().enumerate() {
            let Some(settled) = driver.go_to(&pose.q, timeout).await? else {
                out!(
                    "  pose {}: not settled within {:.0} s, skipped",
                    i + 1,
                    args.pose_timeout
                );
                continue;
            };
            let mut seen = Vec::new();
            let mut after = settled.at_us;
            for _ in 0..args.frames {
                // Keep sending: the arm holds its pose.
                let frame = loop {
                    tokio::select! {
                        f = feed.next_after(after) => break f?,
                        () = tokio::time::sleep(SEND_PERIOD) => driver.send(&pose.q).await?,
                    }
                };
                after = frame.stamp_us;
                seen.extend(frame.tags.into_iter().filter(|t| t.id == tag.id));
            }
            if seen.is_empty() {
                out!("  pose {}: the tool tag was not seen, skipped", i + 1);
                continue;
            }
            if !settled.arrived {
                out!("  pose {}: stopped short of its joints (the bridge held it); used where it stood", i + 1);
            }
            samples.push(HandEyeSample {
                tool_in_base: model.fk(&settled.q),
                frames: seen,
            });
        }
        // Back to where the arm started.
        driver.go_to(&seed, timeout).await?;
        anyhow::Ok(())
    };
    tokio::select! {
        r = visit => r?,
        _ = tokio::signal::ctrl_c() => {
            bail!("interrupted: joint targets stopped; the bridge's watchdog holds the arm");
        }
    }
    let fit = solve_hand_eye(
        &intrinsics,
        &camera.pose,
        tag.id,
        tag.size,
        &samples,
        &FitOptions::default(),
    )
    .with_context(|| format!("arm `{}` from {} poses", arm.name, samples.len()))?;
    report(arm, tag, &base, &fit);
    let updates = CalibrationUpdates {
        mounts: vec![MountUpdate {
            arm: arm.name.clone(),
            base: fit.base_in_table,
            note: format!(
                "by `bgbg calibrate arm`: rms {:.3} px over {} poses seen by camera {}",
                fit.rms_px,
                fit.samples.len(),
                camera.name
            ),
        }],
        ..CalibrationUpdates::default()
    };
    args.output.write(&text, &updates)?;
    Ok(ExitCode::SUCCESS)
}
