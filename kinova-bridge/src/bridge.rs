//! The bridge of one arm: hand targets in, smooth and safe set points out,
//! through an [`ArmBackend`] (the simulated point arm [`SimArm`] here, the
//! simulated Gen3 [`crate::gen3_arm::Gen3Arm`], ros2_kortex over zenoh
//! [`crate::ros2_arm::Ros2Arm`]; a Kortex backend implements the same
//! trait). Pure state machine: time is an argument.

use std::future::Future;
use std::pin::Pin;

use nalgebra::{Isometry3, Vector4};
use world_state::pose_is_finite;

use crate::gen3::{ArmModel, Joints};
use crate::gen3_arm::PeerArm;
use crate::holds::Holds;
use crate::joint_motion::JointState;
use crate::tracking::{
    brake, cap_translation, clamp_to_workspace, plan, Limits, Quintic, SetPoint,
};

/// Why an arm backend did not do what it was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// The set point has a NaN or infinite coordinate.
    #[error("non-finite set point")]
    NonFiniteSetPoint,
    /// A fault reset was asked of a backend without a fault controller.
    #[error("this bridge's backend has no fault controller (only `ros2` has one)")]
    NoFaultController,
    /// The link to the arm's controllers failed, or the bridge did not send
    /// a trajectory the controller would refuse.
    #[error("ros2: {0}")]
    Ros2(#[from] crate::ros2_link::LinkError),
    /// A service call to the arm's controllers failed.
    #[error(transparent)]
    Call(#[from] crate::ros2_link::GoalError),
    /// A service call ended without an answer (its task went away).
    #[error("the call was dropped")]
    CallDropped,
    /// A joint target was sent to a backend that does not drive its arm in
    /// joint space (`sim-point`).
    #[error("this bridge's backend has no joints: joint targets need a joint-space backend (sim-gen3 or ros2)")]
    NoJointSpace,
}

/// What a backend sees of its arm's controllers this cycle, for the holds
/// ([`crate::holds::HoldInputs`]); all clear for a simulated arm.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Condition {
    /// The controller's internal fault as last reported; `None` when the
    /// backend has no fault controller or it has said nothing yet.
    pub fault: Option<bool>,
    /// What the backend drives that is missing (from the ROS graph), if it
    /// should hold the arm.
    pub missing: Option<String>,
    /// The measured joints are missing or stale.
    pub joints_stale: bool,
    /// The joint furthest from its command (index from 0) and by how much,
    /// rad (real arms, fresh measurements).
    pub tracking: Option<(usize, f64)>,
}

/// One control cycle as [`ArmBackend::flush`] sees it, after the set point
/// was commanded (or the arm braked).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    /// The arm is held this cycle.
    pub held: bool,
    /// The gripper command in force.
    pub close_gripper: bool,
    /// Wall clock, s since the bridge started.
    pub wall: f64,
    /// Wall clock, µs since the Unix epoch.
    pub now_us: u64,
}

/// What [`ArmBackend::flush`] sent to the arm.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Flushed {
    /// When the last command that moves the arm went out, µs since the
    /// epoch, if one did this cycle.
    pub moving_sent_us: Option<u64>,
    /// When a stop went out, µs since the epoch, if one did this cycle.
    pub stop_sent_us: Option<u64>,
    /// Not held, but no command: the measured joints are stale.
    pub held_stale_joints: bool,
    /// What went wrong sending, if anything.
    pub error: Option<BackendError>,
}

/// What a successful fault-reset call answered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResetOutcome {
    /// Whether the controller reset its fault.
    pub success: bool,
    /// What it said.
    pub message: String,
}

/// A fault-reset call in flight ([`ArmBackend::reset_fault`]).
pub type FaultResetCall = Pin<Box<dyn Future<Output = Result<ResetOutcome, BackendError>> + Send>>;

