//! The `kinova-bridge` process: hand targets from the bus in, set points to
//! the arm backend out, measured hand state back onto the bus. This is the
//! shell: it parses the options, chooses the backend, and each control
//! cycle moves messages between zenoh and the pure step
//! ([`crate::step::BridgeCore`]), which decides everything else.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{HandStateMsg, HandTarget, JointStateMsg, JointTarget, Node, Queue, Role};
use clap::{Parser, ValueEnum};
use world_state::{ArmSpec, Scenario};
use zenoh::handlers::FifoChannel;
use zenoh::sample::SampleKind;

use crate::bridge::{ArmBackend, Bridge, SimArm};
use crate::clearance::ClearanceLimits;
use crate::gen3::{ArmModel, Joints, HOME};
use crate::gen3_arm::{unreachable_points, Gen3Arm};
use crate::holds::{TrackingBounds, Transition};
use crate::ik::{hand_target_in_base, solve, IkParams};
use crate::ros2::gripper::GripperAction;
use crate::ros2::keys::Distro;
use crate::ros2_arm::{Ros2Arm, StreamOptions};
use crate::ros2_link::{Ros2Link, Ros2Options};
use crate::step::{BridgeCore, Clock, CoreConfig, FaultResetAnswer, Inputs};
use crate::tracking::Limits;

/// Which arm backend drives the hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// A simulated arm: a joint-space Gen3 (IK, joint limits, clearance)
    /// when the scenario gives the arm a `[arm.mount]`, else a point hand
    /// with first-order tracking and Cartesian speed and acceleration limits.
    Sim,
    /// A real (or mock) Gen3 under ros2_kortex, spoken to in rmw_zenoh's
    /// wire format: joint trajectories out, joint states in (`docs/kinova.md`).
    /// Needs `[arm.mount]`.
    Ros2,
}

