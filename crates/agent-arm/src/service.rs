//! The `agent-arm` process: one arm's planner on the bus. Every tick it reads
//! the latest world snapshot, its own measured hand state and the other
//! arms' published sub-goals, runs [`Planner::tick`], and publishes its
//! sub-goal and hand target. It reads nothing private of another arm.
//!
//! Safety: when its inputs are stale (no fresh snapshot, no fresh own state,
//! or a component perception lost) it holds still: it publishes a `hold`
//! sub-goal and, if it knows where its hand is, a target at the hand's
//! measured pose; without a fresh hand state it publishes no target at all
//! and the bridge's watchdog stops the arm.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{
    HandStateMsg, HandTarget, Keys, Node, Role, Stream, SubGoalMsg, WireGripper, WirePhase,
    WirePose, WorldSnapshot,
};
use clap::Parser;
use world_state::{ArmId, ComponentId, ComponentState, Scenario};
use zenoh::handlers::{FifoChannel, RingChannel};
use zenoh::sample::SampleKind;

use crate::planner::{ComponentView, Gripper, HandView, PeerSubGoal, Phase, Planner, TickInput};

/// agent-arm: the BGBG planner of one arm.
#[derive(Debug, Parser)]
#[command(name = "agent-arm", version, about)]
pub struct Args {
    /// Arm name (from the scenario).
    #[arg(long)]
    pub arm: String,
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Map a planner phase to the wire.
#[must_use]
pub fn wire_phase(p: Phase) -> WirePhase {
    match p {
        Phase::Idle => WirePhase::Idle,
        Phase::Approach => WirePhase::Approach,
        Phase::Descend => WirePhase::Descend,
        Phase::Grasp => WirePhase::Grasp,
        Phase::Carry => WirePhase::Carry,
        Phase::Release => WirePhase::Release,
        Phase::Recover => WirePhase::Recover,
    }
}

/// Component views from a snapshot, or `None` when it is unusable for
/// planning (a component stale, or ids that do not match the scenario).
#[must_use]
pub fn views_from_snapshot(
    snapshot: &WorldSnapshot,
    components: usize,
) -> Option<Vec<ComponentView>> {
    if snapshot.components.len() != components {
        return None;
    }
    snapshot
        .components
        .iter()
        .map(|c| {
            if c.stale {
                return None;
            }
            Some(ComponentView::new(&ComponentState {
                id: ComponentId(c.id),
                pose: c.pose.to_isometry("component").ok()?,
                goal: c.goal.to_isometry("goal").ok()?,
                held_by: c.held_by.map(ArmId),
            }))
        })
        .collect()
}

/// Run the agent until the launcher goes or the process is stopped.
///
/// # Errors
/// Bad scenario, unknown arm, or a bus failure at start.
#[allow(clippy::too_many_lines)]
pub async fn run(args: Args) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let Some(arm) = scenario.arm_by_name(&args.arm).cloned() else {
        bail!(
            "scenario {} has no arm `{}`",
            args.scenario.display(),
            args.arm
        );
    };
    let rt = scenario.runtime;
    let mut planner = Planner::new(&arm, scenario.planner);
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::Arm, &arm.name)
        .await
        .context("joining the bus")?;
    let session = node.session();
    let err = |e: zenoh::Error| anyhow::anyhow!("subscribe: {e}");
    let snapshots = session
        .declare_subscriber(keys.world_snapshot())
        .with(RingChannel::new(1))
        .await
        .map_err(err)?;
    let own_state = session
        .declare_subscriber(keys.arm_state(&arm.name))
        .with(RingChannel::new(1))
        .await
        .map_err(err)?;
    let subgoals = session
        .declare_subscriber(keys.all_subgoals())
        .with(FifoChannel::new(256))
        .await
        .map_err(err)?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.alive_role(Role::Arm))
        .history(true)
        .with(FifoChannel::new(64))
        .await
        .map_err(err)?;
    let subgoal_pub = node
        .publisher::<SubGoalMsg>(keys.arm_subgoal(&arm.name), Stream::SubGoal)
        .await?;
    let target_pub = node
        .publisher::<HandTarget>(keys.arm_target(&arm.name), Stream::HandTarget)
        .await?;

    let names: BTreeMap<String, ArmId> = scenario
        .arms
        .iter()
        .map(|a| (a.name.clone(), a.id))
        .collect();
    let mut live: BTreeSet<ArmId> = BTreeSet::new();
    let mut peer_msgs: BTreeMap<ArmId, SubGoalMsg> = BTreeMap::new();
    let mut snapshot: Option<WorldSnapshot> = None;
    let mut hand: Option<HandStateMsg> = None;
    let mut published: Option<PeerSubGoal> = None;
    let mut peers: Vec<PeerSubGoal> = Vec::with_capacity(scenario.arms.len());
    let mut seq = 0u64;
    let mut interval = tokio::time::interval(args.bus.period(rt.tick_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    tracing::info!(arm = %arm.name, "agent running");
    let period = args.bus.period(rt.tick_hz);
    let mut last_snapshot_plan = tokio::time::Instant::now() - period;
    loop {
        // Plan as soon as a new snapshot arrives (event-driven replanning),
        // at most once per tick period. The timer plans only when snapshots
        // have stopped, so the arm keeps ticking (and holding) without them.
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {
                if last_snapshot_plan.elapsed() < 2 * period {
                    continue;
                }
            }
            sample = snapshots.recv_async() => {
                if let Ok(sample) = sample {
                    if let Some(s) = node.decode_sample::<WorldSnapshot>(&sample) {
                        snapshot = Some(s);
                    }
                }
                let wait = period.saturating_sub(last_snapshot_plan.elapsed());
                if !wait.is_zero() {
                    tokio::time::sleep(wait).await;
                }
                last_snapshot_plan = tokio::time::Instant::now();
            }
        }
        while let Ok(Some(token)) = alive.try_recv() {
            let name = Keys::segment_from_end(token.key_expr().as_str(), 0).unwrap_or("");
            if let Some(id) = names.get(name) {
                match token.kind() {
                    SampleKind::Put => live.insert(*id),
                    SampleKind::Delete => live.remove(id),
                };
            }
        }
        while let Ok(Some(sample)) = subgoals.try_recv() {
            let Some(msg) = node.decode_sample::<SubGoalMsg>(&sample) else {
                continue;
            };
            let key_arm =
                Keys::segment_from_end(sample.key_expr().as_str(), 1).and_then(|n| names.get(n));
            if key_arm.map(|a| a.0) != Some(msg.arm) {
                node.count("mislabelled_subgoal");
                continue;
            }
            if msg.arm != arm.id.0 {
                peer_msgs.insert(ArmId(msg.arm), msg);
            }
        }
        if let Ok(Some(sample)) = snapshots.try_recv() {
            if let Some(s) = node.decode_sample::<WorldSnapshot>(&sample) {
                snapshot = Some(s);
            }
        }
        if let Ok(Some(sample)) = own_state.try_recv() {
            if let Some(h) = node.decode_sample::<HandStateMsg>(&sample) {
                if h.arm == arm.id.0 {
                    hand = Some(h);
                }
            }
        }

        let now = bus::now_us();
        let fresh = |stamp: u64, limit_ms: u64| now.saturating_sub(stamp) <= limit_ms * 1000;
        // Peers: alive, and their sub-goal stamps fresh (a stopped process
        // keeps its zenoh link for ~10 s; its stamps stop at once).
        peers.clear();
        for (id, msg) in &peer_msgs {
            if live.contains(id) && fresh(msg.stamp_us, rt.peer_stale_ms) {
                peers.push(PeerSubGoal {
                    arm: *id,
                    component: msg.component.map(ComponentId),
                    energy: msg.energy,
                    holding: msg.holding,
                });
            }
        }
        let alone = !scenario
            .arms
            .iter()
            .any(|a| a.id != arm.id && live.contains(&a.id) && peers.iter().any(|p| p.arm == a.id));
        planner.set_workspace(if alone { arm.reachable } else { arm.workspace });

        let hand_fresh = hand
            .as_ref()
            .filter(|h| fresh(h.stamp_us, rt.input_stale_ms));
        let hand_pose = hand_fresh.and_then(|h| h.pose.to_isometry("hand").ok());
        let views = snapshot
            .as_ref()
            .filter(|s| fresh(s.stamp_us, rt.input_stale_ms))
            .and_then(|s| views_from_snapshot(s, scenario.components.len()));
        seq += 1;
        let (sub, target) = match (hand_pose, hand_fresh, views) {
            (Some(pose), Some(h), Some(views)) => {
                let hand_view = HandView {
                    pose,
                    gripper_closed: h.gripper_closed,
                };
                let out = planner.tick(&TickInput {
                    hand: &hand_view,
                    components: &views,
                    peers: &peers,
                    published: published.as_ref(),
                });
                published = Some(PeerSubGoal {
                    arm: arm.id,
                    component: out.sub_goal.component,
                    energy: out.sub_goal.energy,
                    holding: out.sub_goal.holding,
                });
                let sub = SubGoalMsg {
                    arm: arm.id.0,
                    seq,
                    stamp_us: now,
                    component: out.sub_goal.component.map(|c| c.0),
                    energy: out.sub_goal.energy,
                    holding: out.sub_goal.holding,
                    phase: wire_phase(out.sub_goal.phase),
                    snapshot_seq: snapshot.as_ref().map_or(0, |s| s.seq),
                };
                let gripper = match out.command.gripper {
                    Gripper::Closed => WireGripper::Closed,
                    Gripper::Open => WireGripper::Open,
                };
                (sub, Some((out.command.target, gripper)))
            }
            (pose, h, _) => {
                // Inputs stale: hold still where the hand is.
                node.count("hold");
                let sub = SubGoalMsg {
                    arm: arm.id.0,
                    seq,
                    stamp_us: now,
                    component: None,
                    energy: 0.0,
                    holding: false,
                    phase: WirePhase::Hold,
                    snapshot_seq: snapshot.as_ref().map_or(0, |s| s.seq),
                };
                let hold = pose.zip(h).map(|(p, h)| {
                    (
                        p,
                        if h.gripper_closed {
                            WireGripper::Closed
                        } else {
                            WireGripper::Open
                        },
                    )
                });
                (sub, hold)
            }
        };
        if let Err(e) = subgoal_pub.put(&sub).await {
            node.set_error(format!("publish sub-goal: {e}"));
        }
        if let Some((pose, gripper)) = target {
            let msg = HandTarget {
                arm: arm.id.0,
                seq,
                stamp_us: now,
                pose: WirePose::from_isometry(&pose),
                gripper,
            };
            if let Err(e) = target_pub.put(&msg).await {
                node.set_error(format!("publish target: {e}"));
            }
        }
        node.set_field(
            "sub_goal",
            serde_json::json!({
                "component": sub.component.and_then(|c| scenario.components.get(usize::from(c))).map(|c| c.name.clone()),
                "phase": format!("{:?}", sub.phase).to_lowercase(),
                "energy": sub.energy,
                "holding": sub.holding,
            }),
        );
        node.set_field("peers", serde_json::json!(peers.len()));
        node.set_field(
            "workspace",
            serde_json::json!(if alone { "reachable" } else { "assigned" }),
        );
    }
}