/// A robot arm as the bridge drives it. The bridge's control cycle calls,
/// in order: [`Self::sense`], [`Self::set_peers`], [`Self::condition`];
/// [`Self::hold_entered`] or [`Self::rejoin`] on a hold's edges; then
/// [`Self::command`] (driving) or [`Self::brake`] (held); then
/// [`Self::flush`]; then [`Self::measured`], [`Self::joint_state`] and
/// [`Self::status`]. Only these four and [`Self::name`] are required: the rest default
/// to a simulated arm's behaviour (nothing measured, nothing to hold for,
/// nothing to send, no fault controller).
pub trait ArmBackend {
    /// Send one set point and the gripper command; `dt` is the time since the
    /// previous call, s.
    ///
    /// # Errors
    /// [`BackendError`] when the arm refuses the set point.
    fn command(
        &mut self,
        set_point: &SetPoint,
        close_gripper: bool,
        dt: f64,
    ) -> Result<(), BackendError>;
    /// Move toward the joints `q` this cycle (a joint target, `bus::JointTarget`)
    /// instead of a set point's inverse kinematics, through the same joint
    /// limits and clearance, the tool point no faster than `max_tool_speed`
    /// (m/s: the hand path's [`Limits::max_speed`]); `q` is in range (the
    /// bridge checked it).
    ///
    /// # Errors
    /// [`BackendError::NoJointSpace`] by default: only a joint-space
    /// backend takes joints.
    fn command_joints(
        &mut self,
        _q: &Joints,
        _close_gripper: bool,
        _max_tool_speed: f64,
        _dt: f64,
    ) -> Result<(), BackendError> {
        Err(BackendError::NoJointSpace)
    }
    /// The arm model of a joint-space backend (its ranges, for checking
    /// joint targets); `None` for an arm without joints.
    fn joint_model(&self) -> Option<&ArmModel> {
        None
    }
    /// Measured hand pose and gripper state.
    fn measured(&self) -> (Isometry3<f64>, bool);
    /// Brake to rest at the arm's deceleration limit this cycle of `dt`
    /// seconds instead of following a set point (a hold), the gripper as it
    /// is.
    fn brake(&mut self, dt: f64);

    /// What the bridge's status field `backend` calls it (`sim-point`,
    /// `sim-gen3`, `ros2`).
    fn name(&self) -> &'static str;
    /// Take in what was measured since the last cycle (a real arm's joint
    /// states, its controller's fault).
    fn sense(&mut self) {}
    /// The other mounted arms as last heard of (a joint-space arm keeps
    /// clear of them).
    fn set_peers(&mut self, _peers: &[PeerArm]) {}
    /// Its controllers' state, for the holds.
    fn condition(&self) -> Condition {
        Condition::default()
    }
    /// The bridge started holding the arm.
    fn hold_entered(&mut self) {}
    /// The bridge released its hold: plan again from where the arm is.
    fn rejoin(&mut self) {}
    /// Send what this cycle's [`Self::command`] or [`Self::brake`] made to
    /// the arm's controllers. A simulated arm moved when it was commanded.
    fn flush(&mut self, cycle: &Cycle) -> Flushed {
        Flushed {
            moving_sent_us: (!cycle.held).then_some(cycle.now_us),
            ..Flushed::default()
        }
    }
    /// The joints the bridge publishes for the other arms' clearance
    /// checks; `None` for an arm without joints.
    fn joint_state(&self) -> Option<JointState> {
        None
    }
    /// Status fields of its own (the bridge's `status`).
    fn status(&self, _holds: &Holds) -> Vec<(&'static str, serde_json::Value)> {
        Vec::new()
    }
    /// Whether it has a fault controller to reset.
    fn has_fault_controller(&self) -> bool {
        false
    }
    /// Whether the arm is known to be at rest (fresh joint states, every
    /// joint still): the only state in which a fault may be reset.
    fn at_rest(&self) -> bool {
        false
    }
    /// Ask the fault controller to reset its fault (an operator's act).
    ///
    /// # Errors
    /// [`BackendError::NoFaultController`] by default.
    fn reset_fault(&mut self) -> Result<FaultResetCall, BackendError> {
        Err(BackendError::NoFaultController)
    }
}

/// First-order tracking of the set point with speed and acceleration limits:
/// a stand-in for an arm under an impedance controller.
#[derive(Debug, Clone)]
pub struct SimArm {
    q: Vector4<f64>,
    v: Vector4<f64>,
    gripper_closed: bool,
    limits: Limits,
    /// Tracking time constant, s.
    pub time_constant: f64,
}

