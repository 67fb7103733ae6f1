//! The `kinova-bridge` process: hand targets from the bus in, set points to
//! the arm backend out, measured hand state back onto the bus.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Gripper, HandStateMsg, HandTarget, JointStateMsg, Node, Role, WirePose};
use clap::{Parser, ValueEnum};
use world_state::Scenario;
use zenoh::handlers::FifoChannel;
use zenoh::handlers::RingChannel;
use zenoh::sample::SampleKind;

use crate::bridge::{ArmBackend, Bridge, SimArm};
use crate::clearance::ClearanceLimits;
use crate::gen3::{ArmModel, Joints, DOF, HOME};
use crate::gen3_arm::{unreachable_points, Gen3Arm, PeerArm};
use crate::holds::{HoldInputs, HoldReason, Holds, TrackingBounds, Transition};
use crate::ik::{hand_target_in_base, solve, IkParams};
use crate::joint_motion::JointState;
use crate::ros2::gripper::GripperAction;
use crate::ros2::keys::Distro;
use crate::ros2_link::{Ros2Link, Ros2Options};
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

/// The simulated arm in use.
enum SimBackend {
    Point(SimArm),
    Gen3(Box<Gen3Arm>),
    Ros2(Box<Gen3Arm>, Box<Ros2Link>),
}

