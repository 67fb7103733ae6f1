//! The `sim-world` process: owns the simulated table, moves hands (and what
//! they grasp) to the poses the bridges report, and publishes simulated tag
//! detections with noise, dropout and latency, exactly where a camera would.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Detections, HandStateMsg, Node, Role, Stream, TagDetection, WirePose};
use clap::Parser;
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
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

struct Camera<'a> {
    spec: &'a world_state::CameraSpec,
    publisher: bus::TypedPublisher<Detections>,
    seq: u64,
}

/// Run the simulated world.
///
/// # Errors
/// Bad scenario or no valid initial state, or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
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
    for spec in &scenario.perception.cameras {
        let publisher = node
            .publisher::<Detections>(keys.camera_detections(&spec.name), Stream::Detections)
            .await?;
        cameras.push(Camera {
            spec,
            publisher,
            seq: 0,
        });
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
        for (c, cam) in cameras.iter_mut().enumerate() {
            let camera_inv = cam.spec.pose.inverse();
            let mut tags = Vec::new();
            for tag in &scenario.perception.tags {
                if rng.random::<f64>() < noise.dropout {
                    continue;
                }
                let component = table.poses()[usize::from(tag.component.0)];
                let mut in_table = component * tag.offset;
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

/// A fixed salt so the camera noise stream differs from the initial poses'.
const NOISE_SALT: u64 = 0x5eed_ca3e_0000_0001;
