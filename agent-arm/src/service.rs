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
//!
//! Standing aside: while the cell's e-stop is engaged ([`bus::EStopLatch`]),
//! or (unless `--require-bridge-ready=false`) while its bridge's ready token
//! `<prefix>/alive/ready/<arm>` is absent, the arm publishes nothing at all:
//! no sub-goal and no hand target (its bridge holds the arm). Its peers stop
//! seeing its sub-goals and, after `runtime.peer_stale_ms`, take over its
//! workspace as for a killed arm. When it may take part again it plans only
//! on inputs stamped since ([`Gate`]).
//!
//! Latency: the arm plans in the snapshot subscriber's callback, on the
//! zenoh thread that received the snapshot, and publishes from there (no
//! hand-over to another thread); a timer plans only when snapshots stop or
//! arrive faster than `runtime.tick_hz` (docs/bus.md, "Replanning latency").

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{
    EStopLatch, HandStateMsg, HandTarget, Keys, Node, Queue, Role, SubGoalMsg, TypedPublisher,
    TypedSubscriber, WirePose, WorldSnapshot,
};
use clap::Parser;
use world_state::{ArmId, ArmSpec, ComponentId, ComponentState, RuntimeParams, Scenario};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};

use crate::planner::{
    takeover_workspace, ComponentView, Gripper, HandView, PeerSubGoal, Phase, Planner, SubGoal,
    TickInput, TickOutput, WorkMemory,
};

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
    /// Plan only while the arm's bridge declares its ready token
    /// `<prefix>/alive/ready/<arm>` (it drives the arm, not held); without
    /// it, stand aside as under the e-stop (the default).
    /// `--require-bridge-ready=false` plans whether the token is there or
    /// not (a bridge of its own that declares none).
    #[arg(long, value_name = "BOOL", default_value_t = true, num_args = 0..=1,
          default_missing_value = "true", action = clap::ArgAction::Set)]
    pub require_bridge_ready: bool,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The `hold_reason` of an arm standing aside while its bridge's ready
/// token is absent.
pub const BRIDGE_NOT_READY: &str = "bridge not ready";

/// Whether an arm takes part in the cell on a tick ([`Gate::decide`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Participation {
    /// It stands aside: publishes no sub-goal and no hand target. Why (its
    /// status `hold_reason`).
    Aside(String),
    /// It takes part again after standing aside, this tick: plan from fresh
    /// state ([`Gate::admits`]).
    Resumed,
    /// It takes part, as on the tick before.
    TakingPart,
}

/// Whether an arm takes part in the cell, free of I/O: it stands aside while
/// the e-stop is engaged or its bridge is not ready, and afterwards plans
/// only on inputs stamped at or after the moment it resumed, so nothing it
/// received while aside is acted on.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Gate {
    aside: Option<String>,
    resumed_us: u64,
}

impl Gate {
    /// Decide a tick at `now_us` (µs since the Unix epoch) from the e-stop
    /// the arm's latch holds and whether its bridge is ready (its token is
    /// present, or not required). The e-stop's reason comes first.
    pub fn decide(
        &mut self,
        estop: &bus::EStopState,
        bridge_ready: bool,
        now_us: u64,
    ) -> Participation {
        let reason = if estop.engaged {
            Some(format!(
                "e-stop engaged by {}",
                estop.by.as_deref().unwrap_or("unknown")
            ))
        } else if bridge_ready {
            None
        } else {
            Some(BRIDGE_NOT_READY.to_owned())
        };
        let was_aside = self.aside.is_some();
        self.aside.clone_from(&reason);
        match reason {
            Some(why) => Participation::Aside(why),
            None if was_aside => {
                self.resumed_us = now_us;
                Participation::Resumed
            }
            None => Participation::TakingPart,
        }
    }

    /// Whether an input stamped `stamp_us` may be planned on: it was stamped
    /// at or after the arm last resumed.
    #[must_use]
    pub fn admits(&self, stamp_us: u64) -> bool {
        stamp_us >= self.resumed_us
    }
}

