//! What the bridge streams to ros2_kortex's `joint_trajectory_controller`,
//! and that controller's acceptance rules, checked on every message before
//! it is sent. Pure: joint states in, messages out.
//!
//! The rules are those of `validate_trajectory_msg` in ros-controls/
//! ros2_controllers (`joint_trajectory_controller/src/joint_trajectory_controller.cpp`,
//! branches jazzy, kilted, master) with ros2_kortex's parameters
//! (`kortex_description/arms/gen3/7dof/config/ros2_controllers.yaml`):
//! `allow_partial_joints_goal: false` and, on Jazzy and later,
//! `allow_nonzero_velocity_at_trajectory_end: false` (the default; true only
//! on Humble). A topic command that breaks one is dropped by the controller
//! with a log line and no reply, so the bridge never sends one.
//!
//! How the arm is streamed (`docs/kinova.md`, *Commands the controller
//! accepts*): every control cycle a two-point window, `header.stamp` 0 ("start
//! now"):
//!
//! 1. where the bridge's joint plan puts the arm `lead` seconds from now, with
//!    its velocities: the controller splices it onto the arm's current state
//!    (a cubic in each joint) and reaches it on time if no newer window comes;
//! 2. where the arm comes to rest from there braking every joint in sync
//!    ([`crate::joint_motion::braking`]), zero velocities, at the time that
//!    takes: the controller's cubic between the two is then exactly a
//!    constant deceleration, with no overshoot.
//!
//! The next window replaces this one long before point 1 is reached, so the
//! arm follows point 1's sequence; if the stream stops (bridge killed,
//! network cut) the arm brakes to rest along point 2 instead of holding a
//! velocity or jumping. The last point is always still, as the controller
//! requires.

use crate::gen3::{ArmModel, Joints, DOF};
use crate::joint_motion::{braking, JointState};
use crate::ros2::msgs::{Duration, JointTrajectory, JointTrajectoryPoint};

/// Why the controller would refuse a trajectory (its log line's meaning).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejected {
    /// No joint names, or no points.
    #[error("empty trajectory (no joint names or no points)")]
    Empty,
    /// A joint name the controller does not command, a missing or repeated
    /// one (partial goals are not allowed).
    #[error("joint names do not match the controller's joints: {0}")]
    JointNames(String),
    /// `positions` of another size than `joint_names`, or `velocities` /
    /// `accelerations` neither empty nor of that size.
    #[error("point {point}: {field} has {got} values for {want} joints")]
    Sizes {
        /// Point index.
        point: usize,
        /// Which field.
        field: &'static str,
        /// Values found.
        got: usize,
        /// Joints named.
        want: usize,
    },
    /// Efforts are not supported by the controller.
    #[error("point {0}: effort fields are not supported")]
    Effort(usize),
    /// `time_from_start` not strictly increasing.
    #[error("time_from_start is not strictly increasing after point {0}")]
    TimeNotIncreasing(usize),
    /// The last point moves.
    #[error("velocity of last trajectory point of joint {0} is not zero")]
    MovingLastPoint(String),
    /// The last point accelerates.
    #[error("acceleration of last trajectory point of joint {0} is not zero")]
    AcceleratingLastPoint(String),
    /// A non-zero `header.stamp` (the bridge always sends 0, "now").
    #[error("header.stamp is not 0")]
    Stamped,
    /// NaN or infinite values (the controller would pass them to the arm).
    #[error("point {0}: non-finite value")]
    NonFinite(usize),
}