/// The joint-space Gen3 of a mounted arm, at rest at the joints that put
/// its hand at the arm's `home` (what the bridge simulates or follows, and
/// where the ros2_kortex stand-in starts its mock joints).
///
/// # Errors
/// An unknown model, or an unreachable set or home.
pub fn gen3_for(arm: &world_state::ArmSpec, mount: &world_state::ArmMount) -> Result<Gen3Arm> {
    let model = ArmModel::gen3()?;
    let missed = unreachable_points(&model, &mount.base, &arm.reachable, 3);
    if !missed.is_empty() {
        let points: Vec<String> = missed
            .iter()
            .take(4)
            .map(|p| format!("({:.2}, {:.2}, {:.2})", p.x, p.y, p.z))
            .collect();
        anyhow::bail!(
            "arm `{}`: a {} at its mount cannot reach {} point(s) of its reachable set with the \
             gripper down, e.g. {}; shrink the set or move the mount (docs/kinova.md)",
            arm.name,
            mount.model,
            missed.len(),
            points.join(", ")
        );
    }
    let h = arm.home.translation.vector;
    let target = hand_target_in_base(&mount.base, h.x, h.y, h.z, world_state::yaw_of(&arm.home));
    let home = Joints::from(HOME);
    let start = solve(&model, &target, &home, &home, &IkParams::default());
    if !start.reached {
        anyhow::bail!(
            "arm `{}`: its home pose is out of the arm's reach",
            arm.name
        );
    }
    Ok(Gen3Arm::new(model, mount.base, &start.q))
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
    /// `ros2`: the ROS side's zenoh router (rmw_zenohd). Its default port is
    /// bgbg's hub's too: on one host move one of them.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub ros_router: String,
    /// `ros2`: the ROS domain id of the arm's driver (`ROS_DOMAIN_ID`): with
    /// ros2_kortex's stock launch, one domain per arm.
    #[arg(long, default_value_t = 0)]
    pub ros_domain: u32,
    /// `ros2`: the arm's namespace; empty (the root, `/`) for ros2_kortex's
    /// stock launch, which pushes none.
    #[arg(long, default_value = "")]
    pub ros_namespace: String,
    /// `ros2`: prefix of the arm's joint names; empty for the stock launch.
    #[arg(long, default_value = "")]
    pub joint_prefix: String,
    /// `ros2`: the ROS side's distribution, for how rmw_zenoh writes type
    /// hashes in keys: `jazzy` (Jazzy, Kilted, Rolling: RIHS01) or `humble`
    /// (`TypeHashNotSupported`).
    #[arg(long, value_enum, default_value = "jazzy")]
    pub ros_distro: Distro,
    /// `ros2`: the first point of each streamed window is where the plan
    /// puts the arm this many stream periods from now (`docs/kinova.md`).
    #[arg(long, default_value_t = 2.0)]
    pub stream_lead_periods: f64,
    /// `ros2`: a joint further than this from its command (rad) ...
    #[arg(long, default_value_t = 0.1)]
    pub tracking_tolerance_rad: f64,
    /// `ros2`: ... for longer than this (ms) holds the arm ...
    #[arg(long, default_value_t = 250)]
    pub tracking_grace_ms: u64,
    /// `ros2`: ... for this long (ms), then it tries again from fresh joints.
    #[arg(long, default_value_t = 2000)]
    pub tracking_retry_ms: u64,
    /// `ros2`: do not hold the arm while the trajectory controller's
    /// subscription is missing from the ROS graph (still reported).
    #[arg(long)]
    pub no_graph_hold: bool,
    /// `ros2`: joint states older than this (wall clock, ms) stop the stream:
    /// joint_state_broadcaster publishes at the controller rate, so a few of
    /// its periods without one mean the measurement is gone.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub joint_state_stale_ms: u64,
    /// `ros2`: the gripper controller's action: `parallel`
    /// (control_msgs/ParallelGripperCommand, Jazzy and later) or
    /// `gripper-command` (control_msgs/GripperCommand).
    #[arg(long, value_enum, default_value = "parallel")]
    pub gripper_action: GripperAction,
    /// `ros2`: how long a gripper goal may take from sending it to its
    /// result (wall clock, ms); later, it counts as failed and is sent again.
    #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(100..=60_000))]
    pub gripper_timeout_ms: u64,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The arm backend `args` ask for: a simulated point arm, a simulated Gen3
/// (a mounted arm), or a Gen3 under ros2_kortex over zenoh streaming at
/// most `control_hz`.
///
/// # Errors
/// An option that does not fit the backend, an unreachable mount, or the
/// ROS side's zenoh failing.
async fn backend_for(
    args: &Args,
    arm: &ArmSpec,
    limits: Limits,
    clearance: ClearanceLimits,
    control_hz: f64,
) -> Result<Box<dyn ArmBackend>> {
    let k = args.bus.speed;
    Ok(match (args.backend, &arm.mount) {
        (Backend::Sim, None) => Box::new(SimArm::new(&arm.home, limits)),
        (Backend::Sim, Some(mount)) => {
            let mut gen3 = gen3_for(arm, mount)?;
            gen3.clearance = clearance;
            Box::new(gen3)
        }
        (Backend::Ros2, None) => anyhow::bail!(
            "arm `{}`: the ros2 backend needs the arm's [arm.mount] (model and base pose)",
            arm.name
        ),
        (Backend::Ros2, Some(mount)) => {
            if (k - 1.0).abs() > 1e-9 {
                anyhow::bail!(
                    "--backend ros2 drives a real (or mock) arm, which moves in real time: \
                     run it at --speed 1, not {k}"
                );
            }
            if !(args.stream_lead_periods.is_finite() && args.stream_lead_periods > 0.0) {
                anyhow::bail!("--stream-lead-periods must be a positive number");
            }
            if !(args.tracking_tolerance_rad.is_finite() && args.tracking_tolerance_rad > 0.0) {
                anyhow::bail!("--tracking-tolerance-rad must be a positive number");
            }
            let mut gen3 = gen3_for(arm, mount)?;
            gen3.clearance = clearance;
            gen3.measurement_stale_after = args.joint_state_stale_ms as f64 / 1000.0 * k;
            let options = Ros2Options {
                router: args.ros_router.clone(),
                domain: args.ros_domain,
                namespace: args.ros_namespace.clone(),
                joint_prefix: args.joint_prefix.clone(),
                node_name: format!("bgbg_bridge_{}", arm.name.replace('-', "_")),
                gripper_action: args.gripper_action,
                gripper_timeout: std::time::Duration::from_millis(args.gripper_timeout_ms),
                distro: args.ros_distro,
            };
            let model = ArmModel::gen3()?;
            let link = Ros2Link::open(&options, &model).await?;
            let stream = StreamOptions {
                // At most `runtime.control_hz` (the ros2 backend runs at
                // --speed 1).
                send_period: 1.0 / control_hz,
                lead_periods: args.stream_lead_periods,
                graph_hold: !args.no_graph_hold,
            };
            Box::new(Ros2Arm::new(gen3, link, model, stream))
        }
    })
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
    // The arm first: a mount that cannot reach its set fails before the bus.
    let clearance = ClearanceLimits {
        table_height: scenario.sim.table_height,
        floor: scenario.sim.table_height,
        // Wall-clock staleness, as every timeout; ages are simulated.
        max_peer_age: rt.peer_stale_ms as f64 / 1000.0 * k,
        ..ClearanceLimits::default()
    };
    let backend = backend_for(&args, &arm, limits, clearance, rt.control_hz).await?;
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::Bridge, &arm.name)
        .await
        .context("joining the bus")?;
    let targets = node
        .subscriber::<HandTarget>(keys.arm_target(&arm.name), Queue::Latest(1))
        .await?;
    // Joint targets (`bgbg calibrate arm`): followed by a joint-space
    // backend while fresher than the hand targets (`crate::step`).
    let joint_targets = node
        .subscriber::<JointTarget>(keys.arm_joint_target(&arm.name), Queue::Latest(1))
        .await?;
    let state_pub = node
        .publisher::<HandStateMsg>(keys.arm_state(&arm.name))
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
    // The cell's latched e-stop: a bridge that starts while it is engaged
    // starts stopped.
    let mut estop = bus::EStopLatch::open(&node)
        .await
        .context("the e-stop latch")?;
    // Peers that come into view late are asked late: wait their answers out
    // before driving, so a bridge restarted while the e-stop is engaged
    // starts held (on a loaded machine one once drove a cycle, ready, before
    // its latch heard of the e-stop; the e-stop cell test caught it).
    tokio::time::sleep(bus::estop::OPEN_QUERY_TIMEOUT).await;
    // `bgbg fault-reset ARM` asks here; only the operator resets a fault.
    let fault_resets = node
        .session()
        .declare_queryable(keys.arm_fault_reset(&arm.name))
        .with(FifoChannel::new(4))
        .await
        .map_err(|e| anyhow::anyhow!("queryable: {e}"))?;
    // Declared while the bridge drives its arm; withdrawn while it holds,
    // so its agent stops and the other arms take over its workspace.
    let mut ready: Option<zenoh::liveliness::LivelinessToken> = None;
    // Joint-space arms publish their joints and watch the other mounted arms'.
    let joints_pub = node
        .publisher::<JointStateMsg>(keys.arm_joints(&arm.name))
        .await?;
    let peer_joints = node
        .subscriber::<JointStateMsg>(keys.all_arm_joints(), Queue::Fifo(64))
        .await?;

    let config = CoreConfig {
        arm: arm.id.0,
        name: arm.name.clone(),
        input_stale_ms: rt.input_stale_ms,
        speed: k,
        nominal_dt: args.bus.period(rt.control_hz).as_secs_f64() * k,
        release_after: (rt.agent_lost_release_ms > 0)
            .then(|| rt.agent_lost_release_ms as f64 / 1000.0),
        mounted: scenario
            .arms
            .iter()
            .filter(|a| a.id != arm.id)
            .filter_map(|a| a.mount.as_ref().map(|m| (a.id.0, m.base)))
            .collect(),
        tracking: TrackingBounds {
            tolerance: args.tracking_tolerance_rad,
            grace: args.tracking_grace_ms as f64 / 1000.0,
            retry: args.tracking_retry_ms as f64 / 1000.0,
        },
    };
    let watchdog_s = rt.watchdog_ms as f64 / 1000.0 * k;
    let min_segment_s = 1.0 / rt.tick_hz;
    let bridge = Bridge::new(&arm.home, limits, watchdog_s, min_segment_s);
    let mut core = BridgeCore::new(config, bridge, backend);

    let start = Instant::now();
    let mut interval = tokio::time::interval(args.bus.period(rt.control_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    tracing::info!(arm = %arm.name, backend = core.backend().name(), "bridge running");
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {}
        }
        let clock = Clock {
            wall: start.elapsed().as_secs_f64(),
            now_us: bus::now_us(),
        };
        let mut inputs = Inputs {
            estop: estop.poll(),
            ..Inputs::default()
        };
        while let Ok(Some(token)) = agent_alive.try_recv() {
            inputs.agent_alive = Some(token.kind() == SampleKind::Put);
        }
        inputs.targets.extend(targets.drain());
        inputs.joint_targets.extend(joint_targets.drain());
        inputs.peer_joints.extend(peer_joints.drain());
        let mut queries = Vec::new();
        while let Ok(Some(query)) = fault_resets.try_recv() {
            queries.push(query);
        }
        inputs.fault_resets = queries.len();

        let out = core.step(clock, inputs);

        if out.released_gripper {
            tracing::warn!(arm = %arm.name, "agent gone: gripper opened, the part is left on the table");
        }
        match &out.transition {
            Transition::Entered(reason) => tracing::warn!(arm = %arm.name, "holding: {reason}"),
            Transition::Released => {
                tracing::info!(arm = %arm.name, "released: rejoining from where the arm is");
            }
            Transition::Driving | Transition::Holding(_) => {}
        }
        for counter in &out.counts {
            node.count(counter);
        }
        for error in out.errors {
            node.set_error(error);
        }
        if !out.ready {
            ready = None;
        } else if ready.is_none() {
            ready = Some(
                node.session()
                    .liveliness()
                    .declare_token(keys.arm_ready(&arm.name))
                    .await
                    .map_err(|e| anyhow::anyhow!("ready token: {e}"))?,
            );
        }
        for (query, answer) in queries.into_iter().zip(out.fault_resets) {
            if matches!(answer, FaultResetAnswer::Call(_)) {
                tracing::warn!(arm = %arm.name, "operator: reset_fault");
            }
            reply_fault_reset(query, answer);
        }
        if let Some(msg) = &out.joints {
            if let Err(e) = joints_pub.put(msg).await {
                node.set_error(format!("publish joints: {e}"));
            }
        }
        if let Err(e) = state_pub.put(&out.hand).await {
            node.set_error(format!("publish state: {e}"));
        }
        for (field, value) in out.status {
            node.set_field(field, value);
        }
        node.set_field("ready", serde_json::json!(ready.is_some()));
    }
}

/// Reply to a `bgbg fault-reset` query with the step's answer, waiting for
/// the fault controller's in a task of its own when it was asked.
fn reply_fault_reset(query: zenoh::query::Query, answer: FaultResetAnswer) {
    let key = query.key_expr().clone();
    tokio::spawn(async move {
        let reply = match answer {
            FaultResetAnswer::Reply(reply) => reply,
            FaultResetAnswer::Call(call) => match call.await {
                Ok(r) => bus::FaultResetReply {
                    success: r.success,
                    message: r.message,
                },
                Err(e) => bus::FaultResetReply {
                    success: false,
                    message: e.to_string(),
                },
            },
        };
        let json = serde_json::to_string(&reply).unwrap_or_default();
        if let Err(e) = query.reply(key, json).await {
            tracing::warn!("fault-reset reply: {e}");
        }
    });
}