/// Why a snapshot cannot be planned on ([`views_from_snapshot`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Unusable {
    /// Not one entry per scenario component.
    #[error("the world snapshot has {got} components, the scenario {want}")]
    Count {
        /// Entries in the snapshot.
        got: usize,
        /// Components in the scenario.
        want: usize,
    },
    /// Components perception has not seen lately, by id.
    #[error("components stale: {0:?}")]
    Stale(Vec<u16>),
    /// Components whose pose or goal is not a finite pose, by id.
    #[error("non-finite pose or goal: {0:?}")]
    NotFinite(Vec<u16>),
}

impl Unusable {
    /// The reason in words, with the scenario's component `names` by id
    /// (an arm's status `hold_reason`).
    #[must_use]
    pub fn describe(&self, names: &[String]) -> String {
        let named = |ids: &[u16]| {
            ids.iter()
                .map(|&id| {
                    names
                        .get(usize::from(id))
                        .map_or_else(|| format!("#{id}"), Clone::clone)
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        match self {
            Self::Count { .. } => self.to_string(),
            Self::Stale(ids) => format!(
                "perception has not seen {} lately (stale): {}",
                if ids.len() == 1 {
                    "a component"
                } else {
                    "components"
                },
                named(ids)
            ),
            Self::NotFinite(ids) => format!("non-finite pose or goal: {}", named(ids)),
        }
    }
}

/// Component views from a snapshot, or why it is unusable for planning
/// (ids that do not match the scenario, a component stale, a pose that is
/// not one).
///
/// # Errors
/// [`Unusable`], naming every component at fault.
pub fn views_from_snapshot(
    snapshot: &WorldSnapshot,
    components: usize,
) -> Result<Vec<ComponentView>, Unusable> {
    if snapshot.components.len() != components {
        return Err(Unusable::Count {
            got: snapshot.components.len(),
            want: components,
        });
    }
    let stale: Vec<u16> = snapshot
        .components
        .iter()
        .filter(|c| c.stale)
        .map(|c| c.id)
        .collect();
    if !stale.is_empty() {
        return Err(Unusable::Stale(stale));
    }
    let mut views = Vec::with_capacity(components);
    let mut bad = Vec::new();
    for c in &snapshot.components {
        match (c.pose.to_isometry("component"), c.goal.to_isometry("goal")) {
            (Ok(pose), Ok(goal)) => views.push(ComponentView::new(&ComponentState {
                id: ComponentId(c.id),
                pose,
                goal,
                held_by: c.held_by.map(ArmId),
            })),
            _ => bad.push(c.id),
        }
    }
    if bad.is_empty() {
        Ok(views)
    } else {
        Err(Unusable::NotFinite(bad))
    }
}

/// What an arm plans on this tick, or why it holds instead (its status
/// field `hold_reason`): the hand state first, then the world snapshot
/// (missing, stale, or [`Unusable`]). `names` are the scenario's component
/// names by id.
///
/// # Errors
/// The reason, in words.
pub fn planning_inputs(
    hand_fresh: bool,
    snapshot: Option<&WorldSnapshot>,
    snapshot_fresh: bool,
    names: &[String],
) -> Result<Vec<ComponentView>, String> {
    if !hand_fresh {
        return Err("no fresh hand state from the bridge".into());
    }
    let Some(snapshot) = snapshot else {
        return Err("no world snapshot yet".into());
    };
    if !snapshot_fresh {
        return Err("the world snapshot is stale".into());
    }
    views_from_snapshot(snapshot, names.len()).map_err(|why| why.describe(names))
}

/// What an arm knows of its own side of the cell between ticks, free of I/O:
/// the sub-goal it last published (its claim, what its peers see of it;
/// [`TickInput::published`]) and its work memory ([`WorkMemory`]). Every
/// tick that publishes a sub-goal goes through [`Self::plan`] or
/// [`Self::hold`], so what the arm believes it claims is what it published.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OwnState {
    published: Option<PeerSubGoal>,
    memory: WorkMemory,
}

impl OwnState {
    /// One planning tick of `planner` on these inputs, with the arm's own
    /// last published sub-goal and memory; the tick's sub-goal becomes the
    /// published one and is remembered.
    pub fn plan(
        &mut self,
        planner: &Planner,
        hand: &HandView,
        components: &[ComponentView],
        peers: &[PeerSubGoal],
    ) -> TickOutput {
        let out = planner.tick(&TickInput {
            hand,
            components,
            peers,
            published: self.published.as_ref(),
            memory: &self.memory,
        });
        self.memory
            .record(hand, &out.sub_goal, planner.params().stall_ticks);
        self.publish(planner.arm(), &out.sub_goal);
        out
    }

    /// A tick that holds still (its inputs are stale): the sub-goal it
    /// publishes names no part and holds none, and the arm's own claim is
    /// that sub-goal too. Keeping the claim of the tick before would let the
    /// next tick plan as the incumbent on a part its peers last saw it claim
    /// nothing of: with its old published energy as its claim, and the
    /// grasp commitment and hystereses of a part it works on.
    pub fn hold(&mut self, arm: ArmId) -> SubGoal {
        let sub = SubGoal {
            component: None,
            energy: 0.0,
            holding: false,
            phase: Phase::Hold,
        };
        self.publish(arm, &sub);
        sub
    }

    /// The arm resumed after standing aside: its peers have dropped what
    /// they last saw of it.
    pub fn forget_published(&mut self) {
        self.published = None;
    }

    /// The sub-goal the arm last published, as its peers see it.
    #[must_use]
    pub fn published(&self) -> Option<&PeerSubGoal> {
        self.published.as_ref()
    }

    /// The arm's memory of its own work.
    #[must_use]
    pub fn memory(&self) -> &WorkMemory {
        &self.memory
    }

    fn publish(&mut self, arm: ArmId, sub: &SubGoal) {
        self.published = Some(PeerSubGoal {
            arm,
            component: sub.component,
            energy: sub.energy,
            holding: sub.holding,
        });
    }
}

/// Which workspace set the planner works in this tick.
#[derive(Debug, Clone, Copy)]
enum WorkspaceInUse {
    /// `H_i`: every peer is there.
    Assigned,
    /// `H_i` grown over the assigned sets of the peers that are gone.
    Grown,
    /// No peer left: all the arm can reach.
    Reachable,
}

/// What one arm's process knows and holds between ticks: its planner, the
/// latest inputs, its bus handles. Shared between the snapshot subscriber's
/// callback (event-driven replanning, on the thread that received the
/// snapshot) and the timer loop (ticks while snapshots have stopped).
struct Agent {
    node: Arc<Node>,
    arm: ArmSpec,
    /// The scenario's other arms (their assigned sets are taken over when
    /// they are gone).
    other_arms: Vec<ArmSpec>,
    runtime: RuntimeParams,
    /// Component names by id, for the status report.
    component_names: Vec<String>,
    /// Arm ids by name (liveliness tokens and keys carry names).
    arm_ids: BTreeMap<String, ArmId>,
    planner: Planner,
    period: Duration,
    live: BTreeSet<ArmId>,
    peer_msgs: BTreeMap<ArmId, SubGoalMsg>,
    snapshot: Option<WorldSnapshot>,
    hand: Option<HandStateMsg>,
    /// Its last published sub-goal and its work memory.
    own: OwnState,
    peers: Vec<PeerSubGoal>,
    seq: u64,
    last_plan: Option<Instant>,
    /// A snapshot arrived within a tick period of the last plan; the timer
    /// plans on it at the next tick.
    pending: bool,
    /// The `hold_reason` last put in the status (`None`: planning).
    hold_reason: Option<String>,
    /// The cell's e-stop, as this process latches it.
    estop: EStopLatch,
    /// Standing aside (e-stop, bridge not ready) and resuming.
    gate: Gate,
    /// The bridge's ready token is present.
    bridge_ready: bool,
    /// Stand aside while the bridge's ready token is absent.
    require_bridge_ready: bool,
    ready: Subscriber<FifoChannelHandler<Sample>>,
    own_state: TypedSubscriber<HandStateMsg>,
    subgoals: TypedSubscriber<SubGoalMsg>,
    alive: Subscriber<FifoChannelHandler<Sample>>,
    subgoal_pub: TypedPublisher<SubGoalMsg>,
    target_pub: TypedPublisher<HandTarget>,
}

impl Agent {
    /// A snapshot arrived: keep it, and plan at once unless the last plan is
    /// less than a tick period old (then the timer plans on it).
    fn on_snapshot(&mut self, sample: &Sample) {
        if let Some(s) = self.node.decode_sample::<WorldSnapshot>(sample) {
            self.snapshot = Some(s);
        }
        if self.last_plan.is_some_and(|t| t.elapsed() < self.period) {
            self.pending = true;
        } else {
            self.step();
        }
    }

    /// Timer tick: plan on a snapshot left pending, or keep ticking (and
    /// holding) when snapshots have stopped.
    fn on_timer(&mut self) {
        if self.pending
            || self
                .last_plan
                .is_none_or(|t| t.elapsed() >= 2 * self.period)
        {
            self.step();
        }
    }

    /// Take in what arrived on the other keys since the last step.
    fn drain_inputs(&mut self) {
        while let Ok(Some(token)) = self.ready.try_recv() {
            let ready = token.kind() == SampleKind::Put;
            if ready != self.bridge_ready {
                self.bridge_ready = ready;
                self.node
                    .set_field("bridge_ready", serde_json::json!(ready));
            }
        }
        while let Ok(Some(token)) = self.alive.try_recv() {
            let name = Keys::segment_from_end(token.key_expr().as_str(), 0).unwrap_or("");
            if let Some(id) = self.arm_ids.get(name) {
                match token.kind() {
                    SampleKind::Put => self.live.insert(*id),
                    SampleKind::Delete => self.live.remove(id),
                };
            }
        }
        while let Some((key, msg)) = self.subgoals.try_recv_keyed() {
            let key_arm = Keys::segment_from_end(&key, 1).and_then(|n| self.arm_ids.get(n));
            if key_arm.map(|a| a.0) != Some(msg.arm) {
                self.node.count("mislabelled_subgoal");
                continue;
            }
            if msg.arm != self.arm.id.0 {
                self.peer_msgs.insert(ArmId(msg.arm), msg);
            }
        }
        if let Some(h) = self.own_state.try_recv() {
            if h.arm == self.arm.id.0 {
                self.hand = Some(h);
            }
        }
    }

    /// One tick: read the inputs, plan (or hold when they are stale) and
    /// publish the sub-goal and the hand target.
    fn step(&mut self) {
        self.pending = false;
        self.last_plan = Some(Instant::now());
        self.drain_inputs();
        let now = bus::now_us();
        let estop = self.estop.poll();
        let ready = self.bridge_ready || !self.require_bridge_ready;
        match self.gate.decide(&estop, ready, now) {
            Participation::Aside(why) => {
                self.stand_aside(why);
                return;
            }
            Participation::Resumed => {
                tracing::info!("taking part again, on inputs from now on");
                // The peers have dropped what they last saw of this arm.
                self.own.forget_published();
            }
            Participation::TakingPart => {}
        }
        let fresh = |stamp: u64, limit_ms: u64| now.saturating_sub(stamp) <= limit_ms * 1000;
        // Its own inputs also from since it resumed (its peers' sub-goals
        // only by their age: they never stopped).
        let gate = &self.gate;
        let fresh_input =
            |stamp: u64| fresh(stamp, self.runtime.input_stale_ms) && gate.admits(stamp);
        // Peers: alive, and their sub-goal stamps fresh (a stopped process
        // keeps its zenoh link for ~10 s; its stamps stop at once).
        self.peers.clear();
        for (id, msg) in &self.peer_msgs {
            if self.live.contains(id) && fresh(msg.stamp_us, self.runtime.peer_stale_ms) {
                self.peers.push(PeerSubGoal {
                    arm: *id,
                    component: msg.component.map(ComponentId),
                    energy: msg.energy,
                    holding: msg.holding,
                });
            }
        }
        // Peers gone: grow over their assigned sets (all gone: into what
        // the arm can physically reach), so the survivors take over.
        let gone: Vec<&ArmSpec> = self
            .other_arms
            .iter()
            .filter(|a| !self.peers.iter().any(|p| p.arm == a.id))
            .collect();
        let workspace = if self.peers.is_empty() {
            WorkspaceInUse::Reachable
        } else if gone.is_empty() {
            WorkspaceInUse::Assigned
        } else {
            WorkspaceInUse::Grown
        };
        self.planner.set_workspace(match workspace {
            WorkspaceInUse::Reachable => self.arm.reachable,
            WorkspaceInUse::Assigned => self.arm.workspace,
            WorkspaceInUse::Grown => takeover_workspace(&self.arm, &gone),
        });
        let taking_over: Vec<&str> = gone.iter().map(|a| a.name.as_str()).collect();
        self.node
            .set_field("taking_over", serde_json::json!(taking_over));

        let hand = self.hand.as_ref().filter(|h| fresh_input(h.stamp_us));
        let hand_pose = hand.and_then(|h| h.pose.to_isometry("hand").ok());
        let snapshot_fresh = self
            .snapshot
            .as_ref()
            .is_some_and(|s| fresh_input(s.stamp_us));
        let views = planning_inputs(
            hand_pose.is_some(),
            self.snapshot.as_ref(),
            snapshot_fresh,
            &self.component_names,
        );
        update_hold_reason(
            &self.node,
            &mut self.hold_reason,
            views.as_ref().err().cloned(),
        );
        let views = views.ok();
        self.seq += 1;
        let snapshot_seq = self.snapshot.as_ref().map_or(0, |s| s.seq);
        let (sub, target) = match (hand_pose, hand, views) {
            (Some(pose), Some(h), Some(views)) => {
                let hand = HandView {
                    pose,
                    gripper_closed: h.gripper_closed,
                };
                let out = self.own.plan(&self.planner, &hand, &views, &self.peers);
                (
                    out.sub_goal,
                    Some((out.command.target, out.command.gripper)),
                )
            }
            (pose, h, _) => {
                // Inputs stale: hold still where the hand is.
                self.node.count("hold");
                let hold = pose.zip(h).map(|(p, h)| {
                    let gripper = if h.gripper_closed {
                        Gripper::Closed
                    } else {
                        Gripper::Open
                    };
                    (p, gripper)
                });
                (self.own.hold(self.arm.id), hold)
            }
        };
        // Stamped at publication: peers judge staleness by it, and the
        // replanning latency (docs/bus.md) is measured to it.
        let stamp = bus::now_us();
        if let Some((pose, gripper)) = target {
            let msg = HandTarget {
                arm: self.arm.id.0,
                seq: self.seq,
                stamp_us: stamp,
                pose: WirePose::from_isometry(&pose),
                gripper,
            };
            if let Err(e) = self.target_pub.put_now(&msg) {
                self.node.set_error(format!("publish target: {e}"));
            }
        }
        let msg = SubGoalMsg {
            arm: self.arm.id.0,
            seq: self.seq,
            stamp_us: stamp,
            component: sub.component.map(|c| c.0),
            energy: sub.energy,
            holding: sub.holding,
            phase: sub.phase,
            snapshot_seq,
        };
        if let Err(e) = self.subgoal_pub.put_now(&msg) {
            self.node.set_error(format!("publish sub-goal: {e}"));
        }
        self.report(&msg, workspace);
    }

    /// A tick aside: publish nothing (the bridge holds the arm), say why.
    fn stand_aside(&mut self, why: String) {
        self.node.count("stood_aside");
        if self.hold_reason.as_ref() != Some(&why) {
            tracing::warn!("standing aside: {why}");
            self.node
                .set_field("sub_goal", sub_goal_json(None, Phase::Hold, 0.0, false));
        }
        update_hold_reason(&self.node, &mut self.hold_reason, Some(why));
    }

    /// The arm's part of its JSON status.
    fn report(&self, sub: &SubGoalMsg, workspace: WorkspaceInUse) {
        let component = sub
            .component
            .and_then(|c| self.component_names.get(usize::from(c)));
        self.node.set_field(
            "sub_goal",
            sub_goal_json(component, sub.phase, sub.energy, sub.holding),
        );
        self.node
            .set_field("peers", serde_json::json!(self.peers.len()));
        self.node.set_field(
            "workspace",
            serde_json::json!(match workspace {
                WorkspaceInUse::Assigned => "assigned",
                WorkspaceInUse::Grown => "grown",
                WorkspaceInUse::Reachable => "reachable",
            }),
        );
    }
}

/// Put `reason` in `node`'s status as `hold_reason` when it differs from
/// the one `held` there.
fn update_hold_reason(node: &Node, held: &mut Option<String>, reason: Option<String>) {
    if reason != *held {
        node.set_field("hold_reason", serde_json::json!(reason));
        *held = reason;
    }
}

/// An arm's status field `sub_goal`.
fn sub_goal_json(
    component: Option<&String>,
    phase: Phase,
    energy: f64,
    holding: bool,
) -> serde_json::Value {
    serde_json::json!({
        "component": component,
        "phase": phase.as_str(),
        "energy": energy,
        "holding": holding,
    })
}

/// Run the agent until the launcher goes or the process is stopped.
///
/// # Errors
/// Bad scenario, unknown arm, or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let (scenario, arm) = Scenario::load_for_arm(&args.scenario, &args.arm)?;
    let keys = args.bus.keys()?;
    let node = Arc::new(
        Node::open(&args.bus.member(), keys.clone(), Role::Arm, &arm.name)
            .await
            .context("joining the bus")?,
    );
    let session = node.session().clone();
    let err = |e: zenoh::Error| anyhow::anyhow!("subscribe: {e}");
    let period = args.bus.period(scenario.runtime.tick_hz);
    let estop = EStopLatch::open(&node)
        .await
        .context("latching the e-stop")?;
    node.set_field("bridge_ready", serde_json::json!(false));
    node.set_field(
        "bridge_ready_required",
        serde_json::json!(args.require_bridge_ready),
    );
    let agent = Agent {
        node: Arc::clone(&node),
        planner: Planner::for_scenario(&arm, &scenario),
        other_arms: scenario
            .arms
            .iter()
            .filter(|a| a.id != arm.id)
            .cloned()
            .collect(),
        runtime: scenario.runtime,
        component_names: scenario.components.iter().map(|c| c.name.clone()).collect(),
        arm_ids: scenario
            .arms
            .iter()
            .map(|a| (a.name.clone(), a.id))
            .collect(),
        period,
        live: BTreeSet::new(),
        peer_msgs: BTreeMap::new(),
        snapshot: None,
        hand: None,
        own: OwnState::default(),
        peers: Vec::with_capacity(scenario.arms.len()),
        seq: 0,
        last_plan: None,
        pending: false,
        // Differs from every reason and from planning: the first tick
        // puts the field in the status.
        hold_reason: Some(String::new()),
        estop,
        gate: Gate::default(),
        bridge_ready: false,
        require_bridge_ready: args.require_bridge_ready,
        ready: session
            .liveliness()
            .declare_subscriber(keys.arm_ready(&arm.name))
            .history(true)
            .with(FifoChannel::new(16))
            .await
            .map_err(err)?,
        own_state: node
            .subscriber(keys.arm_state(&arm.name), Queue::Latest(1))
            .await?,
        subgoals: node
            .subscriber(keys.all_subgoals(), Queue::Fifo(256))
            .await?,
        alive: session
            .liveliness()
            .declare_subscriber(keys.alive_role(Role::Arm))
            .history(true)
            .with(FifoChannel::new(64))
            .await
            .map_err(err)?,
        subgoal_pub: node
            .publisher::<SubGoalMsg>(keys.arm_subgoal(&arm.name))
            .await?,
        target_pub: node
            .publisher::<HandTarget>(keys.arm_target(&arm.name))
            .await?,
        arm,
    };
    let agent = Arc::new(Mutex::new(agent));
    // Event-driven replanning: plan on the thread that received the
    // snapshot, as soon as it arrives (no hand-over to another thread).
    let on_snapshot = Arc::clone(&agent);
    let _snapshots = session
        .declare_subscriber(keys.world_snapshot())
        .callback(move |sample| {
            if let Ok(mut a) = on_snapshot.lock() {
                a.on_snapshot(&sample);
            }
        })
        .await
        .map_err(err)?;
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    tracing::info!(arm = %args.arm, "agent running");
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {
                agent
                    .lock()
                    .map_err(|_: PoisonError<_>| anyhow::anyhow!("agent state poisoned by a panic"))?
                    .on_timer();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{SnapshotComponent, WirePose};

    fn snapshot(stale: &[bool]) -> WorldSnapshot {
        let pose = WirePose::from_isometry(&nalgebra::Isometry3::identity());
        WorldSnapshot {
            seq: 1,
            stamp_us: 1,
            components: stale
                .iter()
                .enumerate()
                .map(|(i, s)| SnapshotComponent {
                    id: u16::try_from(i).unwrap_or(u16::MAX),
                    pose,
                    goal: pose,
                    goal_loss: 0.5,
                    placed: false,
                    held_by: None,
                    stale: *s,
                })
                .collect(),
        }
    }

    fn estop(engaged: bool) -> bus::EStopState {
        bus::EStopState {
            engaged,
            since_us: Some(10),
            by: Some("ops@cell".into()),
            changed: false,
        }
    }

    #[test]
    fn after_a_hold_the_arm_claims_nothing_as_it_published_nothing() {
        let ws = world_state::Workspace::boxed(
            nalgebra::Vector3::new(-1.0, -1.0, 0.0),
            nalgebra::Vector3::new(1.0, 1.0, 0.6),
        );
        let arm = ArmSpec {
            id: ArmId(0),
            name: "left".into(),
            home: world_state::table_pose(0.0, 0.0, 0.3, 0.0),
            workspace: ws,
            reachable: ws,
            mount: None,
        };
        let planner = Planner::new(&arm, world_state::PlannerParams::default());
        let part = ComponentView::new(&ComponentState {
            id: ComponentId(0),
            pose: world_state::table_pose(0.3, 0.0, 0.021, 0.0),
            goal: world_state::table_pose(-0.3, 0.0, 0.021, 0.0),
            held_by: None,
        });
        let hand = HandView {
            pose: world_state::table_pose(0.0, 0.0, 0.2, 0.0),
            gripper_closed: false,
        };
        let mut own = OwnState::default();
        let out = own.plan(&planner, &hand, &[part], &[]);
        assert_eq!(out.sub_goal.component, Some(ComponentId(0)));
        assert_eq!(
            own.published().and_then(|p| p.component),
            Some(ComponentId(0))
        );
        // Inputs stale: the arm holds and publishes no part. It must not
        // go on believing it claims part 0 at its old energy.
        let held = own.hold(arm.id);
        assert_eq!(held.phase, Phase::Hold);
        assert_eq!(held.component, None);
        let claim = own.published().copied();
        assert_eq!(claim.and_then(|p| p.component), held.component);
        assert_eq!(claim.map(|p| (p.energy, p.holding)), Some((0.0, false)));
        // Planning again, it is a newcomer on part 0 like any arm.
        let again = own.plan(&planner, &hand, &[part], &[]);
        assert_eq!(again.sub_goal.component, Some(ComponentId(0)));
        assert_eq!(
            own.published().map(|p| p.energy),
            Some(again.sub_goal.energy)
        );
    }

    #[test]
    fn an_arm_stands_aside_under_the_estop_first_then_without_its_bridge() {
        let mut gate = Gate::default();
        // Never seen an e-stop, bridge ready: takes part, on any input.
        assert_eq!(
            gate.decide(&bus::EStopState::default(), true, 100),
            Participation::TakingPart
        );
        assert!(gate.admits(0));
        let engaged = Participation::Aside("e-stop engaged by ops@cell".into());
        assert_eq!(gate.decide(&estop(true), true, 200), engaged);
        // Both: the e-stop is named.
        assert_eq!(gate.decide(&estop(true), false, 300), engaged);
        // Released, bridge still not ready.
        assert_eq!(
            gate.decide(&estop(false), false, 400),
            Participation::Aside(BRIDGE_NOT_READY.into())
        );
        assert_eq!(BRIDGE_NOT_READY, "bridge not ready");
        // Ready again: resumes once, on inputs from then on only.
        assert_eq!(
            gate.decide(&estop(false), true, 500),
            Participation::Resumed
        );
        assert!(!gate.admits(499), "a hand state from before the resume");
        assert!(gate.admits(500));
        assert_eq!(
            gate.decide(&estop(false), true, 600),
            Participation::TakingPart
        );
        assert!(!gate.admits(499) && gate.admits(600));
        // Aside from the start (no token yet), then ready.
        let mut fresh = Gate::default();
        assert_eq!(
            fresh.decide(&bus::EStopState::default(), false, 50),
            Participation::Aside(BRIDGE_NOT_READY.into())
        );
        assert_eq!(
            fresh.decide(&bus::EStopState::default(), true, 70),
            Participation::Resumed
        );
        assert!(!fresh.admits(60));
    }

    #[test]
    fn the_bridge_ready_requirement_is_on_unless_turned_off() {
        let parse = |extra: &[&str]| {
            let base = ["agent-arm", "--arm", "left", "--scenario", "s.toml"];
            Args::try_parse_from(base.iter().chain(extra)).map(|a| a.require_bridge_ready)
        };
        assert_eq!(parse(&[]).ok(), Some(true));
        assert_eq!(parse(&["--require-bridge-ready"]).ok(), Some(true));
        assert_eq!(parse(&["--require-bridge-ready=false"]).ok(), Some(false));
        assert_eq!(parse(&["--require-bridge-ready", "true"]).ok(), Some(true));
        assert!(parse(&["--require-bridge-ready=maybe"]).is_err());
    }

    #[test]
    fn a_hold_names_what_is_missing_first_the_hand_then_the_snapshot_then_the_parts() {
        let names: Vec<String> = ["beam1", "pinA", "beam2"].map(String::from).to_vec();
        let s = snapshot(&[false, true, true]);
        let why = |hand, snap: Option<&WorldSnapshot>, fresh| {
            planning_inputs(hand, snap, fresh, &names).expect_err("a hold")
        };
        assert!(why(false, Some(&s), true).contains("hand state"));
        assert!(why(true, None, false).contains("no world snapshot"));
        assert!(why(true, Some(&s), false).contains("stale"));
        let reason = why(true, Some(&s), true);
        assert!(reason.ends_with("pinA, beam2"), "{reason}");
        assert!(!reason.contains("beam1"), "{reason}");
        let reason = why(true, Some(&snapshot(&[false, false])), true);
        assert!(reason.contains("2 components, the scenario 3"), "{reason}");
        let mut nan = snapshot(&[false, false, false]);
        nan.components[2].pose.x = f64::NAN;
        let reason = why(true, Some(&nan), true);
        assert!(reason.ends_with("beam2"), "{reason}");
        assert_eq!(
            views_from_snapshot(&nan, 3).map(|v| v.len()),
            Err(Unusable::NotFinite(vec![2]))
        );
        // What the planner plans on: every component, no reason.
        let fine = snapshot(&[false, false, false]);
        assert_eq!(views_from_snapshot(&fine, 3).map(|v| v.len()), Ok(3));
        assert_eq!(
            planning_inputs(true, Some(&fine), true, &names).map(|v| v.len()),
            Ok(3)
        );
    }
}
