//! The `sim-world` process: owns the simulated table, moves hands (and what
//! they grasp) to the poses the bridges report, and publishes what its
//! cameras see: simulated tag detections with noise, dropout and latency
//! (`--camera detections`, the default), or rendered grey frames of the
//! table, parts, tags and (optionally) hands (`--camera synthetic`,
//! `docs/perception.md`), exactly where a camera would.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Detections, Frame, HandStateMsg, Node, Role, TagDetection, WirePose};
use clap::{Parser, ValueEnum};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use world_state::{ArmId, Scenario};
use zenoh::handlers::FifoChannel;

use crate::{sample_initial_poses, Table};

/// sim-world: the simulated table and camera of a cell.
#[derive(Debug, Parser)]
#[command(name = "sim-world", version, about)]
pub struct Args {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Seed of the initial poses and of the camera noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// What the cameras publish.
    #[arg(long, value_enum, default_value_t = CameraMode::Detections)]
    pub camera: CameraMode,
    /// Synthetic frames per second of simulated time (rendering costs
    /// about a core at 1280×720 and 10 Hz).
    #[arg(long, default_value_t = 5.0)]
    pub frame_hz: f64,
    /// Draw the hands into synthetic frames (they then hide tags).
    #[arg(long)]
    pub occlude_hands: bool,
    /// The simulated gripper takes a part whose yaw differs from the hand's
    /// by up to this many degrees, turning it into line, as a parallel
    /// gripper's fingers do (`sim.grasp_yaw_tolerance_deg`, replaced).
    #[arg(long)]
    pub grasp_yaw_tolerance_deg: Option<f64>,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// What the cameras of the simulated cell publish.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CameraMode {
    /// Tag poses with noise (`<prefix>/camera/<name>/detections`).
    Detections,
    /// Rendered grey frames (`<prefix>/camera/<name>/image`).
    Synthetic,
}

struct Camera<'a> {
    spec: &'a world_state::CameraSpec,
    /// Its lens: a tag is detected only where the camera sees it.
    intrinsics: tag_filter::camera::Intrinsics,
    publisher: bus::TypedPublisher<Detections>,
    seq: u64,
}

/// A synthetic camera: its renderer and frame publisher.
struct Synthetic<'a> {
    spec: &'a world_state::CameraSpec,
    renderer: tag_filter::render::Renderer,
    publisher: bus::TypedPublisher<Frame>,
    seq: u64,
    /// Simulated time of its next frame, s.
    next_s: f64,
}

