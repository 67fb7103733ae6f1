//! One control cycle of a bridge as a pure, synchronous step over plain
//! data: what the bus brought this cycle ([`Inputs`]: hand targets, joint
//! targets, the other arms' joints, the agent's liveliness, the e-stop, fault-reset
//! requests, and the clock as a value) goes in; what to put on the bus
//! ([`Outputs`]: the measured hand state and joints, whether the ready token
//! should be declared, the answers to the fault-reset requests, counters,
//! errors and status fields) comes out. The arm is driven through its
//! [`ArmBackend`] (a simulated one does no I/O); the safety layers are the
//! bridge's own ([`Bridge`]: workspace, limits, watchdog), the holds
//! ([`Holds`]) and, inside a joint-space backend, the joint limits and the
//! clearance. The `kinova-bridge` process ([`crate::service`]) only moves
//! messages between zenoh and this step.
//!
//! **Joint targets** ([`JointTarget`], `bgbg calibrate arm`): a joint-space
//! backend follows the newest joint target instead of the inverse
//! kinematics of the hand target while it is fresher (by stamp) than the
//! last hand target taken; the next hand target takes over again, its
//! plan starting at rest where the arm is. A joint target is checked
//! against the arm model's ranges (continuous joints taken at the turn
//! nearest the current joints; a limited joint out of range refuses the
//! target, counted and named); it then moves within the same joint
//! speed and acceleration limits, table and arm-arm clearance and holds
//! (e-stop, fault, stale joints) as a hand target's joints, with the tool
//! point no faster than the hand's speed cap (`Limits::max_speed`), but it
//! is not confined to the hand's workspace set (a calibration pose is
//! chosen for its rotation, not for where the tool point is); joint targets
//! that stop arriving for the bridge's watchdog brake the arm to rest
//! (`joint_target_watchdog`). A backend without joints (`sim-point`)
//! refuses every joint target (`refused_joint_target`). While a joint
//! target is in force the gripper of an abandoned hand is not opened: the
//! hand is moving; once its watchdog has stopped the arm, it is.

use bus::{
    EStopState, FaultResetReply, Gripper, HandStateMsg, HandTarget, JointStateMsg, JointTarget,
    WirePose,
};
use nalgebra::Isometry3;

use crate::bridge::{ArmBackend, BackendError, Bridge, Cycle, FaultResetCall};
use crate::gen3::{Joints, DOF, HOME};
use crate::gen3_arm::PeerArm;
use crate::holds::{HoldInputs, HoldReason, Holds, TrackingBounds, Transition};
use crate::joint_motion::JointState;

/// What a bridge is configured with (from the scenario and the command line).
#[derive(Debug, Clone, PartialEq)]
pub struct CoreConfig {
    /// The arm's id: targets for another arm are refused.
    pub arm: u16,
    /// The arm's name (for messages).
    pub name: String,
    /// Targets older than this (wall clock, ms) are dropped.
    pub input_stale_ms: u64,
    /// Simulated seconds per wall second (`--speed`): motion runs in
    /// simulated time, timeouts in wall time.
    pub speed: f64,
    /// The control period in simulated seconds: the shortest look-ahead of
    /// a set point.
    pub nominal_dt: f64,
    /// A halted hand whose agent has been gone this long (wall clock, s)
    /// opens its gripper; `None`: never.
    pub release_after: Option<f64>,
    /// The other mounted arms: id and base pose in the table frame.
    pub mounted: Vec<(u16, Isometry3<f64>)>,
    /// Tracking bounds of the holds.
    pub tracking: TrackingBounds,
}

/// The clock of one cycle, passed in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    /// Wall clock, s since the bridge started (monotonic).
    pub wall: f64,
    /// Wall clock, µs since the Unix epoch (for stamps and message ages).
    pub now_us: u64,
}

/// What the bus brought since the last cycle.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Inputs {
    /// The agent's liveliness as it last changed this cycle: `Some(true)`
    /// appeared, `Some(false)` gone, `None` no change.
    pub agent_alive: Option<bool>,
    /// Hand targets received, oldest first.
    pub targets: Vec<HandTarget>,
    /// Joint targets received, oldest first (taken with the hand targets
    /// in the order of their stamps).
    pub joint_targets: Vec<JointTarget>,
    /// The arms' joint states received (this arm's own included).
    pub peer_joints: Vec<JointStateMsg>,
    /// The e-stop as the latch holds it.
    pub estop: EStopState,
    /// How many `bgbg fault-reset` requests came, each answered in
    /// [`Outputs::fault_resets`] in order.
    pub fault_resets: usize,
}

/// An answer to a fault-reset request.
pub enum FaultResetAnswer {
    /// The answer now.
    Reply(FaultResetReply),
    /// The fault controller was asked: its answer is the reply.
    Call(FaultResetCall),
}

impl std::fmt::Debug for FaultResetAnswer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Reply(r) => f.debug_tuple("Reply").field(r).finish(),
            Self::Call(_) => f.write_str("Call(..)"),
        }
    }
}

/// What one cycle did, and what to put on the bus.
#[derive(Debug)]
pub struct Outputs {
    /// Whether the `<prefix>/alive/ready/<arm>` token should be declared
    /// (withdrawn while the arm is held).
    pub ready: bool,
    /// The holds' transition this cycle.
    pub transition: Transition,
    /// The gripper of a halted hand was opened because its agent is gone.
    pub released_gripper: bool,
    /// Status counters to bump, one per event.
    pub counts: Vec<&'static str>,
    /// Errors for the status' `last_error`.
    pub errors: Vec<String>,
    /// The answers to [`Inputs::fault_resets`], in order.
    pub fault_resets: Vec<FaultResetAnswer>,
    /// The arm's joints to publish (joint-space backends).
    pub joints: Option<JointStateMsg>,
    /// The measured hand state to publish.
    pub hand: HandStateMsg,
    /// Status fields.
    pub status: Vec<(&'static str, serde_json::Value)>,
}

/// When the e-stop reached this bridge and what it did (wall clock, µs since
/// the epoch), for `bgbg bench estop`: the e-stop's own stamp, when the
/// bridge saw it, when it sent its stop (`ros2`), and its last command that
/// still moved the arm.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct EstopTimes {
    /// The engaging e-stop message's stamp.
    pub engaged_us: Option<u64>,
    /// When the bridge saw it engaged.
    pub seen_us: Option<u64>,
    /// When its first stop after that went out.
    pub stop_sent_us: Option<u64>,
    /// When its last command that moves the arm went out.
    pub last_moving_us: Option<u64>,
}