impl SimArm {
    /// At rest at `pose`, gripper open.
    #[must_use]
    pub fn new(pose: &Isometry3<f64>, limits: Limits) -> Self {
        Self {
            q: SetPoint::at_rest(pose).q,
            v: Vector4::zeros(),
            gripper_closed: false,
            limits,
            time_constant: 0.05,
        }
    }
}

impl ArmBackend for SimArm {
    fn command(&mut self, sp: &SetPoint, close_gripper: bool, dt: f64) -> Result<(), BackendError> {
        if dt <= 0.0 {
            return Ok(());
        }
        let mut want = sp.dq + (sp.q - self.q) / self.time_constant;
        cap_translation(&mut want, self.limits.max_speed);
        want[3] = want[3].clamp(-self.limits.max_yaw_rate, self.limits.max_yaw_rate);
        let mut dv = want - self.v;
        cap_translation(&mut dv, self.limits.max_accel * dt);
        self.v += dv;
        self.q += self.v * dt;
        self.gripper_closed = close_gripper;
        Ok(())
    }

    fn measured(&self) -> (Isometry3<f64>, bool) {
        (
            SetPoint {
                q: self.q,
                dq: self.v,
                ddq: Vector4::zeros(),
            }
            .pose(),
            self.gripper_closed,
        )
    }

    fn brake(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let speed = self.v.fixed_rows::<3>(0).norm();
        let slower = (speed - self.limits.max_accel * dt).max(0.0);
        if speed > 0.0 {
            let scale = slower / speed;
            for i in 0..3 {
                self.v[i] *= scale;
            }
        }
        let yaw = self.v[3];
        self.v[3] = yaw.signum() * (yaw.abs() - self.limits.max_yaw_rate * dt).max(0.0);
        self.q += self.v * dt;
    }

    fn name(&self) -> &'static str {
        "sim-point"
    }
}

/// Why a target was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetError {
    /// NaN, infinite or non-unit pose.
    #[error("target pose is not finite")]
    NotFinite,
}

/// The bridge state machine.
#[derive(Debug, Clone)]
pub struct Bridge {
    limits: Limits,
    watchdog_s: f64,
    min_segment_s: f64,
    segment: Quintic,
    segment_start: f64,
    last_target_at: Option<f64>,
    halted: bool,
    close_gripper: bool,
    last_set_point: SetPoint,
}

impl Bridge {
    /// A bridge holding `pose`. `watchdog_s`: hold when no target arrived
    /// for this long; `min_segment_s`: shortest quintic (about one planner
    /// period).
    #[must_use]
    pub fn new(pose: &Isometry3<f64>, limits: Limits, watchdog_s: f64, min_segment_s: f64) -> Self {
        let rest = SetPoint::at_rest(pose);
        Self {
            limits,
            watchdog_s,
            min_segment_s,
            segment: Quintic::new(&rest, &rest.q, min_segment_s),
            segment_start: 0.0,
            last_target_at: None,
            halted: true,
            close_gripper: false,
            last_set_point: rest,
        }
    }

    /// How long the bridge goes on without a target before it stops the
    /// hand, s (simulated time): joint targets have the same watchdog.
    #[must_use]
    pub fn watchdog_s(&self) -> f64 {
        self.watchdog_s
    }

    /// The hand path's speed, acceleration and workspace limits.
    #[must_use]
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Whether the bridge is holding still (no target yet, or watchdog).
    #[must_use]
    pub fn halted(&self) -> bool {
        self.halted
    }

    /// A new hand target at time `now` (s).
    ///
    /// # Errors
    /// [`TargetError`] for a non-finite target (the bridge keeps its motion).
    pub fn on_target(
        &mut self,
        now: f64,
        target: &Isometry3<f64>,
        close_gripper: bool,
    ) -> Result<(), TargetError> {
        if !pose_is_finite(target) {
            return Err(TargetError::NotFinite);
        }
        let p = target.translation.vector;
        let inside = self.limits.workspace.project(&p, 0.0);
        let target = Isometry3::from_parts(inside.into(), target.rotation);
        let start = self.set_point(now);
        self.segment = plan(&start, &target, self.min_segment_s, &self.limits);
        self.segment_start = now;
        self.last_target_at = Some(now);
        self.halted = false;
        self.close_gripper = close_gripper;
        Ok(())
    }