/// Check `msg` against the controller's rules for the joints `names`.
///
/// # Errors
/// The first rule it breaks.
pub fn check(msg: &JointTrajectory, names: &[String]) -> Result<(), Rejected> {
    if msg.joint_names.is_empty() || msg.points.is_empty() {
        return Err(Rejected::Empty);
    }
    if msg.header.stamp.sec != 0 || msg.header.stamp.nanosec != 0 {
        return Err(Rejected::Stamped);
    }
    let n = msg.joint_names.len();
    if n != names.len() {
        return Err(Rejected::JointNames(format!(
            "{n} named, the controller has {}",
            names.len()
        )));
    }
    for (i, name) in msg.joint_names.iter().enumerate() {
        if !names.contains(name) {
            return Err(Rejected::JointNames(format!("`{name}` is not one")));
        }
        if msg.joint_names[..i].contains(name) {
            return Err(Rejected::JointNames(format!("`{name}` twice")));
        }
    }
    let mut last_time: Option<Duration> = None;
    for (k, p) in msg.points.iter().enumerate() {
        if p.positions.len() != n {
            return Err(Rejected::Sizes {
                point: k,
                field: "positions",
                got: p.positions.len(),
                want: n,
            });
        }
        for (field, values) in [
            ("velocities", &p.velocities),
            ("accelerations", &p.accelerations),
        ] {
            if !values.is_empty() && values.len() != n {
                return Err(Rejected::Sizes {
                    point: k,
                    field,
                    got: values.len(),
                    want: n,
                });
            }
        }
        if !p.effort.is_empty() {
            return Err(Rejected::Effort(k));
        }
        let all = p
            .positions
            .iter()
            .chain(&p.velocities)
            .chain(&p.accelerations);
        if !all.copied().all(f64::is_finite) {
            return Err(Rejected::NonFinite(k));
        }
        let t = p.time_from_start;
        if let Some(before) = last_time {
            if (t.sec, t.nanosec) <= (before.sec, before.nanosec) {
                return Err(Rejected::TimeNotIncreasing(k - 1));
            }
        }
        last_time = Some(t);
    }
    if let Some(last) = msg.points.last() {
        for (i, v) in last.velocities.iter().enumerate() {
            if *v != 0.0 {
                return Err(Rejected::MovingLastPoint(msg.joint_names[i].clone()));
            }
        }
        for (i, a) in last.accelerations.iter().enumerate() {
            if *a != 0.0 {
                return Err(Rejected::AcceleratingLastPoint(msg.joint_names[i].clone()));
            }
        }
    }
    Ok(())
}

fn point(q: &Joints, dq: &Joints, at: f64) -> Option<JointTrajectoryPoint> {
    Some(JointTrajectoryPoint {
        positions: q.iter().copied().collect(),
        velocities: dq.iter().copied().collect(),
        time_from_start: Duration::from_secs(at)?,
        ..JointTrajectoryPoint::default()
    })
}

/// Shortest time between a window's two points, s: a window whose first
/// point is already still still has a later, still last point.
pub const MIN_REST_GAP_S: f64 = 0.01;

/// The window streamed each cycle (module docs): `next`, the arm's planned
/// state `lead` seconds from now, then rest where braking from it ends.
/// `None` for a non-finite state or a non-positive `lead`.
#[must_use]
pub fn window(
    model: &ArmModel,
    names: &[String; DOF],
    next: &JointState,
    lead: f64,
) -> Option<JointTrajectory> {
    if !(lead.is_finite() && lead > 0.0) {
        return None;
    }
    let b = braking(model, next);
    Some(JointTrajectory {
        joint_names: names.to_vec(),
        points: vec![
            point(&next.q, &next.dq, lead)?,
            point(&b.rest, &Joints::zeros(), lead + b.time.max(MIN_REST_GAP_S))?,
        ],
        ..JointTrajectory::default()
    })
}