/// A joint target in force: the joints to go to, its stamp, and when it
/// was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JointGoal {
    q: Joints,
    stamp_us: u64,
    /// Simulated s.
    at: f64,
    /// No joint target for the watchdog's time: the arm brakes to rest.
    expired: bool,
}

/// A hand or a joint target, to be taken in the order of their stamps.
enum Incoming<'a> {
    Hand(&'a HandTarget),
    Joints(&'a JointTarget),
}

/// The bridge of one arm, a cycle at a time.
pub struct BridgeCore {
    config: CoreConfig,
    bridge: Bridge,
    holds: Holds,
    backend: Box<dyn ArmBackend>,
    estop_times: EstopTimes,
    fault_latched: bool,
    fault_reset_asked: bool,
    fault_before: bool,
    /// The other arms' joints as last heard, by arm id, with when (wall s).
    heard: Vec<Option<(JointState, f64)>>,
    agent_lost_at: Option<f64>,
    /// The joint target followed instead of the hand target's IK, if any.
    joint_goal: Option<JointGoal>,
    /// The stamp of the last hand target taken.
    last_hand_stamp_us: Option<u64>,
    last: f64,
    seq: u64,
}

impl std::fmt::Debug for BridgeCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BridgeCore")
            .field("arm", &self.config.arm)
            .field("backend", &self.backend.name())
            .field("hold", &self.holds.reason())
            .finish_non_exhaustive()
    }
}

impl BridgeCore {
    /// A bridge driving `backend` with `bridge`'s safety limits, at the
    /// start of its clock.
    #[must_use]
    pub fn new(config: CoreConfig, bridge: Bridge, backend: Box<dyn ArmBackend>) -> Self {
        let heard = vec![
            None;
            config
                .mounted
                .iter()
                .map(|(id, _)| usize::from(*id) + 1)
                .max()
                .unwrap_or(0)
        ];
        Self {
            holds: Holds::new(config.tracking),
            config,
            bridge,
            backend,
            estop_times: EstopTimes::default(),
            fault_latched: false,
            fault_reset_asked: false,
            fault_before: false,
            heard,
            agent_lost_at: None,
            joint_goal: None,
            last_hand_stamp_us: None,
            last: 0.0,
            seq: 0,
        }
    }

    /// The backend driven.
    #[must_use]
    pub fn backend(&self) -> &dyn ArmBackend {
        self.backend.as_ref()
    }

    /// Whether a joint target is being followed (fresher than the last hand
    /// target, and not stopped by its watchdog).
    #[must_use]
    pub fn joint_target_active(&self) -> bool {
        self.joint_goal.is_some_and(|g| !g.expired)
    }

    /// The reason the arm is held, if it is.
    #[must_use]
    pub fn hold(&self) -> Option<&HoldReason> {
        self.holds.reason()
    }