impl SimBackend {
    fn arm(&mut self) -> &mut dyn ArmBackend {
        match self {
            Self::Point(a) => a,
            Self::Gen3(a) | Self::Ros2(a, _) => a.as_mut(),
        }
    }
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
    let mut backend = match (args.backend, &arm.mount) {
        (Backend::Sim, None) => SimBackend::Point(SimArm::new(&arm.home, limits)),
        (Backend::Sim, Some(mount)) => {
            let mut gen3 = gen3_for(&arm, mount)?;
            gen3.clearance = clearance;
            SimBackend::Gen3(Box::new(gen3))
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
            let mut gen3 = gen3_for(&arm, mount)?;
            gen3.clearance = clearance;
            gen3.follow_measurements();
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
            SimBackend::Ros2(Box::new(gen3), Box::new(link))
        }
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
    let release_after = (rt.agent_lost_release_ms > 0)
        .then(|| std::time::Duration::from_millis(rt.agent_lost_release_ms));
    let mut agent_lost_at: Option<Instant> = None;
    // The cell's latched e-stop: a bridge that starts while it is engaged
    // starts stopped.
    let mut estop = bus::EStopLatch::open(&node)
        .await
        .context("the e-stop latch")?;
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
    let mut holds = Holds::new(TrackingBounds {
        tolerance: args.tracking_tolerance_rad,
        grace: args.tracking_grace_ms as f64 / 1000.0,
        retry: args.tracking_retry_ms as f64 / 1000.0,
    });
    let mut estop_times = EstopTimes::default();
    let (mut fault_latched, mut fault_reset_asked, mut fault_before) = (false, false, false);

    let watchdog_s = rt.watchdog_ms as f64 / 1000.0 * k;
    let min_segment_s = 1.0 / rt.tick_hz;
    let mut bridge = Bridge::new(&arm.home, limits, watchdog_s, min_segment_s);
    // Joint-space arms publish their joints and watch the other mounted arms'.
    let mounted: Vec<(u16, nalgebra::Isometry3<f64>)> = scenario
        .arms
        .iter()
        .filter(|a| a.id != arm.id)
        .filter_map(|a| a.mount.as_ref().map(|m| (a.id.0, m.base)))
        .collect();
    let joints_pub = node
        .publisher::<JointStateMsg>(keys.arm_joints(&arm.name))
        .await?;
    let peer_joints = node
        .session()
        .declare_subscriber(keys.all_arm_joints())
        .with(FifoChannel::new(64))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let mut heard: Vec<Option<(JointState, Instant)>> = vec![None; scenario.arms.len()];
    let mut last_sent: Option<Instant> = None;
    let mut last_stop: Option<Instant> = None;
    let start = Instant::now();
    let mut last = 0.0;
    let mut seq = 0u64;
    let nominal_dt = args.bus.period(rt.control_hz).as_secs_f64() * k;
    let mut interval = tokio::time::interval(args.bus.period(rt.control_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    node.set_field(
        "backend",
        serde_json::json!(match backend {
            SimBackend::Point(_) => "sim-point",
            SimBackend::Gen3(_) => "sim-gen3",
            SimBackend::Ros2(..) => "ros2",
        }),
    );
    let model = ArmModel::gen3()?;
    tracing::info!(arm = %arm.name, "bridge running");
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {}
        }
        let now = start.elapsed().as_secs_f64() * k;
        let wall = start.elapsed().as_secs_f64();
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
            if holds.reason().is_some() {
                // Held: targets are not taken (the agent should not send
                // any); the arm rejoins on fresh ones after the hold.
                node.count("target_while_held");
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
        while let Ok(Some(sample)) = peer_joints.try_recv() {
            let Some(msg) = node.decode_sample::<JointStateMsg>(&sample) else {
                continue;
            };
            let (Ok(q), Ok(dq)) = (
                <[f64; DOF]>::try_from(msg.position.as_slice()),
                <[f64; DOF]>::try_from(msg.velocity.as_slice()),
            ) else {
                node.set_error(format!("joints of arm {} are not {DOF}", msg.arm));
                continue;
            };
            if let Some(slot) = heard.get_mut(usize::from(msg.arm)) {
                let state = JointState {
                    q: Joints::from(q),
                    dq: Joints::from(dq),
                };
                *slot = Some((state, Instant::now()));
            }
        }
        if let SimBackend::Gen3(gen3) | SimBackend::Ros2(gen3, _) = &mut backend {
            gen3.peers.clear();
            for (id, base) in &mounted {
                // Never heard of: cannot be judged, so it holds this arm.
                let (state, age) = heard[usize::from(*id)].map_or(
                    (JointState::at_rest(Joints::from(HOME)), f64::INFINITY),
                    |(s, at)| (s, at.elapsed().as_secs_f64() * k),
                );
                gen3.peers.push(PeerArm {
                    base: *base,
                    state,
                    age,
                });
            }
        }

        // Why the arm might be held this cycle.
        let stop = estop.poll();
        let mut inputs = HoldInputs {
            estop: stop
                .engaged
                .then(|| stop.by.clone().unwrap_or_else(|| "?".into())),
            ..HoldInputs::default()
        };
        if stop.changed && stop.engaged {
            // The last moving command so far stays: it is what the figure
            // measures, unless one still goes out after this.
            estop_times = EstopTimes {
                engaged_us: stop.since_us,
                seen_us: Some(bus::now_us()),
                stop_sent_us: None,
                last_moving_us: estop_times.last_moving_us,
            };
        }
        if let SimBackend::Ros2(gen3, link) = &mut backend {
            if let Some((measured, at)) = link.poll(&model, &gen3.joints().q) {
                gen3.set_measured(measured, at.elapsed().as_secs_f64() * k);
            }
            // A fault holds until the controller clears it *and* the
            // operator has asked for the reset since it was seen (the fault
            // may also clear by other hands, e.g. Kinova's Web App).
            let fault_now = link.fault() == Some(true);
            if fault_now && !fault_before {
                // A new fault: an earlier request does not count for it.
                fault_reset_asked = false;
            }
            if fault_now {
                fault_latched = true;
            } else if fault_reset_asked {
                fault_latched = false;
                fault_reset_asked = false;
            }
            fault_before = fault_now;
            inputs.fault = fault_latched;
            inputs.missing = if args.no_graph_hold {
                None
            } else {
                link.graph().and_then(|g| g.blocking())
            };
            inputs.joints_stale = gen3.measurement_stale();
            inputs.tracking = gen3.tracking_error().map(|t| (t.joint, t.error));
        }
        let transition = holds.update(wall, &inputs);
        match &transition {
            Transition::Entered(reason) => {
                tracing::warn!(arm = %arm.name, "holding: {reason}");
                node.count("holds");
                ready = None;
                last_stop = None;
            }
            Transition::Released => {
                tracing::info!(arm = %arm.name, "released: rejoining from where the arm is");
                let (pose, _) = backend.arm().measured();
                bridge.restart(now, &pose);
                if let SimBackend::Gen3(gen3) | SimBackend::Ros2(gen3, _) = &mut backend {
                    gen3.restart_from_measurement();
                }
            }
            Transition::Driving | Transition::Holding(_) => {}
        }
        let held = holds.reason().is_some();
        if !held && ready.is_none() {
            ready = Some(
                node.session()
                    .liveliness()
                    .declare_token(keys.arm_ready(&arm.name))
                    .await
                    .map_err(|e| anyhow::anyhow!("ready token: {e}"))?,
            );
        }
        while let Ok(Some(query)) = fault_resets.try_recv() {
            let asked = answer_fault_reset(&mut backend, query, &arm.name, holds.reason());
            fault_reset_asked |= asked;
        }

        let dt = (now - last).max(nominal_dt);
        if held {
            backend.arm().brake(now - last);
        } else {
            let sp = bridge.set_point(now + dt);
            if let Err(e) = backend
                .arm()
                .command(&sp, bridge.close_gripper(), now - last)
            {
                node.set_error(format!("backend: {e}"));
            }
            if !matches!(backend, SimBackend::Ros2(..)) {
                estop_times.last_moving_us = Some(bus::now_us());
            }
        }
        last = now;
        if let SimBackend::Ros2(gen3, link) = &mut backend {
            // The gripper the cell sees is the one the controller reports;
            // no goal while held or while the driver is not heard.
            link.gripper
                .update(bridge.close_gripper(), !gen3.measurement_stale() && !held);
            gen3.set_gripper_measured(link.gripper.reported_closed().unwrap_or(false));
            // Stream the joints only when planned from fresh measurements,
            // at most `runtime.control_hz` (the ros2 backend runs at --speed 1).
            let send_period = 1.0 / rt.control_hz;
            if held {
                // Stop once on entering the hold, then again each second
                // (it keeps the arm still whoever else commands it); never
                // from stale joints.
                let due = last_stop.is_none_or(|t: Instant| t.elapsed().as_secs_f64() >= 1.0);
                if let (true, Some(measured), false) =
                    (due, gen3.measured_state(), gen3.measurement_stale())
                {
                    last_stop = Some(Instant::now());
                    match link.stop(&model, &measured, 2.0 * send_period).await {
                        Ok(()) => {
                            if estop_times.engaged_us.is_some()
                                && estop_times.stop_sent_us.is_none()
                            {
                                estop_times.stop_sent_us = Some(bus::now_us());
                            }
                        }
                        Err(e) => node.set_error(format!("ros2: {e:#}")),
                    }
                }
            } else {
                match gen3.take_command() {
                    // Half a period: the tick and this gate share the period,
                    // and a gate of a whole one would skip every other tick.
                    Some(cmd)
                        if last_sent.is_none_or(|t: Instant| {
                            t.elapsed().as_secs_f64() >= 0.5 * send_period
                        }) =>
                    {
                        last_sent = Some(Instant::now());
                        let lead = args.stream_lead_periods * send_period;
                        match link.send(&model, &cmd, lead).await {
                            Ok(()) => estop_times.last_moving_us = Some(bus::now_us()),
                            Err(e) => node.set_error(format!("ros2: {e:#}")),
                        }
                    }
                    Some(_) => {}
                    None => node.count("held_stale_joints"),
                }
            }
            node.set_field("joints_stale", serde_json::json!(gen3.measurement_stale()));
            node.set_field(
                "ros2",
                serde_json::json!({
                    "sent": link.counters.sent,
                    "stops": link.counters.stops,
                    "not_sent": link.counters.not_sent,
                    "last_not_sent": link.last_not_sent,
                    "joint_states": link.counters.joint_states,
                    "refused": link.counters.refused,
                    "gripper": link.gripper.counters,
                    "gripper_busy": link.gripper.busy(),
                    "gripper_error": link.gripper.last_error,
                    "fault": link.fault(),
                    "graph": link.graph(),
                    "tracking_error": gen3.tracking_error().map(|t| serde_json::json!({
                        "joint": t.joint + 1, "rad": t.error,
                    })),
                    "tracking_holds": holds.tracking_holds,
                }),
            );
        }
        let (pose, closed) = backend.arm().measured();
        if let SimBackend::Gen3(gen3) | SimBackend::Ros2(gen3, _) = &backend {
            // Held on stale joints: the last measurement, at rest, is the
            // best the other arms' clearance checks can have.
            let j = gen3.measured_state().unwrap_or(*gen3.joints());
            let msg = JointStateMsg {
                arm: arm.id.0,
                seq,
                stamp_us: bus::now_us(),
                position: j.q.iter().copied().collect(),
                velocity: j.dq.iter().copied().collect(),
            };
            if let Err(e) = joints_pub.put(&msg).await {
                node.set_error(format!("publish joints: {e}"));
            }
            node.set_field("ik_reached", serde_json::json!(gen3.reached()));
            node.set_field(
                "clearance",
                serde_json::json!(gen3.violation().map(|v| v.to_string())),
            );
        }
        seq += 1;
        let msg = HandStateMsg {
            arm: arm.id.0,
            seq,
            stamp_us: bus::now_us(),
            pose: WirePose::from_isometry(&pose),
            gripper_closed: closed,
            halted: bridge.halted() || held,
        };
        if let Err(e) = state_pub.put(&msg).await {
            node.set_error(format!("publish state: {e}"));
        }
        node.set_field("halted", serde_json::json!(bridge.halted() || held));
        node.set_field(
            "hold_reason",
            serde_json::json!(holds.reason().map(ToString::to_string)),
        );
        node.set_field("hold", serde_json::json!(holds.reason()));
        node.set_field("ready", serde_json::json!(ready.is_some()));
        node.set_field("estop_times", serde_json::json!(estop_times));
        node.set_field("agent_alive", serde_json::json!(agent_lost_at.is_none()));
    }
}

/// When the e-stop reached this bridge and what it did (wall clock, µs since
/// the epoch), for `bgbg bench estop`: the e-stop's own stamp, when the
/// bridge saw it, when it sent its stop (`ros2`), and its last command that
/// still moved the arm.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
struct EstopTimes {
    engaged_us: Option<u64>,
    seen_us: Option<u64>,
    stop_sent_us: Option<u64>,
    last_moving_us: Option<u64>,
}

/// Answer a `bgbg fault-reset` query. On `ros2`, with the arm held for a
/// fault and at rest, call the fault controller's `reset_fault` and reply
/// what it said; with the fault already gone (cleared by other hands), only
/// release the hold. Anything else is refused: on the real driver a reset
/// applies an emergency stop before clearing faults (ros2_kortex
/// `hardware_interface.cpp`), never to be sprung on a moving arm. Returns
/// whether the operator's reset counts (the fault hold may release).
fn answer_fault_reset(
    backend: &mut SimBackend,
    query: zenoh::query::Query,
    arm: &str,
    hold: Option<&HoldReason>,
) -> bool {
    let failed = |message: &str| bus::FaultResetReply {
        success: false,
        message: message.to_owned(),
    };
    // Either an answer now, or the controller's to wait for.
    let (now, call): (Option<bus::FaultResetReply>, _) = match backend {
        SimBackend::Ros2(gen3, link) => {
            let moving = gen3
                .measured_state()
                .is_none_or(|m| m.dq.amax() > AT_REST_RAD_S);
            if hold != Some(&HoldReason::Fault) {
                (
                    Some(failed("the arm is not held for a fault: nothing to reset")),
                    None,
                )
            } else if moving || gen3.measurement_stale() {
                (
                    Some(failed(
                        "the arm is not known to be at rest (fresh joint states, every joint \
                         under 0.01 rad/s): not resetting",
                    )),
                    None,
                )
            } else if link.fault() != Some(true) {
                let released = bus::FaultResetReply {
                    success: true,
                    message: "the controller reports no fault any more: released".into(),
                };
                (Some(released), None)
            } else {
                tracing::warn!(arm, "operator: reset_fault");
                (
                    None,
                    Some(link.reset_fault(std::time::Duration::from_secs(4))),
                )
            }
        }
        _ => (
            Some(failed(
                "this bridge's backend has no fault controller (only `ros2` has one)",
            )),
            None,
        ),
    };
    let counts = now.as_ref().is_some_and(|a| a.success) || call.is_some();
    let key = query.key_expr().clone();
    tokio::spawn(async move {
        let answer = match (now, call) {
            (Some(answer), _) => answer,
            (None, Some(rx)) => match rx.await {
                Ok(Ok(r)) => bus::FaultResetReply {
                    success: r.success,
                    message: r.message,
                },
                Ok(Err(e)) => failed(&e.to_string()),
                Err(_) => failed("the call was dropped"),
            },
            (None, None) => failed("no answer"),
        };
        let json = serde_json::to_string(&answer).unwrap_or_default();
        if let Err(e) = query.reply(key, json).await {
            tracing::warn!("fault-reset reply: {e}");
        }
    });
    counts
}

/// Joints slower than this, rad/s, are at rest (for a fault reset).
const AT_REST_RAD_S: f64 = 0.01;