/// A stop: from the measured state, to rest where braking at the planning
/// deceleration ends, in the time that takes (at least `min_s`); one still
/// point.
#[must_use]
pub fn stop(
    model: &ArmModel,
    names: &[String; DOF],
    measured: &JointState,
    min_s: f64,
) -> Option<JointTrajectory> {
    let b = braking(model, measured);
    let at = b.time.max(min_s).max(MIN_REST_GAP_S);
    Some(JointTrajectory {
        joint_names: names.to_vec(),
        points: vec![point(&b.rest, &Joints::zeros(), at)?],
        ..JointTrajectory::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gen3::HOME;

    fn model() -> ArmModel {
        ArmModel::gen3().expect("shipped model")
    }

    fn names() -> [String; DOF] {
        model().joint_names("")
    }

    fn moving() -> JointState {
        JointState {
            q: Joints::from(HOME),
            dq: Joints::from([0.3, -0.2, 0.5, 0.1, -0.8, 0.0, 0.4]),
        }
    }

    #[test]
    fn every_window_and_stop_passes_the_controllers_rules_and_ends_still() {
        let m = model();
        for state in [moving(), JointState::at_rest(Joints::from(HOME))] {
            let w = window(&m, &names(), &state, 0.02).expect("finite");
            check(&w, &names()).expect("accepted");
            assert_eq!(w.points.len(), 2);
            assert_eq!(
                w.points[0].velocities,
                state.dq.iter().copied().collect::<Vec<_>>()
            );
            assert!(w.points[1].velocities.iter().all(|v| *v == 0.0));
            let s = stop(&m, &names(), &state, 0.05).expect("finite");
            check(&s, &names()).expect("accepted");
        }
        // Braking from 0.8 rad/s at joint 5's 10 rad/s² vs joint 3's 0.5 at 1.
        let w = window(&m, &names(), &moving(), 0.02).expect("finite");
        let end = w.points[1].time_from_start;
        assert!(
            (f64::from(end.nanosec) * 1e-9 - 0.52).abs() < 1e-6,
            "{end:?}"
        );
        // Rest is where braking in sync ends (joint 3, the slowest, 0.5 s):
        // joint 3 goes 0.5·0.5/2 = 0.125 rad further, joint 5 −0.8·0.5/2.
        assert!((w.points[1].positions[2] - (HOME[2] + 0.125)).abs() < 1e-9);
        assert!((w.points[1].positions[4] - (HOME[4] - 0.2)).abs() < 1e-9);
    }

    #[test]
    fn the_rules_refuse_what_the_controller_refuses() {
        let m = model();
        let ok = window(&m, &names(), &moving(), 0.02).expect("finite");
        // Yesterday's bridge: one point, moving. The controller drops it.
        let mut one = ok.clone();
        one.points.truncate(1);
        assert!(
            matches!(check(&one, &names()), Err(Rejected::MovingLastPoint(j)) if j == "joint_1")
        );
        // Positions only is accepted.
        one.points[0].velocities.clear();
        check(&one, &names()).expect("positions only");
        let mut bad = ok.clone();
        bad.points[1].time_from_start = bad.points[0].time_from_start;
        assert_eq!(check(&bad, &names()), Err(Rejected::TimeNotIncreasing(0)));
        let mut bad = ok.clone();
        bad.points[0].velocities.pop();
        assert!(matches!(
            check(&bad, &names()),
            Err(Rejected::Sizes {
                field: "velocities",
                ..
            })
        ));
        let mut bad = ok.clone();
        bad.joint_names[6] = "joint_1".into();
        assert!(matches!(
            check(&bad, &names()),
            Err(Rejected::JointNames(_))
        ));
        let mut bad = ok.clone();
        bad.joint_names.pop();
        assert!(matches!(
            check(&bad, &names()),
            Err(Rejected::JointNames(_))
        ));
        let mut bad = ok.clone();
        bad.header.stamp.sec = 5;
        assert_eq!(check(&bad, &names()), Err(Rejected::Stamped));
        let mut bad = ok.clone();
        bad.points[0].positions[3] = f64::NAN;
        assert_eq!(check(&bad, &names()), Err(Rejected::NonFinite(0)));
        let mut bad = ok.clone();
        bad.points[1].accelerations = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        assert!(matches!(
            check(&bad, &names()),
            Err(Rejected::AcceleratingLastPoint(_))
        ));
        let mut bad = ok;
        bad.points[0].effort = vec![0.0; DOF];
        assert_eq!(check(&bad, &names()), Err(Rejected::Effort(0)));
        // Joints in another order are matched by name: accepted.
        let mut shuffled = window(&m, &names(), &moving(), 0.02).expect("finite");
        shuffled.joint_names.swap(0, 1);
        check(&shuffled, &names()).expect("any order");
        assert!(window(&m, &names(), &moving(), 0.0).is_none());
        let nan = JointState {
            q: Joints::from([f64::NAN; DOF]),
            dq: Joints::zeros(),
        };
        assert!(window(&m, &names(), &nan, 0.02).is_none_or(|w| check(&w, &names()).is_err()));
    }
}