/// Run the simulated world.
///
/// # Errors
/// Bad scenario or no valid initial state, or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(deg) = args.grasp_yaw_tolerance_deg {
        if !(deg.is_finite() && (0.0..=45.0).contains(&deg)) {
            anyhow::bail!("--grasp-yaw-tolerance-deg {deg}: must be 0..=45 degrees");
        }
        scenario.sim.grasp_yaw_tolerance_deg = deg;
    }
    let initial = sample_initial_poses(&scenario, args.seed).context("initial poses")?;
    let mut table = Table::new(&scenario, &initial)?;
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::Sim, "table").await?;
    let states = node
        .session()
        .declare_subscriber(keys.all_arm_states())
        .with(FifoChannel::new(1024))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let mut cameras = Vec::new();
    let mut synthetic = Vec::new();
    for spec in &scenario.perception.cameras {
        match args.camera {
            CameraMode::Detections => {
                let intrinsics = tag_filter::camera::Intrinsics::of_camera(spec)
                    .with_context(|| format!("camera {}", spec.name))?;
                let publisher = node
                    .publisher::<Detections>(keys.camera_detections(&spec.name))
                    .await?;
                cameras.push(Camera {
                    spec,
                    intrinsics,
                    publisher,
                    seq: 0,
                });
            }
            CameraMode::Synthetic => {
                let intrinsics = tag_filter::camera::Intrinsics::of_camera(spec)
                    .with_context(|| format!("camera {}", spec.name))?;
                let publisher = node
                    .publisher::<Frame>(keys.camera_image(&spec.name))
                    .await?;
                synthetic.push(Synthetic {
                    spec,
                    renderer: tag_filter::render::Renderer::new(&intrinsics, 1),
                    publisher,
                    seq: 0,
                    next_s: 0.0,
                });
            }
        }
    }
    if !(args.frame_hz.is_finite() && args.frame_hz > 0.0) {
        anyhow::bail!("--frame-hz {}: must be positive", args.frame_hz);
    }
    let bitmaps = scenario
        .perception
        .tags
        .iter()
        .map(|t| tag_filter::apriltag::Family::Tag36h11.bitmap(t.id))
        .collect::<Result<Vec<_>, _>>()
        .context("tag ids of the scenario (tag36h11 has ids 0..587)")?;
    let frame_period_s = 1.0 / args.frame_hz;
    // The cameras take turns through a frame period, not all at once: each
    // frame is rendered and published as soon as it is due, instead of
    // waiting behind the others' renders (six cameras' renders took a
    // quarter of a second in a row, and their frames reached tag-filter
    // together).
    #[allow(clippy::cast_precision_loss)]
    let turn_s = frame_period_s / synthetic.len().max(1) as f64;
    for (k, cam) in synthetic.iter_mut().enumerate() {
        #[allow(clippy::cast_precision_loss)]
        let offset = turn_s * k as f64;
        cam.next_s = offset;
    }
    let noise = scenario.perception.noise;
    let position_noise = Normal::new(0.0, noise.position_m.max(0.0)).context("noise")?;
    let yaw_noise = Normal::new(0.0, noise.yaw_deg.max(0.0).to_radians()).context("noise")?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ NOISE_SALT);
    // Latency is simulated time: it shrinks with --speed like everything else.
    let latency = Duration::from_secs_f64(noise.latency_ms as f64 / 1000.0 / args.bus.speed);
    let mut outbox: VecDeque<(Instant, usize, Detections)> = VecDeque::new();

    let start = Instant::now();
    let k = args.bus.speed;
    let step_s = 1.0 / scenario.runtime.tick_hz;
    let mut disturbances = scenario.disturbances.iter().peekable();
    let mut interval = tokio::time::interval(args.bus.period(scenario.runtime.camera_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    tracing::info!(
        components = scenario.components.len(),
        seed = args.seed,
        "sim world running"
    );
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {}
        }
        // Hands move to what the bridges measure, carrying and pushing.
        while let Ok(Some(sample)) = states.try_recv() {
            let Some(state) = node.decode_sample::<HandStateMsg>(&sample) else {
                continue;
            };
            let Ok(pose) = state.pose.to_isometry("hand") else {
                continue;
            };
            if usize::from(state.arm) >= scenario.arms.len() {
                node.set_error(format!("state of unknown arm {}", state.arm));
                continue;
            }
            let arm = ArmId(state.arm);
            match table.command(arm, &pose, state.gripper_closed) {
                Ok(report) => {
                    if let Some(c) = report.contested {
                        // Two hands on one part: the arms broke the rule.
                        node.count("contested_grasps");
                        node.set_error(format!("hand {arm} closed on {c}, held by another hand"));
                    }
                }
                Err(e) => node.set_error(format!("hand {arm}: {e}")),
            }
        }
        let sim_s = start.elapsed().as_secs_f64() * k;
        while let Some(d) = disturbances.next_if(|d| f64::from(d.step) * step_s <= sim_s) {
            match table.disturb(d.component, &d.pose) {
                Ok(()) => node.count("disturbance"),
                Err(e) => node.set_error(format!("disturbance: {e}")),
            }
        }
        let stamp_us = bus::now_us();
        let reporters = reporting_cameras(&cameras, &scenario, table.poses());
        for (c, cam) in cameras.iter_mut().enumerate() {
            let camera_inv = cam.spec.pose.inverse();
            let mut tags = Vec::new();
            for (t, tag) in scenario.perception.tags.iter().enumerate() {
                let component = table.poses()[usize::from(tag.component.0)];
                let mut in_table = component * tag.offset;
                if !reporters.get(t).is_some_and(|r| r.contains(&c)) {
                    continue;
                }
                if rng.random::<f64>() < noise.dropout {
                    continue;
                }
                let jitter = Vector3::new(
                    position_noise.sample(&mut rng),
                    position_noise.sample(&mut rng),
                    position_noise.sample(&mut rng),
                );
                in_table = Isometry3::from_parts(
                    Translation3::from(in_table.translation.vector + jitter),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_noise.sample(&mut rng))
                        * in_table.rotation,
                );
                tags.push(TagDetection {
                    tag_id: tag.id,
                    pose: WirePose::from_isometry(&(camera_inv * in_table)),
                    quality: 1.0,
                });
            }
            cam.seq += 1;
            outbox.push_back((
                Instant::now() + latency,
                c,
                Detections {
                    seq: cam.seq,
                    stamp_us,
                    tags,
                },
            ));
        }
        if synthetic.iter().any(|c| sim_s >= c.next_s) {
            let scene = tag_filter::render::TableScene {
                parts: table
                    .poses()
                    .iter()
                    .zip(table.specs())
                    .map(|(p, c)| (*p, c.size))
                    .collect(),
                tags: scenario
                    .perception
                    .tags
                    .iter()
                    .zip(&bitmaps)
                    .map(|(t, b)| {
                        let pose = table.poses()[usize::from(t.component.0)] * t.offset;
                        (b.clone(), t.size, pose)
                    })
                    .collect(),
                hands: if args.occlude_hands {
                    table
                        .hands()
                        .iter()
                        .map(|h| {
                            let p = h.pose.translation.vector;
                            let yaw = world_state::yaw_of(&h.pose);
                            (world_state::table_pose(p.x, p.y, p.z + 0.08, yaw), 0.04)
                        })
                        .collect()
                } else {
                    Vec::new()
                },
            };
            for cam in synthetic.iter_mut().filter(|c| sim_s >= c.next_s) {
                while cam.next_s <= sim_s {
                    cam.next_s += frame_period_s;
                }
                let stamp_us = bus::now_us();
                let options = tag_filter::render::RenderOptions {
                    seed: args.seed ^ NOISE_SALT ^ cam.seq,
                    ..tag_filter::render::RenderOptions::default()
                };
                // A head that sweeps is where it is at this frame's
                // simulated time, and the frame says so.
                let (pose, angles) = cam.spec.at(sim_s);
                let image = cam.renderer.render(&scene.quads(&pose), &options);
                cam.seq += 1;
                let frame = Frame {
                    seq: cam.seq,
                    stamp_us,
                    width: cam.spec.width,
                    height: cam.spec.height,
                    pan_tilt: angles,
                    pixels: image.pixels,
                };
                if let Err(e) = cam.publisher.put(&frame).await {
                    node.set_error(format!("publish frame: {e}"));
                }
                node.count("frames");
            }
        }
        while outbox
            .front()
            .is_some_and(|(due, _, _)| *due <= Instant::now())
        {
            if let Some((_, c, frame)) = outbox.pop_front() {
                if let Err(e) = cameras[c].publisher.put(&frame).await {
                    node.set_error(format!("publish detections: {e}"));
                }
                node.count("frames");
            }
        }
        node.set_field(
            "total_goal_loss",
            serde_json::json!(table.total_goal_loss()),
        );
    }
}