    /// One control cycle at `clock`.
    pub fn step(&mut self, clock: Clock, inputs: Inputs) -> Outputs {
        let Clock { wall, now_us } = clock;
        let now = wall * self.config.speed;
        let (mut counts, mut errors) = (Vec::new(), Vec::new());

        // The agent gone long enough: a halted hand lets go of its part.
        if let Some(alive) = inputs.agent_alive {
            self.agent_lost_at = (!alive).then_some(wall);
        }
        let abandoned = self
            .agent_lost_at
            .zip(self.config.release_after)
            .is_some_and(|(at, after)| wall - at >= after);
        // Halted as the status says: a joint target in force (`bgbg
        // calibrate arm` runs with no agent) moves the hand, whatever the
        // hand path says, until its watchdog stops it.
        let released_gripper = abandoned
            && match self.joint_goal {
                Some(goal) => goal.expired && self.bridge.open_gripper(),
                None => self.bridge.release_abandoned(),
            };
        if released_gripper {
            counts.push("released_on_agent_loss");
        }

        let mut incoming: Vec<(u64, Incoming<'_>)> = inputs
            .targets
            .iter()
            .map(|t| (t.stamp_us, Incoming::Hand(t)))
            .chain(
                inputs
                    .joint_targets
                    .iter()
                    .map(|t| (t.stamp_us, Incoming::Joints(t))),
            )
            .collect();
        incoming.sort_by_key(|(stamp, _)| *stamp);
        for (_, target) in incoming {
            let counter = match target {
                Incoming::Hand(t) => self.take_target(now, now_us, t, &mut errors),
                Incoming::Joints(t) => self.take_joint_target(now, now_us, t, &mut errors),
            };
            if let Some(counter) = counter {
                counts.push(counter);
            }
        }
        for msg in &inputs.peer_joints {
            let (Ok(q), Ok(dq)) = (
                <[f64; DOF]>::try_from(msg.position.as_slice()),
                <[f64; DOF]>::try_from(msg.velocity.as_slice()),
            ) else {
                errors.push(format!("joints of arm {} are not {DOF}", msg.arm));
                continue;
            };
            if let Some(slot) = self.heard.get_mut(usize::from(msg.arm)) {
                let state = JointState {
                    q: Joints::from(q),
                    dq: Joints::from(dq),
                };
                *slot = Some((state, wall));
            }
        }
        let k = self.config.speed;
        let peers: Vec<PeerArm> = self
            .config
            .mounted
            .iter()
            .map(|(id, base)| {
                // Never heard of: cannot be judged, so it holds this arm.
                let (state, age) = self.heard.get(usize::from(*id)).copied().flatten().map_or(
                    (JointState::at_rest(Joints::from(HOME)), f64::INFINITY),
                    |(s, at)| (s, (wall - at) * k),
                );
                PeerArm {
                    base: *base,
                    state,
                    age,
                }
            })
            .collect();
        self.backend.set_peers(&peers);
        self.backend.sense();

        // Why the arm might be held this cycle.
        let stop = &inputs.estop;
        if stop.changed && stop.engaged {
            // The last moving command so far stays: it is what the figure
            // measures, unless one still goes out after this.
            self.estop_times = EstopTimes {
                engaged_us: stop.since_us,
                seen_us: Some(now_us),
                stop_sent_us: None,
                last_moving_us: self.estop_times.last_moving_us,
            };
        }
        let condition = self.backend.condition();
        self.latch_fault(condition.fault == Some(true));
        let hold_inputs = HoldInputs {
            estop: stop
                .engaged
                .then(|| stop.by.clone().unwrap_or_else(|| "?".into())),
            fault: self.fault_latched,
            missing: condition.missing,
            joints_stale: condition.joints_stale,
            tracking: condition.tracking,
        };
        let transition = self.holds.update(wall, &hold_inputs);
        match &transition {
            Transition::Entered(_) => {
                counts.push("holds");
                self.backend.hold_entered();
            }
            Transition::Released => {
                // Rejoin from where the arm is, not on the plan it had.
                let (pose, _) = self.backend.measured();
                self.bridge.restart(now, &pose);
                self.backend.rejoin();
                // Nor on a joint target from before the hold.
                self.joint_goal = None;
            }
            Transition::Driving | Transition::Holding(_) => {}
        }
        let held = self.holds.reason().is_some();
        let fault_resets = (0..inputs.fault_resets)
            .map(|_| {
                let (answer, counts) = self.answer_fault_reset();
                self.fault_reset_asked |= counts;
                answer
            })
            .collect();

        let dt = (now - self.last).max(self.config.nominal_dt);
        let watchdog = self.bridge.watchdog_s();
        if let Some(goal) = &mut self.joint_goal {
            if !goal.expired && now - goal.at > watchdog {
                goal.expired = true;
                counts.push("joint_target_watchdog");
            }
        }
        let joint_idle = self.joint_goal.is_some_and(|g| g.expired);
        if held || joint_idle {
            self.backend.brake(now - self.last);
        } else if let Some(goal) = self.joint_goal {
            if let Err(e) = self.backend.command_joints(
                &goal.q,
                self.bridge.close_gripper(),
                self.bridge.limits().max_speed,
                now - self.last,
            ) {
                errors.push(format!("backend: {e}"));
            }
        } else {
            let sp = self.bridge.set_point(now + dt);
            if let Err(e) = self
                .backend
                .command(&sp, self.bridge.close_gripper(), now - self.last)
            {
                errors.push(format!("backend: {e}"));
            }
        }
        self.last = now;
        let flushed = self.backend.flush(&Cycle {
            // A joint target that stopped arriving holds the arm as a hold
            // does (a real arm is sent a stop).
            held: held || joint_idle,
            close_gripper: self.bridge.close_gripper(),
            wall,
            now_us,
        });
        if let Some(at) = flushed.moving_sent_us {
            self.estop_times.last_moving_us = Some(at);
        }
        if let Some(at) = flushed.stop_sent_us {
            if self.estop_times.engaged_us.is_some() && self.estop_times.stop_sent_us.is_none() {
                self.estop_times.stop_sent_us = Some(at);
            }
        }
        if flushed.held_stale_joints {
            counts.push("held_stale_joints");
        }
        if let Some(e) = flushed.error {
            errors.push(e.to_string());
        }

        let (pose, closed) = self.backend.measured();
        let joints = self.backend.joint_state().map(|j| JointStateMsg {
            arm: self.config.arm,
            seq: self.seq,
            stamp_us: now_us,
            position: j.q.iter().copied().collect(),
            velocity: j.dq.iter().copied().collect(),
        });
        self.seq += 1;
        let halted = self
            .joint_goal
            .map_or_else(|| self.bridge.halted(), |g| g.expired)
            || held;
        let hand = HandStateMsg {
            arm: self.config.arm,
            seq: self.seq,
            stamp_us: now_us,
            pose: WirePose::from_isometry(&pose),
            gripper_closed: closed,
            halted,
        };
        let mut status = vec![("backend", serde_json::json!(self.backend.name()))];
        status.extend(self.backend.status(&self.holds));
        status.extend([
            ("halted", serde_json::json!(halted)),
            (
                "hold_reason",
                serde_json::json!(self.holds.reason().map(ToString::to_string)),
            ),
            ("hold", serde_json::json!(self.holds.reason())),
            ("estop_times", serde_json::json!(self.estop_times)),
            (
                "joint_target_active",
                serde_json::json!(self.joint_target_active()),
            ),
            (
                "agent_alive",
                serde_json::json!(self.agent_lost_at.is_none()),
            ),
        ]);
        Outputs {
            ready: !held,
            transition,
            released_gripper,
            counts,
            errors,
            fault_resets,
            joints,
            hand,
            status,
        }
    }

    /// What hand and joint targets must both pass: this arm's, fresh, and
    /// no hold in force (held, targets are not taken: the sender should
    /// not send any, and the arm rejoins on fresh ones after the hold).
    /// `Err` carries what the caller returns: the counter to bump (`None`
    /// for a target on the wrong key, with an error).
    fn admit(
        &self,
        (what, arm, stamp_us, now_us): (&str, u16, u64, u64),
        (stale, held): (&'static str, &'static str),
        errors: &mut Vec<String>,
    ) -> Result<(), Option<&'static str>> {
        if arm != self.config.arm {
            errors.push(format!(
                "{what} for arm {arm} on {}'s key",
                self.config.name
            ));
            return Err(None);
        }
        let age_ms = now_us.saturating_sub(stamp_us) / 1000;
        if age_ms > self.config.input_stale_ms {
            return Err(Some(stale));
        }
        if self.holds.reason().is_some() {
            return Err(Some(held));
        }
        Ok(())
    }

