//! A simulated Gen3 in joint space, driven through the same path a real arm
//! will be: each control cycle the bridge's Cartesian set point becomes a
//! tool pose (gripper down), inverse kinematics warm-started from the
//! current joints gives the joints, and the joint-space limits move the arm
//! toward them; the measured hand pose is the forward kinematics. Pure
//! state machine: time is an argument. Also: which points of a workspace set
//! an arm at a given base pose cannot reach.

use nalgebra::{Isometry3, Vector3};
use world_state::{table_pose, Workspace};

use crate::bridge::{ArmBackend, BackendError, Condition};
use crate::clearance::{capsules, check_motion, ClearanceLimits, Violation, GEN3_RADII, LINKS};
use crate::gen3::{ArmModel, Joints, HOME};
use crate::holds::Holds;
use crate::ik::{hand_target_in_base, solve, IkParams, IkSolution};
use crate::joint_motion::{brake, step, stopping_configuration, JointState};
use crate::tracking::SetPoint;

/// Another arm as this bridge last heard of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerArm {
    /// Its base pose in the table frame.
    pub base: Isometry3<f64>,
    /// Its last measured joints.
    pub state: JointState,
    /// How old that measurement is, s (simulated time).
    pub age: f64,
}

/// The hand pose (x, y, z, yaw; table frame, z up) of a tool pointing down:
/// the bridge's and the planner's convention.
#[must_use]
pub fn hand_pose_of_tool(base: &Isometry3<f64>, tool_in_base: &Isometry3<f64>) -> Isometry3<f64> {
    let tool = base * tool_in_base;
    let x = tool.rotation * Vector3::x();
    let p = tool.translation.vector;
    table_pose(p.x, p.y, p.z, x.y.atan2(x.x))
}

/// A simulated Gen3: joints integrated within their limits.
#[derive(Debug, Clone)]
pub struct Gen3Arm {
    model: ArmModel,
    base: Isometry3<f64>,
    state: JointState,
    posture: Joints,
    ik: IkParams,
    gripper_closed: bool,
    /// A real gripper's reported state, when it is measured rather than
    /// simulated ([`Self::set_gripper_measured`]).
    gripper_measured: Option<bool>,
    last: Option<IkSolution>,
    /// The other arms, updated by the bridge before each command.
    pub peers: Vec<PeerArm>,
    /// Clearance limits of every motion.
    pub clearance: ClearanceLimits,
    violation: Option<Violation>,
    peer_capsules: Vec<[parry3d_f64::shape::Capsule; LINKS]>,
    /// A real arm's measured joints and their age (s), when the joints are
    /// measured rather than simulated ([`Self::follow_measurements`]).
    measured: Option<Measured>,
    /// Measured joints older than this, s, hold the arm.
    pub measurement_stale_after: f64,
    /// Fastest self-motion toward the preferred posture, rad/s: well below
    /// the joint speed limits, so the drift never lags the tool off target.
    pub self_motion_speed: f64,
    /// The joints to send to the arm's controller this cycle, if any.
    command_out: Option<JointState>,
    /// Measured against commanded at the last command (real arms).
    tracking: Option<TrackingError>,
}

/// The latest measurement of a real arm's joints.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Measured {
    state: Option<JointState>,
    age: f64,
    /// The next fresh measurement restarts the plan there, at rest: at the
    /// start, after stale joints, after a hold.
    restart: bool,
}

/// How far a real arm is from what was commanded: the joint furthest off
/// and by how much, rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingError {
    /// Index of the joint furthest from its command.
    pub joint: usize,
    /// |measured − commanded| of that joint, rad.
    pub error: f64,
}

impl Gen3Arm {
    /// At rest at joints `q` (clamped into range), gripper open. `base` is
    /// the arm's base pose in the table frame.
    #[must_use]
    pub fn new(model: ArmModel, base: Isometry3<f64>, q: &Joints) -> Self {
        let q = model.clamp(q);
        Self {
            model,
            base,
            state: JointState::at_rest(q),
            posture: Joints::from(HOME),
            ik: IkParams::default(),
            gripper_closed: false,
            gripper_measured: None,
            last: None,
            peers: Vec::new(),
            clearance: ClearanceLimits::default(),
            violation: None,
            peer_capsules: Vec::new(),
            measured: None,
            measurement_stale_after: 0.2,
            self_motion_speed: 0.05,
            command_out: None,
            tracking: None,
        }
    }