    /// The set point at `now`; trips the watchdog when targets stopped.
    pub fn set_point(&mut self, now: f64) -> SetPoint {
        let expired = self
            .last_target_at
            .is_none_or(|t| now - t > self.watchdog_s);
        if expired && !self.halted {
            // Stop: decelerate from the current set point to rest where it
            // would stop under the acceleration limit.
            let here = self.segment.sample(now - self.segment_start);
            self.segment = brake(&here, &self.limits, self.min_segment_s);
            self.segment_start = now;
            self.halted = true;
        }
        let sample = self.segment.sample(now - self.segment_start);
        if !sample.is_finite() {
            // Never project a non-finite set point into the workspace (NaN
            // would land on its minimum corner): stop where the last good
            // one was, and wait for a new target.
            let mut rest = self.last_set_point;
            rest.dq = Vector4::zeros();
            rest.ddq = Vector4::zeros();
            self.segment = Quintic::new(&rest, &rest.q, self.min_segment_s);
            self.segment_start = now;
            self.halted = true;
            return rest;
        }
        let sp = clamp_to_workspace(&sample, &self.limits.workspace);
        self.last_set_point = sp;
        sp
    }

    /// Start again at rest at `pose`, halted until the next target, the
    /// gripper as commanded: after a hold the arm rejoins where it is, not
    /// on the plan it had.
    pub fn restart(&mut self, now: f64, pose: &Isometry3<f64>) {
        let rest = SetPoint::at_rest(pose);
        self.segment = Quintic::new(&rest, &rest.q, self.min_segment_s);
        self.segment_start = now;
        self.last_target_at = None;
        self.halted = true;
        self.last_set_point = rest;
    }

    /// The gripper command in force.
    #[must_use]
    pub fn close_gripper(&self) -> bool {
        self.close_gripper
    }

    /// Open the gripper of a halted hand whose agent is gone, so the part
    /// stays on the table for the other arms. Returns whether it was
    /// closed. A moving hand (targets still arriving) is left alone: its
    /// agent is commanding it.
    pub fn release_abandoned(&mut self) -> bool {
        self.halted && self.open_gripper()
    }