    /// Take one hand target, or say why not; returns the counter to bump.
    fn take_target(
        &mut self,
        now: f64,
        now_us: u64,
        target: &HandTarget,
        errors: &mut Vec<String>,
    ) -> Option<&'static str> {
        let admitted = self.admit(
            ("target", target.arm, target.stamp_us, now_us),
            ("stale_target", "target_while_held"),
            errors,
        );
        if let Err(counter) = admitted {
            return counter;
        }
        if let Some(goal) = self.joint_goal {
            if target.stamp_us < goal.stamp_us {
                // Older than the joint target in force: it does not take
                // over.
                return Some("target_older_than_joint_target");
            }
        }
        let pose = match target.pose.to_isometry("target") {
            Ok(pose) => pose,
            Err(e) => {
                errors.push(format!("target refused: {e}"));
                return Some("refused_target");
            }
        };
        let close = target.gripper == Gripper::Closed;
        let taken = if self.joint_goal.is_some() {
            // The hand target takes over: its plan starts at rest where
            // the joint target left the arm, not on the old hand plan; a
            // target the bridge refuses leaves the joint target in force.
            let (here, _) = self.backend.measured();
            let mut bridge = self.bridge.clone();
            bridge.restart(now, &here);
            let taken = bridge.on_target(now, &pose, close);
            if taken.is_ok() {
                self.bridge = bridge;
                self.joint_goal = None;
            }
            taken
        } else {
            self.bridge.on_target(now, &pose, close)
        };
        match taken {
            Ok(()) => {
                self.last_hand_stamp_us = Some(target.stamp_us);
                Some("target")
            }
            Err(e) => {
                errors.push(format!("target refused: {e}"));
                Some("refused_target")
            }
        }
    }

    /// Take one joint target, or say why not; returns the counter to bump.
    fn take_joint_target(
        &mut self,
        now: f64,
        now_us: u64,
        target: &JointTarget,
        errors: &mut Vec<String>,
    ) -> Option<&'static str> {
        let admitted = self.admit(
            ("joint target", target.arm, target.stamp_us, now_us),
            ("stale_joint_target", "joint_target_while_held"),
            errors,
        );
        if let Err(counter) = admitted {
            return counter;
        }
        if self
            .last_hand_stamp_us
            .is_some_and(|hand| target.stamp_us < hand)
        {
            // A hand target newer than it is in force.
            return Some("joint_target_older_than_target");
        }
        match self.checked_joints(&target.position) {
            Ok(q) => {
                self.joint_goal = Some(JointGoal {
                    q,
                    stamp_us: target.stamp_us,
                    at: now,
                    expired: false,
                });
                Some("joint_target")
            }
            Err(e) => {
                errors.push(format!("joint target refused: {e}"));
                Some("refused_joint_target")
            }
        }
    }

    /// The joints of a joint target as the backend will be commanded them:
    /// seven, continuous joints at the turn nearest the current joints,
    /// every limited joint inside its range.
    fn checked_joints(&self, position: &[f64]) -> Result<Joints, String> {
        let Some(model) = self.backend.joint_model() else {
            return Err(BackendError::NoJointSpace.to_string());
        };
        let q = <[f64; DOF]>::try_from(position)
            .map_err(|_| format!("{} joints, not {DOF}", position.len()))?;
        if let Some(v) = q.iter().find(|v| !v.is_finite()) {
            return Err(format!("a joint is {v}"));
        }
        let here = self
            .backend
            .joint_state()
            .map_or_else(|| Joints::from(HOME), |j| j.q);
        let q = model.unwrap_near(&Joints::from(q), &here);
        for (i, joint) in model.joints.iter().enumerate() {
            if let Some((lo, hi)) = joint.range {
                if !(lo..=hi).contains(&q[i]) {
                    return Err(format!(
                        "{} at {:.3} rad is outside its range [{lo:.3}, {hi:.3}]",
                        joint.name, q[i]
                    ));
                }
            }
        }
        Ok(q)
    }

    /// A fault holds until the controller clears it *and* the operator has
    /// asked for the reset since it was seen (the fault may also clear by
    /// other hands, e.g. Kinova's Web App).
    fn latch_fault(&mut self, fault_now: bool) {
        if fault_now && !self.fault_before {
            // A new fault: an earlier request does not count for it.
            self.fault_reset_asked = false;
        }
        if fault_now {
            self.fault_latched = true;
        } else if self.fault_reset_asked {
            self.fault_latched = false;
            self.fault_reset_asked = false;
        }
        self.fault_before = fault_now;
    }

    /// Answer a `bgbg fault-reset` request. With the arm held for a fault
    /// and at rest, ask the backend's fault controller to reset; with the
    /// fault already gone (cleared by other hands), only release the hold.
    /// Anything else is refused: a reset may apply an emergency stop before
    /// clearing faults (ros2_kortex), never to be sprung on a moving arm.
    /// Returns whether the operator's reset counts (the fault hold may
    /// release).
    fn answer_fault_reset(&mut self) -> (FaultResetAnswer, bool) {
        let refuse = |message: String| {
            (
                FaultResetAnswer::Reply(FaultResetReply {
                    success: false,
                    message,
                }),
                false,
            )
        };
        if !self.backend.has_fault_controller() {
            refuse(BackendError::NoFaultController.to_string())
        } else if self.holds.reason() != Some(&HoldReason::Fault) {
            refuse("the arm is not held for a fault: nothing to reset".into())
        } else if !self.backend.at_rest() {
            refuse(
                "the arm is not known to be at rest (fresh joint states, every joint under \
                 0.01 rad/s): not resetting"
                    .into(),
            )
        } else if self.backend.condition().fault != Some(true) {
            let released = FaultResetReply {
                success: true,
                message: "the controller reports no fault any more: released".into(),
            };
            (FaultResetAnswer::Reply(released), true)
        } else {
            match self.backend.reset_fault() {
                Ok(call) => (FaultResetAnswer::Call(call), true),
                Err(e) => refuse(e.to_string()),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::rc::Rc;

    use nalgebra::Vector3;
    use world_state::{table_pose, Workspace};

    use super::*;
    use crate::bridge::{Condition, ResetOutcome, SimArm};
    use crate::gen3::ArmModel;
    use crate::gen3_arm::Gen3Arm;
    use crate::tracking::{Limits, SetPoint};

    /// µs since the epoch at the bridge's start, in these tests.
    const START_US: u64 = 1_700_000_000_000_000;
    const DT: f64 = 0.01;

    fn limits() -> Limits {
        Limits {
            max_speed: 0.5,
            max_accel: 2.0,
            max_yaw_rate: 2.0,
            workspace: Workspace::boxed(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(1.0, 1.0, 0.8)),
        }
    }

    fn home() -> Isometry3<f64> {
        table_pose(0.0, 0.0, 0.3, 0.0)
    }

    fn config() -> CoreConfig {
        CoreConfig {
            arm: 1,
            name: "left".into(),
            input_stale_ms: 200,
            speed: 1.0,
            nominal_dt: DT,
            release_after: Some(0.5),
            mounted: Vec::new(),
            tracking: TrackingBounds::default(),
        }
    }

    fn core(backend: Box<dyn ArmBackend>) -> BridgeCore {
        BridgeCore::new(config(), Bridge::new(&home(), limits(), 0.2, 0.05), backend)
    }

    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    fn clock(wall: f64) -> Clock {
        Clock {
            wall,
            now_us: START_US + (wall * 1e6).round() as u64,
        }
    }

    fn target(arm: u16, stamp_us: u64, pose: &Isometry3<f64>, gripper: Gripper) -> HandTarget {
        HandTarget {
            arm,
            seq: 0,
            stamp_us,
            pose: WirePose::from_isometry(pose),
            gripper,
        }
    }

    fn estop(engaged: bool, changed: bool) -> EStopState {
        EStopState {
            engaged,
            since_us: Some(START_US),
            by: Some("operator".into()),
            changed,
        }
    }

    fn field<'a>(out: &'a Outputs, name: &str) -> &'a serde_json::Value {
        &out.status
            .iter()
            .find(|(k, _)| *k == name)
            .unwrap_or_else(|| panic!("no status field {name}: {:?}", out.status))
            .1
    }

    fn position(out: &Outputs) -> Vector3<f64> {
        out.hand
            .pose
            .to_isometry("hand")
            .expect("finite")
            .translation
            .vector
    }

    /// What a probe backend was asked, and what it reports.
    #[derive(Debug, Default)]
    struct Probe {
        commands: usize,
        brakes: usize,
        fault: Option<bool>,
        at_rest: bool,
        resets: usize,
    }

    struct ProbeArm(Rc<RefCell<Probe>>);

    impl ArmBackend for ProbeArm {
        fn command(&mut self, _: &SetPoint, _: bool, _: f64) -> Result<(), BackendError> {
            self.0.borrow_mut().commands += 1;
            Ok(())
        }
        fn measured(&self) -> (Isometry3<f64>, bool) {
            (home(), false)
        }
        fn brake(&mut self, _: f64) {
            self.0.borrow_mut().brakes += 1;
        }
        fn name(&self) -> &'static str {
            "probe"
        }
        fn condition(&self) -> Condition {
            Condition {
                fault: self.0.borrow().fault,
                ..Condition::default()
            }
        }
        fn has_fault_controller(&self) -> bool {
            true
        }
        fn at_rest(&self) -> bool {
            self.0.borrow().at_rest
        }
        fn reset_fault(&mut self) -> Result<FaultResetCall, BackendError> {
            self.0.borrow_mut().resets += 1;
            Ok(Box::pin(std::future::ready(Ok(ResetOutcome {
                success: true,
                message: "reset".into(),
            }))))
        }
    }

    fn probe() -> (BridgeCore, Rc<RefCell<Probe>>) {
        let state = Rc::new(RefCell::new(Probe::default()));
        (core(Box::new(ProbeArm(Rc::clone(&state)))), state)
    }

    fn reply(answer: &FaultResetAnswer) -> Option<&FaultResetReply> {
        match answer {
            FaultResetAnswer::Reply(r) => Some(r),
            FaultResetAnswer::Call(_) => None,
        }
    }

    #[test]
    fn a_target_while_e_stopped_is_never_commanded() {
        let (mut core, probe) = probe();
        let far = table_pose(0.5, 0.0, 0.3, 0.0);
        let mut t = 0.0;
        for k in 0..50 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    targets: vec![target(1, c.now_us, &far, Gripper::Open)],
                    estop: estop(true, k == 0),
                    ..Inputs::default()
                },
            );
            assert!(!out.ready, "the ready token is withdrawn");
            assert!(out.hand.halted);
            if k == 0 {
                assert!(matches!(
                    out.transition,
                    Transition::Entered(HoldReason::Estop { .. })
                ));
                assert_eq!(
                    field(&out, "estop_times")["seen_us"],
                    serde_json::json!(c.now_us)
                );
            } else {
                assert_eq!(out.counts, ["target_while_held"]);
            }
            t += DT;
        }
        assert_eq!(probe.borrow().commands, 0, "commanded while e-stopped");
        assert_eq!(probe.borrow().brakes, 50);
        // Reset: released, and the next targets are commanded.
        let out = core.step(
            clock(t),
            Inputs {
                estop: estop(false, true),
                ..Inputs::default()
            },
        );
        assert_eq!(out.transition, Transition::Released);
        assert!(out.ready);
        t += DT;
        let c = clock(t);
        let out = core.step(
            c,
            Inputs {
                targets: vec![target(1, c.now_us, &far, Gripper::Open)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["target"]);
        assert!(!out.hand.halted);
        assert!(probe.borrow().commands >= 1);
    }

    #[test]
    fn stale_targets_are_dropped_and_the_watchdog_stops_the_hand() {
        let mut core = core(Box::new(SimArm::new(&home(), limits())));
        let far = table_pose(0.6, 0.0, 0.3, 0.0);
        let mut t = 0.0;
        // Fresh targets for 0.3 s: the hand moves toward the far pose.
        while t < 0.3 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    targets: vec![target(1, c.now_us, &far, Gripper::Open)],
                    ..Inputs::default()
                },
            );
            assert_eq!(out.counts, ["target"]);
            assert!(!out.hand.halted);
            t += DT;
        }
        let moved = position(&core.step(clock(t), Inputs::default())).x;
        assert!(moved > 0.01, "the hand moved: x = {moved}");
        // Then only targets half a second old: dropped, so the watchdog
        // (0.2 s) halts the hand short of the far pose, and it stays there.
        let mut last = None;
        let mut halted_at = None;
        while t < 2.0 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    targets: vec![target(1, c.now_us - 500_000, &far, Gripper::Open)],
                    ..Inputs::default()
                },
            );
            assert_eq!(out.counts, ["stale_target"]);
            if out.hand.halted && halted_at.is_none() {
                halted_at = Some(t);
            }
            last = Some(position(&out));
            t += DT;
        }
        let halted_at = halted_at.expect("the watchdog never halted the hand");
        assert!(halted_at <= 0.3 + 0.2 + 2.0 * DT, "halted at {halted_at} s");
        let rest = last.expect("cycles");
        assert!(rest.x < 0.6 - 0.05, "stopped short: {rest:?}");
        let later = position(&core.step(clock(t), Inputs::default()));
        assert!(
            (later - rest).norm() < 1e-9,
            "still moving: {rest:?} -> {later:?}"
        );
    }

    #[test]
    fn a_fault_withdraws_the_ready_token_and_a_reset_is_honoured_only_at_rest() {
        let (mut core, probe) = probe();
        let mut t = 0.0;
        let mut cycle = |core: &mut BridgeCore, resets: usize| {
            let out = core.step(
                clock(t),
                Inputs {
                    fault_resets: resets,
                    ..Inputs::default()
                },
            );
            t += DT;
            out
        };
        // Not held: a reset is refused, nothing is asked of the controller.
        let out = cycle(&mut core, 1);
        assert!(out.ready);
        let r = reply(&out.fault_resets[0]).expect("answered now");
        assert!(
            !r.success && r.message.contains("not held for a fault"),
            "{r:?}"
        );

        probe.borrow_mut().fault = Some(true);
        let out = cycle(&mut core, 0);
        assert_eq!(out.transition, Transition::Entered(HoldReason::Fault));
        assert!(!out.ready, "a fault hold withdraws the ready token");
        assert_eq!(field(&out, "hold"), &serde_json::json!({"kind": "fault"}));

        // Moving: refused.
        let out = cycle(&mut core, 1);
        let r = reply(&out.fault_resets[0]).expect("answered now");
        assert!(
            !r.success && r.message.contains("not known to be at rest"),
            "{r:?}"
        );
        assert_eq!(probe.borrow().resets, 0);

        // The fault clears by other hands: still held without the operator.
        probe.borrow_mut().fault = Some(false);
        for _ in 0..5 {
            assert!(!cycle(&mut core, 0).ready);
        }
        // At rest, the fault back: the controller is asked.
        probe.borrow_mut().fault = Some(true);
        probe.borrow_mut().at_rest = true;
        let out = cycle(&mut core, 1);
        assert!(matches!(out.fault_resets[0], FaultResetAnswer::Call(_)));
        assert_eq!(probe.borrow().resets, 1);
        assert!(!out.ready, "held until the fault clears");
        // The controller clears it: released, the token back.
        probe.borrow_mut().fault = Some(false);
        let out = cycle(&mut core, 0);
        assert_eq!(out.transition, Transition::Released);
        assert!(out.ready);
    }

    #[test]
    fn the_status_names_the_backend_and_a_sim_backend_refuses_fault_resets() {
        let mut point = core(Box::new(SimArm::new(&home(), limits())));
        let out = point.step(
            clock(0.0),
            Inputs {
                fault_resets: 1,
                ..Inputs::default()
            },
        );
        assert_eq!(field(&out, "backend"), "sim-point");
        assert!(out.joints.is_none(), "a point arm has no joints");
        let r = reply(&out.fault_resets[0]).expect("answered now");
        assert_eq!(r.message, BackendError::NoFaultController.to_string());
        assert!(!r.success);

        let model = ArmModel::gen3().expect("shipped model");
        let base = Isometry3::translation(-0.4, 0.0, 0.0);
        let gen3 = Gen3Arm::new(model, base, &Joints::from(HOME));
        let start = gen3.measured().0;
        let mut arm = BridgeCore::new(
            config(),
            Bridge::new(&start, limits(), 0.2, 0.05),
            Box::new(gen3),
        );
        let out = arm.step(clock(0.0), Inputs::default());
        assert_eq!(field(&out, "backend"), "sim-gen3");
        assert!(out.status.iter().any(|(k, _)| *k == "ik_reached"));
        let joints = out.joints.expect("a joint-space arm publishes its joints");
        assert_eq!(joints.position.len(), DOF);
        assert_eq!((joints.arm, joints.seq, out.hand.seq), (1, 0, 1));
    }

    #[test]
    fn a_halted_hand_lets_go_only_after_its_agent_is_gone_for_the_release_time() {
        let mut core = core(Box::new(SimArm::new(&home(), limits())));
        // The agent closes the gripper, then stops sending.
        let mut t = 0.0;
        while t < 0.1 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    agent_alive: (t == 0.0).then_some(true),
                    targets: vec![target(1, c.now_us, &home(), Gripper::Closed)],
                    ..Inputs::default()
                },
            );
            assert!(!out.released_gripper);
            t += DT;
        }
        // The agent goes at 0.5 s; the hand halted by then (watchdog).
        let mut released = Vec::new();
        while t < 1.5 {
            let out = core.step(
                clock(t),
                Inputs {
                    agent_alive: ((t - 0.5).abs() < DT / 2.0).then_some(false),
                    ..Inputs::default()
                },
            );
            if out.released_gripper {
                released.push(t);
            }
            assert_eq!(out.hand.gripper_closed, released.is_empty(), "at {t} s");
            assert_eq!(field(&out, "agent_alive"), t < 0.5 - DT / 2.0);
            t += DT;
        }
        assert_eq!(released.len(), 1, "released once: {released:?}");
        assert!(
            (released[0] - 1.0).abs() < DT,
            "released at {} s",
            released[0]
        );
    }

    #[test]
    fn a_target_for_another_arm_is_refused_and_bad_peer_joints_are_reported() {
        let mut core = core(Box::new(SimArm::new(&home(), limits())));
        let c = clock(0.0);
        let out = core.step(
            c,
            Inputs {
                targets: vec![target(2, c.now_us, &home(), Gripper::Open)],
                peer_joints: vec![JointStateMsg {
                    arm: 2,
                    seq: 0,
                    stamp_us: c.now_us,
                    position: vec![0.0; 3],
                    velocity: vec![0.0; 3],
                }],
                ..Inputs::default()
            },
        );
        assert!(out.counts.is_empty(), "{:?}", out.counts);
        assert_eq!(
            out.errors,
            [
                "target for arm 2 on left's key",
                "joints of arm 2 are not 7"
            ]
        );
        assert!(out.hand.halted, "never took the target");
    }

    fn joint_target(arm: u16, stamp_us: u64, q: &Joints) -> JointTarget {
        JointTarget {
            arm,
            seq: 0,
            stamp_us,
            position: q.iter().copied().collect(),
        }
    }

    /// A bridge driving a simulated Gen3 at `base`, at rest at Home.
    fn gen3_core(base: Isometry3<f64>) -> (BridgeCore, ArmModel) {
        let model = ArmModel::gen3().expect("shipped model");
        let gen3 = Gen3Arm::new(model.clone(), base, &Joints::from(HOME));
        let start = gen3.measured().0;
        let core = BridgeCore::new(
            config(),
            Bridge::new(&start, limits(), 0.2, 0.05),
            Box::new(gen3),
        );
        (core, model)
    }

    fn joints_of(out: &Outputs) -> Joints {
        let j = out.joints.as_ref().expect("a joint-space arm");
        Joints::from_iterator(j.position.iter().copied())
    }

    #[test]
    fn a_joint_target_is_followed_within_the_joint_limits_and_a_hand_target_takes_over() {
        let (mut core, model) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        let mut goal = Joints::from(HOME);
        goal[0] += 0.4;
        goal[1] -= 0.2;
        goal[5] += 0.3;
        let mut t = 0.0;
        let mut before = Joints::from(HOME);
        let mut last_out = None;
        while t < 3.0 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    joint_targets: vec![joint_target(1, c.now_us, &goal)],
                    ..Inputs::default()
                },
            );
            assert_eq!(out.counts, ["joint_target"], "at {t} s: {:?}", out.errors);
            assert_eq!(field(&out, "joint_target_active"), true);
            let q = joints_of(&out);
            assert!(model.within_limits(&q));
            for (i, j) in model.joints.iter().enumerate() {
                assert!(
                    (q[i] - before[i]).abs() <= j.planning_speed * DT + 1e-9,
                    "joint {i} too fast at {t} s"
                );
            }
            before = q;
            t += DT;
            last_out = Some(out);
        }
        let out = last_out.expect("cycles");
        assert!(
            (joints_of(&out) - goal).amax() < 1e-3,
            "{:?}",
            joints_of(&out)
        );
        assert!(!out.hand.halted, "following its joint target");
        // A hand target takes over, from where the arm is: no jump.
        let here = position(&out);
        // Half a metre in front of the base, gripper down: within reach.
        let hand_goal = table_pose(0.1, 0.0, 0.2, 0.0);
        let c = clock(t);
        let out = core.step(
            c,
            Inputs {
                targets: vec![target(1, c.now_us, &hand_goal, Gripper::Open)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["target"]);
        assert_eq!(field(&out, "joint_target_active"), false);
        assert!((position(&out) - here).norm() < 0.01, "jumped");
        // A joint target stamped before that hand target does not take over.
        let out = core.step(
            clock(t + DT),
            Inputs {
                joint_targets: vec![joint_target(1, c.now_us - 1, &goal)],
                targets: vec![target(1, clock(t + DT).now_us, &hand_goal, Gripper::Open)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["joint_target_older_than_target", "target"]);
        assert_eq!(field(&out, "joint_target_active"), false);
        t += 2.0 * DT;
        while t < 9.0 {
            let c = clock(t);
            core.step(
                c,
                Inputs {
                    targets: vec![target(1, c.now_us, &hand_goal, Gripper::Open)],
                    ..Inputs::default()
                },
            );
            t += DT;
        }
        let out = core.step(clock(t), Inputs::default());
        let err = (position(&out) - hand_goal.translation.vector).norm();
        assert!(
            err < 0.005,
            "the hand target was not reached: {err} m, at {:?} for {:?}, {:?}",
            position(&out),
            hand_goal.translation.vector,
            out.status
        );
    }

    #[test]
    fn a_joint_target_moves_the_tool_no_faster_than_the_hand_speed_cap() {
        let (mut core, model) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        // A long swing of the first joint: at its planning speed the tool
        // point would pass the hand's 0.5 m/s.
        let mut goal = Joints::from(HOME);
        goal[0] += 2.0;
        goal[3] += 0.3;
        let tool = |q: &Joints| model.fk(q).translation.vector;
        let (mut t, mut before) = (0.0, Joints::from(HOME));
        let mut peak: f64 = 0.0;
        let mut last_out = None;
        while t < 8.0 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    joint_targets: vec![joint_target(1, c.now_us, &goal)],
                    ..Inputs::default()
                },
            );
            assert_eq!(out.counts, ["joint_target"], "at {t} s: {:?}", out.errors);
            let q = joints_of(&out);
            peak = peak.max((tool(&q) - tool(&before)).norm() / DT);
            before = q;
            t += DT;
            last_out = Some(out);
        }
        let max_speed = limits().max_speed;
        assert!(peak <= max_speed * (1.0 + 1e-6), "tool at {peak} m/s");
        // The cap binds (the joints alone would go faster) and slows, not
        // stops, the motion.
        assert!(peak > 0.9 * max_speed, "peak {peak} m/s");
        let out = last_out.expect("cycles");
        assert!(
            (joints_of(&out) - goal).amax() < 1e-3,
            "{:?}",
            joints_of(&out)
        );
    }

    #[test]
    fn a_joint_target_keeps_the_gripper_closed_after_the_agent_is_gone() {
        let (mut core, _) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        // The gripper closed by a hand target, the agent then gone.
        let c = clock(0.0);
        let here = core.backend().measured().0;
        let out = core.step(
            c,
            Inputs {
                agent_alive: Some(false),
                targets: vec![target(1, c.now_us, &here, Gripper::Closed)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["target"]);
        let mut goal = Joints::from(HOME);
        goal[0] += 1.0;
        // Joint targets drive the arm well past the release time (0.5 s):
        // the hand is moving, so its gripper stays closed.
        let mut t = DT;
        while t < 2.0 {
            let c = clock(t);
            let out = core.step(
                c,
                Inputs {
                    joint_targets: vec![joint_target(1, c.now_us, &goal)],
                    ..Inputs::default()
                },
            );
            assert!(!out.released_gripper, "released mid-motion at {t} s");
            assert!(out.hand.gripper_closed, "at {t} s");
            t += DT;
        }
        // They stop: the watchdog brakes the arm, the hand is halted, and
        // the abandoned gripper opens.
        let mut released = None;
        while t < 3.0 && released.is_none() {
            let out = core.step(clock(t), Inputs::default());
            if out.released_gripper {
                assert_eq!(field(&out, "joint_target_active"), false);
                assert!(out.hand.halted);
                released = Some(t);
            }
            t += DT;
        }
        let at = released.expect("released once the joint targets stopped");
        assert!(at - 2.0 <= 0.2 + 2.0 * DT, "released at {at} s");
    }

    #[test]
    fn a_refused_hand_target_leaves_the_joint_target_in_force() {
        let (mut core, _) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        let mut goal = Joints::from(HOME);
        goal[0] += 0.3;
        let c = clock(0.0);
        let out = core.step(
            c,
            Inputs {
                joint_targets: vec![joint_target(1, c.now_us, &goal)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["joint_target"]);
        // A hand target with a NaN pose, stamped after a joint target that
        // comes in the same cycle.
        let c = clock(DT);
        let mut bad = target(1, c.now_us, &home(), Gripper::Open);
        bad.pose.x = f64::NAN;
        let out = core.step(
            c,
            Inputs {
                targets: vec![bad],
                joint_targets: vec![joint_target(1, c.now_us - 1, &goal)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["joint_target", "refused_target"]);
        assert!(
            out.errors[0].starts_with("target refused"),
            "{:?}",
            out.errors
        );
        assert_eq!(field(&out, "joint_target_active"), true);
        // It did not count as a hand target taken: a joint target stamped
        // between the two is still taken, and the arm goes on moving.
        let c = clock(2.0 * DT);
        let out = core.step(
            c,
            Inputs {
                joint_targets: vec![joint_target(1, clock(DT).now_us, &goal)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["joint_target"]);
        assert_eq!(field(&out, "joint_target_active"), true);
        assert!(!out.hand.halted);
    }

    #[test]
    fn a_joint_target_out_of_range_is_refused_and_a_point_arm_refuses_every_one() {
        let (mut gen3, _) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        let mut bad = Joints::from(HOME);
        bad[1] = 2.5; // joint_2's range is ±2.24 rad
        let c = clock(0.0);
        let out = gen3.step(
            c,
            Inputs {
                joint_targets: vec![joint_target(1, c.now_us, &bad)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["refused_joint_target"]);
        assert!(
            out.errors[0].contains("joint_2 at 2.500 rad is outside its range"),
            "{:?}",
            out.errors
        );
        assert_eq!(field(&out, "joint_target_active"), false);
        assert!((joints_of(&out) - Joints::from(HOME)).amax() < 1e-12);
        // Wrong length: refused, named.
        let out = gen3.step(
            clock(DT),
            Inputs {
                joint_targets: vec![JointTarget {
                    position: vec![0.0; 6],
                    ..joint_target(1, clock(DT).now_us, &bad)
                }],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["refused_joint_target"]);
        assert!(
            out.errors[0].contains("6 joints, not 7"),
            "{:?}",
            out.errors
        );
        // A continuous joint a turn away is the same angle: no motion.
        let mut turned = Joints::from(HOME);
        turned[0] += std::f64::consts::TAU;
        let mut t = 2.0 * DT;
        for _ in 0..50 {
            let c = clock(t);
            let out = gen3.step(
                c,
                Inputs {
                    joint_targets: vec![joint_target(1, c.now_us, &turned)],
                    ..Inputs::default()
                },
            );
            assert_eq!(out.counts, ["joint_target"]);
            // Not a turn: only the posture's slow drift of the first cycles.
            assert!((joints_of(&out) - Joints::from(HOME)).amax() < 0.01);
            t += DT;
        }

        let mut point = core(Box::new(SimArm::new(&home(), limits())));
        let c = clock(0.0);
        let out = point.step(
            c,
            Inputs {
                joint_targets: vec![joint_target(1, c.now_us, &Joints::from(HOME))],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["refused_joint_target"]);
        assert_eq!(
            out.errors,
            [format!(
                "joint target refused: {}",
                BackendError::NoJointSpace
            )]
        );
        assert_eq!(field(&out, "joint_target_active"), false);
    }

    #[test]
    fn a_joint_target_through_the_table_is_held_with_the_reason() {
        let (mut core, model) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        // The shoulder folded forward: the tool far below the table.
        let folded = |j2: f64| {
            let mut q = Joints::from(HOME);
            q[1] = j2;
            q[3] = 0.0;
            q
        };
        let z = |q: &Joints| model.fk(q).translation.z;
        let through = [folded(2.0), folded(-2.0)]
            .into_iter()
            .min_by(|a, b| z(a).total_cmp(&z(b)))
            .expect("two");
        let tool_z = z(&through);
        assert!(tool_z < -0.2, "the target is under the table: z = {tool_z}");
        let mut t = 0.0;
        let mut out = None;
        while t < 8.0 {
            let c = clock(t);
            let o = core.step(
                c,
                Inputs {
                    joint_targets: vec![joint_target(1, c.now_us, &through)],
                    ..Inputs::default()
                },
            );
            // Never a frame under the table on the way.
            let frames = model.frames(&joints_of(&o));
            assert!(
                frames.iter().all(|f| f.translation.z > 0.0),
                "under the table at {t} s"
            );
            out = Some(o);
            t += DT;
        }
        let out = out.expect("cycles");
        let reason = field(&out, "clearance")
            .as_str()
            .unwrap_or_default()
            .to_owned();
        assert!(
            reason.contains("table") || reason.contains("floor"),
            "held for: {reason:?}"
        );
        // Stopped at the table, well short of its joints under it.
        let end_z = z(&joints_of(&out));
        assert!(
            end_z > -1e-3 && end_z > tool_z + 0.15,
            "the tool at z = {end_z}"
        );
        assert!((joints_of(&out) - through).amax() > 0.05, "reached it");
        let j = out.joints.as_ref().expect("joints");
        assert!(j.velocity.iter().all(|v| v.abs() < 1e-6), "still moving");
    }

    #[test]
    fn a_stale_joint_target_is_dropped_and_one_that_stops_arriving_brakes_the_arm() {
        let (mut core, _) = gen3_core(Isometry3::translation(-0.4, 0.0, 0.0));
        let mut far = Joints::from(HOME);
        far[0] += 1.5;
        // Half a second old: never followed.
        let c = clock(0.0);
        let out = core.step(
            c,
            Inputs {
                joint_targets: vec![joint_target(1, c.now_us - 500_000, &far)],
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["stale_joint_target"]);
        assert_eq!(field(&out, "joint_target_active"), false);
        // Fresh ones for 0.3 s, then none: the watchdog (0.2 s) brakes it.
        let mut t = DT;
        while t < 0.3 {
            let c = clock(t);
            core.step(
                c,
                Inputs {
                    joint_targets: vec![joint_target(1, c.now_us, &far)],
                    ..Inputs::default()
                },
            );
            t += DT;
        }
        let mut tripped = None;
        let mut last = Joints::zeros();
        while t < 3.0 {
            let out = core.step(clock(t), Inputs::default());
            if out.counts.contains(&"joint_target_watchdog") {
                tripped = Some(t);
            }
            last = joints_of(&out);
            t += DT;
        }
        let tripped = tripped.expect("the watchdog never tripped");
        assert!(tripped <= 0.3 + 0.2 + 2.0 * DT, "tripped at {tripped} s");
        let out = core.step(clock(t), Inputs::default());
        assert!(out.hand.halted);
        assert_eq!(field(&out, "joint_target_active"), false);
        assert!((joints_of(&out) - last).amax() < 1e-12, "still moving");
        assert!((last[0] - far[0]).abs() > 0.5, "went on to the far joints");
        // E-stopped: a joint target is not taken, the arm stays.
        let out = core.step(
            clock(t + DT),
            Inputs {
                estop: estop(true, true),
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["holds"]);
        let c = clock(t + 2.0 * DT);
        let out = core.step(
            c,
            Inputs {
                joint_targets: vec![joint_target(1, c.now_us, &far)],
                estop: estop(true, false),
                ..Inputs::default()
            },
        );
        assert_eq!(out.counts, ["joint_target_while_held"]);
        assert!((joints_of(&out) - last).amax() < 1e-12);
    }
}