    /// Drive a real arm: its joints are measured ([`Self::set_measured`]);
    /// the plan starts at rest from the first fresh measurement and then
    /// runs on its own commands (as the controller's own open-loop
    /// interpolation does), compared every cycle with the measurement
    /// ([`Self::tracking_error`]); no command is made while the measurement
    /// is missing or stale (the arm holds), and the plan restarts from the
    /// next fresh one.
    pub fn follow_measurements(&mut self) {
        self.measured = Some(Measured {
            state: None,
            age: f64::INFINITY,
            restart: true,
        });
    }

    /// The arm's measured joints (continuous, see
    /// [`ArmModel::unwrap_near`]) and velocities, and how old they are, s.
    pub fn set_measured(&mut self, state: JointState, age: f64) {
        let restart = self.measured.is_none_or(|m| m.restart);
        self.measured = Some(Measured {
            state: Some(state),
            age,
            restart,
        });
    }

    /// Plan again from the next fresh measurement, at rest (after a hold:
    /// the arm rejoins on fresh state, not on the plan it had).
    pub fn restart_from_measurement(&mut self) {
        if let Some(m) = &mut self.measured {
            m.restart = true;
        }
        self.tracking = None;
    }

    /// The last measured joint state, if any (real arms).
    #[must_use]
    pub fn measured_state(&self) -> Option<JointState> {
        self.measured.and_then(|m| m.state)
    }

    /// How far the measured joints were from the commanded ones at the last
    /// command (real arms, fresh measurements only).
    #[must_use]
    pub fn tracking_error(&self) -> Option<TrackingError> {
        self.tracking
    }

    /// The gripper as the real one reports itself (closed or not): from now
    /// on [`ArmBackend::measured`] says this, not what was commanded.
    pub fn set_gripper_measured(&mut self, closed: bool) {
        self.gripper_measured = Some(closed);
    }

    /// Whether the measured joints are missing or too old to plan from
    /// (always `false` for a simulated arm).
    #[must_use]
    pub fn measurement_stale(&self) -> bool {
        self.measured.is_some_and(|m| {
            m.state.is_none() || !(m.age.is_finite() && m.age <= self.measurement_stale_after)
        })
    }

    /// The joint set point this cycle's command produced for the arm's
    /// controller; `None` when the arm holds (stale measurement).
    pub fn take_command(&mut self) -> Option<JointState> {
        self.command_out.take()
    }

    /// Why the last command held the arm instead of moving it, if it did.
    #[must_use]
    pub fn violation(&self) -> Option<Violation> {
        self.violation
    }

    /// Whether moving from the current state to `next` keeps clear of the
    /// table and the other arms, judged at `next` and where the arm would
    /// stop from it (`clearance` module).
    fn motion_violation(&mut self, next: &JointState) -> Option<Violation> {
        let m = &self.model;
        self.peer_capsules.clear();
        for p in &self.peers {
            let q = stopping_configuration(m, &p.state);
            self.peer_capsules
                .push(capsules(m, &p.base, &q, &GEN3_RADII));
        }
        let from = capsules(
            m,
            &self.base,
            &stopping_configuration(m, &self.state),
            &GEN3_RADII,
        );
        let peers: Vec<(&[parry3d_f64::shape::Capsule; LINKS], f64)> = self
            .peer_capsules
            .iter()
            .zip(&self.peers)
            .map(|(c, p)| (c, p.age))
            .collect();
        [next.q, stopping_configuration(m, next)]
            .iter()
            .find_map(|q| {
                let to = capsules(m, &self.base, q, &GEN3_RADII);
                check_motion(&from, &to, &peers, &self.clearance)
            })
    }

    /// The arm's base pose in the table frame.
    #[must_use]
    pub fn base(&self) -> &Isometry3<f64> {
        &self.base
    }

    /// The commanded (and, simulated, measured) joints.
    #[must_use]
    pub fn joints(&self) -> &JointState {
        &self.state
    }

    /// Whether the last set point's pose was reachable; `None` before the
    /// first command.
    #[must_use]
    pub fn reached(&self) -> Option<bool> {
        self.last.map(|s| s.reached)
    }