    /// Open the gripper whatever the hand does (a hand stopped by a joint
    /// target's watchdog, whose agent is gone). Returns whether it was
    /// closed.
    pub fn open_gripper(&mut self) -> bool {
        let was_closed = self.close_gripper;
        self.close_gripper = false;
        was_closed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use world_state::{table_pose, wrap_angle, yaw_of, Workspace};

    fn limits() -> Limits {
        Limits {
            max_speed: 0.5,
            max_accel: 2.0,
            max_yaw_rate: 2.0,
            workspace: Workspace::boxed(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(1.0, 1.0, 0.8)),
        }
    }

    fn drive(bridge: &mut Bridge, arm: &mut SimArm, from: f64, to: f64, dt: f64) -> (f64, f64) {
        let (mut peak_v, mut t) = (0.0f64, from);
        let mut last = arm.measured().0.translation.vector;
        while t < to {
            t += dt;
            let sp = bridge.set_point(t);
            arm.command(&sp, bridge.close_gripper(), dt)
                .expect("sim arm");
            let now = arm.measured().0.translation.vector;
            peak_v = peak_v.max((now - last).norm() / dt);
            last = now;
        }
        (peak_v, t)
    }

    #[test]
    fn tracks_a_target_within_the_speed_limit() {
        let start = table_pose(0.0, 0.0, 0.3, 0.0);
        let mut bridge = Bridge::new(&start, limits(), 0.5, 0.05);
        let mut arm = SimArm::new(&start, limits());
        let target = table_pose(0.6, -0.4, 0.2, 1.0);
        bridge.on_target(0.0, &target, true).expect("target");
        // Keep re-sending the target so the watchdog stays quiet.
        let mut t = 0.0;
        let mut peak = 0.0f64;
        while t < 4.0 {
            bridge.on_target(t, &target, true).expect("target");
            let (p, nt) = drive(&mut bridge, &mut arm, t, t + 0.1, 0.005);
            peak = peak.max(p);
            t = nt;
        }
        let (pose, closed) = arm.measured();
        assert!((pose.translation.vector - target.translation.vector).norm() < 1e-3);
        assert!(closed);
        assert!(peak <= 0.5 * 1.01, "peak speed {peak}");
    }

    /// One closed loop as in a cell, drawn from `seed`: the planner derives
    /// every target from the measured hand, seen late (10–110 ms), by a
    /// gradient step toward an attractor pose (translation clipped to 0.1 m,
    /// yaw to 0.5 rad, as the planner clips them); targets come every
    /// 50–150 ms, the control loop runs every 5–15 ms with occasional stalls
    /// of up to 0.35 s (a loaded machine at `--speed 10`). Returns the final
    /// position and yaw errors and the largest set-point speed and yaw rate
    /// as fractions of their limits.
    fn chase(seed: u64) -> (f64, f64, f64, f64) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let limits = limits();
        let mut draw = |lo: f64, hi: f64| rng.random_range(lo..hi);
        let home = table_pose(
            draw(-0.9, 0.9),
            draw(-0.9, 0.9),
            draw(0.1, 0.7),
            draw(-3.0, 3.0),
        );
        let attractor = Vector3::new(draw(-0.95, 0.95), draw(-0.95, 0.95), draw(0.05, 0.75));
        let attractor_yaw = draw(-3.0, 3.0);
        let mut bridge = Bridge::new(&home, limits, 0.5, 0.1);
        let mut arm = SimArm::new(&home, limits);
        let (mut now, mut last, mut next_target) = (0.0, 0.0, 0.0);
        let mut seen: std::collections::VecDeque<(f64, Isometry3<f64>)> =
            std::collections::VecDeque::from([(0.0, home)]);
        let (mut peak_v, mut peak_w) = (0.0f64, 0.0f64);
        while now < 30.0 {
            now += if draw(0.0, 1.0) < 0.02 {
                draw(0.05, 0.35)
            } else {
                draw(0.005, 0.015)
            };
            if now >= next_target {
                let late = now - draw(0.01, 0.11);
                let m = seen
                    .iter()
                    .rev()
                    .find(|(t, _)| *t <= late)
                    .map_or(seen[0].1, |(_, m)| *m);
                let here = m.translation.vector;
                let mut step = 0.4 * (attractor - here);
                if step.norm() > 0.1 {
                    step *= 0.1 / step.norm();
                }
                let to = here + step;
                let yaw = yaw_of(&m);
                let dyaw = (0.4 * wrap_angle(attractor_yaw - yaw)).clamp(-0.5, 0.5);
                let target = table_pose(to.x, to.y, to.z, yaw + dyaw);
                bridge
                    .on_target(now, &target, false)
                    .expect("finite target");
                next_target = now + draw(0.05, 0.15);
            }
            let sp = bridge.set_point(now + (now - last).max(0.01));
            peak_v = peak_v.max(sp.dq.xyz().norm() / limits.max_speed);
            peak_w = peak_w.max(sp.dq[3].abs() / limits.max_yaw_rate);
            arm.command(&sp, false, now - last).expect("sim arm");
            last = now;
            seen.push_back((now, arm.measured().0));
            if seen.len() > 64 {
                seen.pop_front();
            }
        }
        let m = arm.measured().0;
        (
            (m.translation.vector - attractor).norm(),
            wrap_angle(yaw_of(&m) - attractor_yaw).abs(),
            peak_v,
            peak_w,
        )
    }

    #[test]
    fn a_hand_chasing_its_own_measured_pose_converges_without_running_away() {
        // Regression: a set point a hair over the yaw-rate (or speed) limit
        // made every plan fail its limit check, and the bridge coasted at
        // that rate for thousands of seconds: the hand spun, ran past its
        // attractor into a workspace corner and stayed there.
        for seed in 0..200 {
            let (dp, dyaw, v, w) = chase(seed);
            assert!(
                dp < 2e-3 && dyaw < 2e-3,
                "seed {seed}: {dp} m, {dyaw} rad from the attractor"
            );
            assert!(
                v <= 1.002 && w <= 1.002,
                "seed {seed}: speed {v}, yaw rate {w} x limit"
            );
        }
    }

