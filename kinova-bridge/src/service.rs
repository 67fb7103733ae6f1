//! The `kinova-bridge` process: hand targets from the bus in, set points to
//! the arm backend out, measured hand state back onto the bus.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Gripper, HandStateMsg, HandTarget, Node, Role, Stream, WirePose};
use clap::{Parser, ValueEnum};
use world_state::Scenario;
use zenoh::handlers::FifoChannel;
use zenoh::handlers::RingChannel;
use zenoh::sample::SampleKind;

use crate::bridge::{ArmBackend, Bridge, SimArm};
use crate::tracking::Limits;

/// Which arm backend drives the hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// A simulated arm: first-order tracking with speed and acceleration limits.
    Sim,
}

/// kinova-bridge: turns an arm's hand targets into smooth, limited set points.
#[derive(Debug, Parser)]
#[command(name = "kinova-bridge", version, about)]
pub struct Args {
    /// Arm name (from the scenario).
    #[arg(long)]
    pub arm: String,
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Arm backend.
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: Backend,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Run the bridge until the launcher goes or the process is stopped.
///
/// # Errors
/// Bad scenario, unknown arm, or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let (scenario, arm) = Scenario::load_for_arm(&args.scenario, &args.arm)?;
    let rt = scenario.runtime;
    let k = args.bus.speed;
    // Motion in simulated time: speeds scale with --speed; timeouts do not.
    let limits = Limits {
        max_speed: rt.max_speed,
        max_accel: rt.max_accel,
        max_yaw_rate: rt.max_yaw_rate,
        workspace: arm.reachable,
    };
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::Bridge, &arm.name)
        .await
        .context("joining the bus")?;
    let targets = node
        .session()
        .declare_subscriber(keys.arm_target(&arm.name))
        .with(RingChannel::new(1))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let state_pub = node
        .publisher::<HandStateMsg>(keys.arm_state(&arm.name), Stream::HandState)
        .await?;
    // Our agent's liveliness: when it is gone for `agent_lost_release_ms`,
    // a halted hand lets go of its part (see `Bridge::release_abandoned`).
    let agent_alive = node
        .session()
        .liveliness()
        .declare_subscriber(keys.alive(Role::Arm, &arm.name))
        .history(true)
        .with(FifoChannel::new(16))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let release_after = (rt.agent_lost_release_ms > 0)
        .then(|| std::time::Duration::from_millis(rt.agent_lost_release_ms));
    let mut agent_lost_at: Option<Instant> = None;

    let watchdog_s = rt.watchdog_ms as f64 / 1000.0 * k;
    let min_segment_s = 1.0 / rt.tick_hz;
    let mut bridge = Bridge::new(&arm.home, limits, watchdog_s, min_segment_s);
    let mut backend: Box<dyn ArmBackend + Send> = match args.backend {
        Backend::Sim => Box::new(SimArm::new(&arm.home, limits)),
    };
    let start = Instant::now();
    let mut last = 0.0;
    let mut seq = 0u64;
    let nominal_dt = args.bus.period(rt.control_hz).as_secs_f64() * k;
    let mut interval = tokio::time::interval(args.bus.period(rt.control_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    node.set_field("backend", serde_json::json!("sim"));
    tracing::info!(arm = %arm.name, "bridge running");
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {}
        }
        let now = start.elapsed().as_secs_f64() * k;
        while let Ok(Some(token)) = agent_alive.try_recv() {
            agent_lost_at = match token.kind() {
                SampleKind::Put => None,
                SampleKind::Delete => Some(Instant::now()),
            };
        }
        let abandoned = agent_lost_at
            .zip(release_after)
            .is_some_and(|(at, after)| at.elapsed() >= after);
        if abandoned && bridge.release_abandoned() {
            node.count("released_on_agent_loss");
            tracing::warn!(arm = %arm.name, "agent gone: gripper opened, the part is left on the table");
        }
        while let Ok(Some(sample)) = targets.try_recv() {
            let Some(target) = node.decode_sample::<HandTarget>(&sample) else {
                continue;
            };
            if target.arm != arm.id.0 {
                node.set_error(format!(
                    "target for arm {} on {}'s key",
                    target.arm, arm.name
                ));
                continue;
            }
            let age_ms = bus::now_us().saturating_sub(target.stamp_us) / 1000;
            if age_ms > rt.input_stale_ms {
                node.count("stale_target");
                continue;
            }
            let Ok(pose) = target.pose.to_isometry("target") else {
                continue;
            };
            if bridge
                .on_target(now, &pose, target.gripper == Gripper::Closed)
                .is_err()
            {
                node.count("refused_target");
            } else {
                node.count("target");
            }
        }
        // Command where the hand should be at the next cycle: a segment that
        // was just (re)planned at `now` still advances, however often new
        // targets arrive.
        let dt = (now - last).max(nominal_dt);
        let sp = bridge.set_point(now + dt);
        if let Err(e) = backend.command(&sp, bridge.close_gripper(), now - last) {
            node.set_error(format!("backend: {e}"));
        }
        last = now;
        let (pose, closed) = backend.measured();
        seq += 1;
        let msg = HandStateMsg {
            arm: arm.id.0,
            seq,
            stamp_us: bus::now_us(),
            pose: WirePose::from_isometry(&pose),
            gripper_closed: closed,
            halted: bridge.halted(),
        };
        if let Err(e) = state_pub.put(&msg).await {
            node.set_error(format!("publish state: {e}"));
        }
        node.set_field("halted", serde_json::json!(bridge.halted()));
        node.set_field("agent_alive", serde_json::json!(agent_lost_at.is_none()));
    }
}