    /// The last inverse-kinematics result.
    #[must_use]
    pub fn last_solution(&self) -> Option<&IkSolution> {
        self.last.as_ref()
    }
}

impl Gen3Arm {
    /// Take in the measurement before a command: `false` when the arm must
    /// hold instead (a real arm's joints missing or stale; the plan then
    /// restarts at rest from the next fresh measurement).
    fn begin_command(&mut self) -> bool {
        if let Some(m) = &mut self.measured {
            let stale =
                m.state.is_none() || !(m.age.is_finite() && m.age <= self.measurement_stale_after);
            if stale {
                // Never command from stale joints: hold, and start again at
                // rest from the next fresh measurement.
                self.command_out = None;
                self.tracking = None;
                m.restart = true;
                return false;
            }
            if let Some(measured) = m.state {
                if m.restart {
                    // Start (again) where the arm is, at the speed it has
                    // (within the planning speeds): a plan restarted at rest
                    // under a moving arm would ask the controller to stop it
                    // within one stream lead.
                    let mut start = measured;
                    start.q = self.model.clamp(&measured.q);
                    for (v, j) in start.dq.iter_mut().zip(&self.model.joints) {
                        *v = v.clamp(-j.planning_speed, j.planning_speed);
                    }
                    self.state = start;
                    m.restart = false;
                }
                // The arm should be where the last command put it.
                let off = measured.q - self.state.q;
                self.tracking = off.iter().map(|e| e.abs()).enumerate().fold(
                    None,
                    |worst: Option<TrackingError>, (joint, error)| match worst {
                        Some(w) if w.error >= error || error.is_nan() => Some(w),
                        _ => Some(TrackingError { joint, error }),
                    },
                );
            }
        }
        true
    }

    /// One cycle of `dt` toward `desired` within the joint limits (and, with
    /// `max_tool_speed`, with the tool point no faster than that:
    /// [`Self::within_tool_speed`]), braking instead when the motion would
    /// come too close to the table or another arm ([`Self::violation`]).
    fn move_toward(&mut self, desired: &Joints, max_tool_speed: Option<f64>, dt: f64) {
        let mut next = step(&self.model, &self.state, desired, dt);
        if let Some(cap) = max_tool_speed {
            next = self.within_tool_speed(next, cap, dt);
        }
        self.violation = self.motion_violation(&next);
        self.state = if self.violation.is_some() {
            // Too close to the table or another arm: brake to rest instead.
            brake(&self.model, &self.state, dt)
        } else {
            next
        };
        self.command_out = Some(self.state);
    }
}

impl Gen3Arm {
    /// `next` (one joint step of `dt` from the current state), scaled down
    /// so that the tool point (the forward kinematics) moves no faster than
    /// `max_tool_speed`, m/s, over the cycle: the next state is taken on the
    /// line from braking this cycle ([`brake`]) to `next`, as far toward
    /// `next` as the cap allows. Both ends keep the joint ranges, speeds and
    /// accelerations, and so does every state between them. When even
    /// braking moves the tool faster, the arm brakes (the most it can do).
    /// A cap that is not a positive finite speed caps nothing.
    fn within_tool_speed(&self, next: JointState, max_tool_speed: f64, dt: f64) -> JointState {
        if !(dt.is_finite() && dt > 0.0 && max_tool_speed.is_finite() && max_tool_speed > 0.0) {
            return next;
        }
        let m = &self.model;
        let from = m.fk(&self.state.q).translation.vector;
        let speed = |s: &JointState| (m.fk(&s.q).translation.vector - from).norm() / dt;
        if speed(&next) <= max_tool_speed {
            return next;
        }
        let slowest = brake(m, &self.state, dt);
        if speed(&slowest) >= max_tool_speed {
            return slowest;
        }
        let between = |k: f64| JointState {
            q: slowest.q + (next.q - slowest.q) * k,
            dq: slowest.dq + (next.dq - slowest.dq) * k,
        };
        // Bisection: the tool speed is continuous along the line; 30 halvings
        // leave under 1e-9 of the step.
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if speed(&between(mid)) <= max_tool_speed {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        between(lo)
    }
}

impl ArmBackend for Gen3Arm {
    fn command(&mut self, sp: &SetPoint, close_gripper: bool, dt: f64) -> Result<(), BackendError> {
        if !sp.q.iter().all(|v| v.is_finite()) {
            return Err(BackendError::NonFiniteSetPoint);
        }
        self.gripper_closed = close_gripper;
        if !self.begin_command() {
            return Ok(());
        }
        let target = hand_target_in_base(&self.base, sp.q[0], sp.q[1], sp.q[2], sp.q[3]);
        self.ik.max_null_step = self.self_motion_speed * dt.max(0.0);
        let s = solve(&self.model, &target, &self.state.q, &self.posture, &self.ik);
        // Unreachable: the nearest joints the solver found, still moved
        // within the limits; the bridge reports it.
        self.move_toward(&s.q, None, dt);
        self.last = Some(s);
        Ok(())
    }