    #[test]
    fn the_watchdog_stops_the_hand_when_targets_stop() {
        let start = table_pose(0.0, 0.0, 0.3, 0.0);
        let mut bridge = Bridge::new(&start, limits(), 0.2, 0.05);
        let mut arm = SimArm::new(&start, limits());
        bridge
            .on_target(0.0, &table_pose(0.9, 0.0, 0.3, 0.0), false)
            .expect("target");
        drive(&mut bridge, &mut arm, 0.0, 0.15, 0.005);
        assert!(!bridge.halted());
        // No more targets: after the watchdog the hand comes to rest short of
        // the far target.
        drive(&mut bridge, &mut arm, 0.15, 3.0, 0.005);
        assert!(bridge.halted());
        let x1 = arm.measured().0.translation.vector.x;
        drive(&mut bridge, &mut arm, 3.0, 4.0, 0.005);
        let x2 = arm.measured().0.translation.vector.x;
        assert!((x2 - x1).abs() < 1e-4, "still moving: {x1} -> {x2}");
        assert!(x2 < 0.6, "stopped early, at {x2}");
    }

    #[test]
    fn only_a_halted_closed_gripper_is_released_when_its_agent_is_gone() {
        let start = table_pose(0.0, 0.0, 0.3, 0.0);
        let mut bridge = Bridge::new(&start, limits(), 0.2, 0.05);
        let mut arm = SimArm::new(&start, limits());
        bridge.on_target(0.0, &start, true).expect("target");
        drive(&mut bridge, &mut arm, 0.0, 0.1, 0.005);
        // Still commanded: the gripper stays closed.
        assert!(!bridge.release_abandoned());
        assert!(bridge.close_gripper());
        drive(&mut bridge, &mut arm, 0.1, 1.0, 0.005);
        assert!(bridge.halted());
        assert!(bridge.release_abandoned());
        assert!(!bridge.close_gripper());
        drive(&mut bridge, &mut arm, 1.0, 1.1, 0.005);
        assert!(!arm.measured().1, "the arm's gripper opened");
        assert!(!bridge.release_abandoned(), "released once");
    }

    #[test]
    fn a_non_finite_set_point_is_never_commanded_the_hand_stops_where_it_was() {
        let start = table_pose(0.3, -0.2, 0.3, 0.0);
        let mut bridge = Bridge::new(&start, limits(), 10.0, 0.05);
        bridge.on_target(0.0, &start, false).expect("target");
        let good = bridge.set_point(0.01);
        // A corrupted segment (nothing public can build one; a defence in depth).
        let mut broken = good;
        broken.q[0] = f64::NAN;
        bridge.segment = Quintic::new(&broken, &good.q, 0.05);
        let sp = bridge.set_point(0.02);
        assert!(sp.is_finite());
        assert!(
            (sp.q - good.q).norm() < 1e-12,
            "stopped where it was: {sp:?}"
        );
        assert!(sp.dq.norm() == 0.0);
        assert!(bridge.halted());
        assert!(bridge.set_point(0.5).is_finite());
        // A new target moves it again.
        bridge
            .on_target(0.6, &table_pose(0.35, -0.2, 0.3, 0.0), false)
            .expect("target");
        assert!(!bridge.halted());
        assert!(bridge.set_point(0.7).is_finite());
    }

    #[test]
    fn targets_outside_the_workspace_are_clamped_and_nan_refused() {
        let start = table_pose(0.0, 0.0, 0.3, 0.0);
        let mut bridge = Bridge::new(&start, limits(), 10.0, 0.05);
        let mut arm = SimArm::new(&start, limits());
        assert_eq!(
            bridge.on_target(0.0, &table_pose(f64::NAN, 0.0, 0.3, 0.0), false),
            Err(TargetError::NotFinite)
        );
        bridge
            .on_target(0.0, &table_pose(5.0, 0.0, -1.0, 0.0), false)
            .expect("clamped");
        drive(&mut bridge, &mut arm, 0.0, 6.0, 0.01);
        let p = arm.measured().0.translation.vector;
        assert!(p.x <= 1.0 + 1e-6 && p.z >= -1e-6, "{p:?}");
    }
}
