//! The `sim-world` process: owns the simulated table, moves hands (and what
//! they grasp) to the poses the bridges report, and publishes what its
//! cameras see: simulated tag detections with noise, dropout and latency
//! (`--camera detections`, the default), or rendered grey frames of the
//! table, parts, tags, the surveyed calibration tags, the tags on the
//! grippers (where the arms' joints put them, [`tool_tags`]) and
//! (optionally) hands (`--camera synthetic`, `docs/perception.md`), exactly
//! where a camera would.
//!
//! The world itself is a pure step ([`SimWorld::tick`], `step.rs`); [`run`]
//! only moves hand states from the bus into it and its detections, frames
//! and status out onto the bus.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Detections, Frame, HandStateMsg, JointStateMsg, Node, Queue, Role};
use clap::{Parser, ValueEnum};
use world_state::Scenario;

use crate::sample_initial_poses;

mod step;
pub mod tool_tags;

pub use step::{Clock, FrameDue, Scene, SimWorld, Tick, TickStatus, WorldError, WorldOptions};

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
    if !(args.frame_hz.is_finite() && args.frame_hz > 0.0) {
        anyhow::bail!("--frame-hz {}: must be positive", args.frame_hz);
    }
    let initial = sample_initial_poses(&scenario, args.seed).context("initial poses")?;
    let options = WorldOptions {
        seed: args.seed,
        camera: args.camera,
        frame_hz: args.frame_hz,
        occlude_hands: args.occlude_hands,
    };
    let mut world = SimWorld::new(scenario, &initial, &options)?;
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::Sim, "table").await?;
    let states = node
        .subscriber::<HandStateMsg>(keys.all_arm_states(), Queue::Fifo(1024))
        .await?;
    // The joints of the arms with a tag on their gripper: the latest of
    // each is where a synthetic frame draws the tag.
    let mut joints = Vec::new();
    for arm in world.tool_tag_arms() {
        joints.push(
            node.subscriber::<JointStateMsg>(keys.arm_joints(arm), Queue::Latest(1))
                .await?,
        );
    }
    let mut detections_pub = Vec::new();
    for spec in world.detection_cameras() {
        detections_pub.push(
            node.publisher::<Detections>(keys.camera_detections(&spec.name))
                .await?,
        );
    }
    let mut frames_pub = Vec::new();
    for spec in world.synthetic_cameras() {
        frames_pub.push(
            node.publisher::<Frame>(keys.camera_image(&spec.name))
                .await?,
        );
    }

    let start = Instant::now();
    let k = args.bus.speed;
    let mut interval = tokio::time::interval(args.bus.period(world.scenario().runtime.camera_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    tracing::info!(
        components = world.scenario().components.len(),
        seed = args.seed,
        "sim world running"
    );
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {}
        }
        let clock = Clock {
            sim_s: start.elapsed().as_secs_f64() * k,
            stamp_us: bus::now_us(),
        };
        for e in world.on_joints(clock.stamp_us, joints.iter().flat_map(|j| j.drain())) {
            node.set_error(e);
        }
        let tick = world.tick(clock, states.drain());
        report(&node, &tick.status);
        if let Some(scene) = &tick.scene {
            for due in &tick.frames {
                // Stamped as it is taken: each frame is published as soon
                // as it is rendered.
                let (Some(frame), Some(publisher)) = (
                    world.render(scene, due, bus::now_us()),
                    frames_pub.get(due.camera),
                ) else {
                    continue;
                };
                if let Err(e) = publisher.put(&frame).await {
                    node.set_error(format!("publish frame: {e}"));
                }
                node.count("frames");
            }
        }
        for (c, detections) in &tick.detections {
            let Some(publisher) = detections_pub.get(*c) else {
                continue;
            };
            if let Err(e) = publisher.put(detections).await {
                node.set_error(format!("publish detections: {e}"));
            }
            node.count("frames");
        }
        node.set_field(
            "total_goal_loss",
            serde_json::json!(tick.status.total_goal_loss),
        );
    }
}

/// A tick's counts and errors into the node's status.
fn report(node: &Node, status: &TickStatus) {
    for _ in 0..status.contested_grasps {
        node.count("contested_grasps");
    }
    for _ in 0..status.disturbances {
        node.count("disturbance");
    }
    for _ in 0..status.unknown_arm_states {
        node.count("unknown_arm_state");
    }
    for e in &status.errors {
        node.set_error(e.clone());
    }
    if status.rejected_hand_poses > 0 {
        tracing::debug!(
            count = status.rejected_hand_poses,
            "hand states with a pose that is not finite, ignored"
        );
    }
}