    /// No inverse kinematics: the joints themselves, within the same joint
    /// limits and clearance as a hand target's, the tool point no faster
    /// than `max_tool_speed` over each cycle (the joint step scaled down
    /// toward braking where it would be faster).
    fn command_joints(
        &mut self,
        q: &Joints,
        close_gripper: bool,
        max_tool_speed: f64,
        dt: f64,
    ) -> Result<(), BackendError> {
        if !q.iter().all(|v| v.is_finite()) {
            return Err(BackendError::NonFiniteSetPoint);
        }
        self.gripper_closed = close_gripper;
        if !self.begin_command() {
            return Ok(());
        }
        self.move_toward(q, Some(max_tool_speed), dt);
        Ok(())
    }

    fn joint_model(&self) -> Option<&ArmModel> {
        Some(&self.model)
    }

    /// Nothing is sent to a real arm's controller from here: the bridge
    /// sends it a stop.
    fn brake(&mut self, dt: f64) {
        self.state = brake(&self.model, &self.state, dt);
        self.command_out = None;
    }

    fn measured(&self) -> (Isometry3<f64>, bool) {
        let q = self.measured_state().map_or(self.state.q, |m| m.q);
        (
            hand_pose_of_tool(&self.base, &self.model.fk(&q)),
            self.gripper_measured.unwrap_or(self.gripper_closed),
        )
    }

    fn name(&self) -> &'static str {
        "sim-gen3"
    }

    fn set_peers(&mut self, peers: &[PeerArm]) {
        self.peers.clear();
        self.peers.extend_from_slice(peers);
    }

    /// Stale or missing joints and tracking errors exist only for a real
    /// arm's measured joints ([`Self::follow_measurements`]).
    fn condition(&self) -> Condition {
        Condition {
            joints_stale: self.measurement_stale(),
            tracking: self.tracking.map(|t| (t.joint, t.error)),
            ..Condition::default()
        }
    }

    fn rejoin(&mut self) {
        self.restart_from_measurement();
    }

    /// Held on stale joints: the last measurement, at rest, is the best
    /// the other arms' clearance checks can have.
    fn joint_state(&self) -> Option<JointState> {
        Some(self.measured_state().unwrap_or(self.state))
    }

    fn status(&self, _holds: &Holds) -> Vec<(&'static str, serde_json::Value)> {
        vec![
            ("ik_reached", serde_json::json!(self.reached())),
            (
                "clearance",
                serde_json::json!(self.violation.map(|v| v.to_string())),
            ),
        ]
    }

    fn at_rest(&self) -> bool {
        !self.measurement_stale()
            && self
                .measured_state()
                .is_some_and(|m| m.dq.amax() <= AT_REST_RAD_S)
    }
}

/// Joints slower than this, rad/s, are at rest (for a fault reset).
pub const AT_REST_RAD_S: f64 = 0.01;