/// For each tag of the scenario, the cameras that report it: those that see
/// its whole print (`tag_filter::camera::sees_tag`), so a cell of several
/// cameras reports a tag once, or twice where views overlap; a tag none
/// sees, by the camera nearest it. Simulated detections stand for
/// perception that works, as they did with one camera reporting every tag:
/// a part carried high near the edge of a 1.5 m rig, or held by an arm
/// killed mid-carry, leaves every view, and the survivors would hold
/// forever (the kill test, seed 5). `--camera synthetic` has the blind
/// spots a real rig has.
fn reporting_cameras(
    cameras: &[Camera<'_>],
    scenario: &Scenario,
    poses: &[Isometry3<f64>],
) -> Vec<Vec<usize>> {
    scenario
        .perception
        .tags
        .iter()
        .map(|tag| {
            let Some(component) = poses.get(usize::from(tag.component.0)) else {
                return Vec::new();
            };
            let in_table = component * tag.offset;
            let seen: Vec<usize> = cameras
                .iter()
                .enumerate()
                .filter(|(_, cam)| {
                    tag_filter::camera::sees_tag(
                        &cam.intrinsics,
                        &cam.spec.pose,
                        &in_table,
                        tag.size,
                    )
                })
                .map(|(c, _)| c)
                .collect();
            if !seen.is_empty() {
                return seen;
            }
            let distance = |cam: &Camera<'_>| {
                (cam.spec.pose.translation.vector - in_table.translation.vector).norm()
            };
            cameras
                .iter()
                .enumerate()
                .min_by(|(_, a), (_, b)| distance(a).total_cmp(&distance(b)))
                .map(|(c, _)| vec![c])
                .unwrap_or_default()
        })
        .collect()
}

/// A fixed salt so the camera noise stream differs from the initial poses'.
const NOISE_SALT: u64 = 0x5eed_ca3e_0000_0001;