/// Points of `workspace` (a grid of `n` per axis over its box, corners
/// included, inside its reach ball if it has one) that an arm at `base`
/// cannot reach with the gripper pointing down, tried from Home and from
/// Retract. Empty when the whole grid is reachable.
#[must_use]
pub fn unreachable_points(
    model: &ArmModel,
    base: &Isometry3<f64>,
    workspace: &Workspace,
    n: usize,
) -> Vec<Vector3<f64>> {
    let n = n.max(2);
    let seeds = [Joints::from(HOME), Joints::from(crate::gen3::RETRACT)];
    let params = IkParams::default();
    let mut out = Vec::new();
    #[allow(clippy::cast_precision_loss)]
    let at = |k: usize, lo: f64, hi: f64| lo + (hi - lo) * k as f64 / (n - 1) as f64;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = Vector3::new(
                    at(i, workspace.min.x, workspace.max.x),
                    at(j, workspace.min.y, workspace.max.y),
                    at(k, workspace.min.z, workspace.max.z),
                );
                if workspace
                    .reach
                    .is_some_and(|r| (p - r.base).norm() > r.radius)
                {
                    continue;
                }
                let target = hand_target_in_base(base, p.x, p.y, p.z, 0.0);
                let reached = seeds
                    .iter()
                    .any(|seed| solve(model, &target, seed, seed, &params).reached);
                if !reached {
                    out.push(p);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge::Bridge;
    use crate::gen3::DOF;
    use crate::tracking::Limits;

    fn model() -> ArmModel {
        ArmModel::gen3().expect("shipped model")
    }

    fn limits(ws: Workspace) -> Limits {
        Limits {
            max_speed: 0.25,
            max_accel: 1.0,
            max_yaw_rate: 1.0,
            workspace: ws,
        }
    }

    #[test]
    fn joint_commands_keep_the_tool_point_under_its_speed_cap_within_the_joint_limits() {
        let m = model();
        let mut goal = Joints::from(HOME);
        goal[0] += 2.0;
        goal[3] += 0.3;
        let dt = 0.01;
        // The peak tool speed and the cycles to arrive, under `cap`.
        let run = |cap: f64| {
            let mut arm = Gen3Arm::new(m.clone(), Isometry3::identity(), &Joints::from(HOME));
            let (mut peak, mut cycles): (f64, u32) = (0.0, 0);
            while (arm.joints().q - goal).amax() > 1e-4 && cycles < 5000 {
                let before = *arm.joints();
                arm.command_joints(&goal, false, cap, dt).expect("finite");
                let j = *arm.joints();
                assert!(m.within_limits(&j.q));
                for (i, joint) in m.joints.iter().enumerate() {
                    assert!(j.dq[i].abs() <= joint.planning_speed * (1.0 + 1e-9));
                    let accel = (j.dq[i] - before.dq[i]).abs() / dt;
                    assert!(accel <= joint.planning_accel * (1.0 + 1e-6), "joint {i}");
                }
                let moved = m.fk(&j.q).translation.vector - m.fk(&before.q).translation.vector;
                peak = peak.max(moved.norm() / dt);
                cycles += 1;
            }
            (peak, cycles)
        };
        let (free, free_cycles) = run(f64::INFINITY);
        assert!(free > 0.5, "uncapped, the tool reaches only {free} m/s");
        let (capped, capped_cycles) = run(0.3);
        println!(
            "tool point peak: {free:.3} m/s uncapped ({free_cycles} cycles), \
             {capped:.3} m/s capped at 0.3 ({capped_cycles} cycles)"
        );
        assert!(capped <= 0.3 * (1.0 + 1e-6), "{capped} m/s");
        assert!(capped_cycles < 5000, "never arrived");
        assert!(
            capped_cycles > free_cycles,
            "{capped_cycles} vs {free_cycles}"
        );
    }

    #[test]
    fn the_bridge_drives_the_joint_space_arm_to_a_target_within_the_joint_limits() {
        let m = model();
        let base = Isometry3::translation(0.0, 0.3, 0.0);
        let mut arm = Gen3Arm::new(m.clone(), base, &Joints::from(HOME));
        let (start, _) = arm.measured();
        let ws = Workspace::boxed(Vector3::new(0.2, -0.4, 0.0), Vector3::new(0.8, 0.8, 0.6));
        let mut bridge = Bridge::new(&start, limits(ws), 0.3, 0.1);
        let target = table_pose(0.55, 0.0, 0.1, 0.5);
        let dt = 0.01;
        let mut previous = *arm.joints();
        for k in 0..800 {
            let now = f64::from(k) * dt;
            if k % 10 == 0 {
                bridge.on_target(now, &target, false).expect("finite");
            }
            let sp = bridge.set_point(now);
            arm.command(&sp, bridge.close_gripper(), dt)
                .expect("finite");
            let j = arm.joints();
            assert!(m.within_limits(&j.q));
            for i in 0..DOF {
                let joint = &m.joints[i];
                assert!(j.dq[i].abs() <= joint.planning_speed * (1.0 + 1e-9));
                assert!(
                    (j.dq[i] - previous.dq[i]).abs() <= joint.planning_accel * dt * (1.0 + 1e-6)
                );
            }
            previous = *j;
        }
        let (end, _) = arm.measured();
        let err = (end.translation.vector - target.translation.vector).norm();
        assert!(err < 2e-3, "hand {err} m from the target");
        assert!(arm.reached() == Some(true));
        let yaw = world_state::yaw_of(&end);
        assert!((yaw - 0.5).abs() < 1e-2, "{yaw}");
    }

    #[test]
    fn an_arm_in_the_way_holds_the_joint_space_arm_with_the_reason() {
        let m = model();
        let base = Isometry3::translation(0.0, 0.3, 0.0);
        let mut arm = Gen3Arm::new(m.clone(), base, &Joints::from(crate::gen3::RETRACT));
        // Another Gen3 across the table, its gripper parked where this arm
        // is sent, measured just now.
        let other_base = Isometry3::from_parts(
            nalgebra::Translation3::new(1.1, 0.3, 0.0),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        );
        let parked = hand_target_in_base(&other_base, 0.52, 0.3, 0.22, 0.0);
        let q = solve(
            &m,
            &parked,
            &Joints::from(HOME),
            &Joints::from(HOME),
            &IkParams::default(),
        );
        assert!(q.reached);
        let other = JointState::at_rest(q.q);
        arm.peers.push(PeerArm {
            base: other_base,
            state: other,
            age: 0.01,
        });
        let goal = SetPoint::at_rest(&table_pose(0.5, 0.3, 0.2, 0.0));
        let start = capsules(&m, &base, &arm.joints().q, &GEN3_RADII);
        let theirs = capsules(&m, &other_base, &other.q, &GEN3_RADII);
        assert!(
            crate::clearance::distance(&start, &theirs) > 0.1,
            "starts clear"
        );
        let mut held = false;
        for _ in 0..400 {
            arm.command(&goal, false, 0.01).expect("finite");
            held |= matches!(arm.violation(), Some(Violation::Arm { .. }));
        }
        assert!(held, "never held");
        let mine = capsules(&m, &base, &arm.joints().q, &GEN3_RADII);
        assert!(crate::clearance::distance(&mine, &theirs) >= 0.05 - 0.005);
        // The other arm goes: the motion resumes.
        arm.peers.clear();
        for _ in 0..400 {
            arm.command(&goal, false, 0.01).expect("finite");
        }
        assert_eq!(arm.violation(), None);
        let (end, _) = arm.measured();
        assert!((end.translation.vector - goal.pose().translation.vector).norm() < 0.01);
    }

    #[test]
    fn a_real_arm_is_commanded_only_from_fresh_measurements() {
        let m = model();
        let mut arm = Gen3Arm::new(m.clone(), Isometry3::identity(), &Joints::from(HOME));
        arm.follow_measurements();
        let goal = SetPoint::at_rest(&table_pose(0.5, 0.1, 0.2, 0.0));
        // No measurement yet: hold.
        arm.command(&goal, false, 0.01).expect("finite");
        assert!(arm.measurement_stale());
        assert_eq!(arm.take_command(), None);
        // The arm follows what is commanded (mock hardware), 10 ms old.
        let mut q = Joints::from(HOME);
        for _ in 0..500 {
            arm.set_measured(JointState::at_rest(q), 0.01);
            arm.command(&goal, false, 0.01).expect("finite");
            let sent = arm.take_command().expect("fresh: a command");
            assert!(m.within_limits(&sent.q));
            assert!(arm.tracking_error().expect("measured").error < 0.02);
            q = sent.q;
        }
        let (pose, _) = arm.measured();
        let err = (pose.translation.vector - goal.pose().translation.vector).norm();
        assert!(err < 0.005, "{err} m, reached {:?}", arm.reached());
        // The measurements stop: nothing more is sent.
        arm.set_measured(JointState::at_rest(q), 0.5);
        arm.command(&goal, false, 0.01).expect("finite");
        assert!(arm.measurement_stale());
        assert_eq!(arm.take_command(), None);
    }

    #[test]
    fn an_arm_that_does_not_follow_shows_a_growing_tracking_error_and_restarts_where_it_is() {
        let m = model();
        let mut arm = Gen3Arm::new(m.clone(), Isometry3::identity(), &Joints::from(HOME));
        arm.follow_measurements();
        let goal = SetPoint::at_rest(&table_pose(0.5, 0.1, 0.2, 0.0));
        // The controller ignores every command: the arm stays at Home.
        let still = JointState::at_rest(Joints::from(HOME));
        let mut worst = 0.0f64;
        for _ in 0..100 {
            arm.set_measured(still, 0.01);
            arm.command(&goal, false, 0.01).expect("finite");
            worst = worst.max(arm.tracking_error().expect("fresh").error);
        }
        assert!(worst > 0.2, "{worst}");
        // Restarted, the plan begins again where the arm is.
        arm.restart_from_measurement();
        arm.set_measured(still, 0.01);
        arm.command(&goal, false, 0.01).expect("finite");
        assert!(arm.tracking_error().expect("fresh").error < 1e-12);
        let sent = arm.take_command().expect("a command");
        assert!((sent.q - still.q).amax() < 0.01);
    }

    #[test]
    fn an_out_of_reach_set_point_is_flagged_and_the_joints_stay_in_range() {
        let m = model();
        let mut arm = Gen3Arm::new(m.clone(), Isometry3::identity(), &Joints::from(HOME));
        let far = SetPoint::at_rest(&table_pose(2.0, 0.0, 0.2, 0.0));
        for _ in 0..200 {
            arm.command(&far, false, 0.01).expect("finite");
            assert!(m.within_limits(&arm.joints().q));
        }
        assert_eq!(arm.reached(), Some(false));
        let nan = SetPoint::at_rest(&table_pose(f64::NAN, 0.0, 0.2, 0.0));
        assert!(arm.command(&nan, false, 0.01).is_err());
    }

    #[test]
    fn a_set_larger_than_the_arm_reaches_names_the_points_it_cannot_reach() {
        let m = model();
        let base = Isometry3::identity();
        let near = Workspace::boxed(
            Vector3::new(0.3, -0.25, 0.05),
            Vector3::new(0.55, 0.25, 0.3),
        );
        let missed = unreachable_points(&m, &base, &near, 3);
        assert!(missed.is_empty(), "{missed:?}");
        let table = Workspace::boxed(Vector3::new(-1.6, -1.2, 0.0), Vector3::new(1.6, 1.8, 0.6));
        let out = unreachable_points(&m, &base, &table, 3);
        assert!(out
            .iter()
            .any(|p| (p - Vector3::new(1.6, 1.8, 0.6)).norm() < 1e-9));
    }

    /// The tool point's reach with the gripper down, by height above the
    /// base and distance from its axis (three directions each, from Home or
    /// Retract): printed as a map, and its shape checked. A table-mounted
    /// Gen3 reaches parts on the table only in an annulus.
    #[test]
    fn the_gripper_down_reach_at_table_level_is_an_annulus() {
        let m = model();
        let base = Isometry3::identity();
        let reach = |r: f64, z: f64| {
            [0.0f64, 1.0, 2.0].iter().all(|a| {
                let t = hand_target_in_base(&base, r * a.cos(), r * a.sin(), z, 0.3);
                [Joints::from(HOME), Joints::from(crate::gen3::RETRACT)]
                    .iter()
                    .any(|s| solve(&m, &t, s, s, &IkParams::default()).reached)
            })
        };
        for z in [-0.28, -0.1, 0.02, 0.2, 0.35] {
            let line: String = (0..20)
                .map(|i| {
                    if reach(f64::from(i) * 0.05, z) {
                        '#'
                    } else {
                        '.'
                    }
                })
                .collect();
            println!("z {z:+.2} m: {line}  (r = 0.00 .. 0.95 m, step 0.05)");
        }
        assert!(!reach(0.1, 0.02), "too close to the base");
        assert!(reach(0.3, 0.02) && reach(0.65, 0.02));
        assert!(!reach(0.8, 0.02), "beyond the arm");
    }
}
