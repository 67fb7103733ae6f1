//! Joint-space motion limits: whatever joints are asked for, the commanded
//! joints stay inside their ranges and within the planning speed and
//! acceleration of every joint, and can always stop before a range end.
//! Pure math: time is an argument.

use crate::gen3::{ArmModel, Joints, DOF};

/// The commanded joint state: positions and velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Positions, rad.
    pub q: Joints,
    /// Velocities, rad/s.
    pub dq: Joints,
}

impl JointState {
    /// At rest at `q`.
    #[must_use]
    pub fn at_rest(q: Joints) -> Self {
        Self {
            q,
            dq: Joints::zeros(),
        }
    }
}

/// The fastest speed toward a stop `distance` away (≥ 0) that one step of
/// `dt` at that speed followed by braking at `accel` still meets:
/// `v·dt + v²/(2a) ≤ d`.
fn stopping_speed(distance: f64, accel: f64, dt: f64) -> f64 {
    let d = distance.max(0.0);
    -accel * dt + ((accel * dt).powi(2) + 2.0 * accel * d).sqrt()
}

/// One control cycle of `dt` seconds from `state` toward `desired`: every
/// joint moves at most at its planning speed, changes speed by at most its
/// planning acceleration times `dt`, does not overshoot the desired
/// position, and never passes a range end (it brakes in time). A joint whose
/// desired value is not finite brakes to rest. `state` must itself be within
/// the limits (the bridge starts at rest at a measured, clamped position).
#[must_use]
pub fn step(model: &ArmModel, state: &JointState, desired: &Joints, dt: f64) -> JointState {
    if !(dt.is_finite() && dt > 0.0) {
        return *state;
    }
    let mut next = *state;
    for i in 0..DOF {
        let joint = &model.joints[i];
        let (q, v) = (state.q[i], state.dq[i]);
        let a = joint.planning_accel;
        let vmax = joint.planning_speed;
        let want = if desired[i].is_finite() {
            let to_go = desired[i] - q;
            // Arrive without overshoot: no faster than one can stop from.
            let cap = stopping_speed(to_go.abs(), a, dt).min(vmax);
            (to_go / dt).clamp(-cap, cap)
        } else {
            0.0
        };
        let mut v_new = want.clamp(v - a * dt, v + a * dt);
        if let Some((lo, hi)) = joint.range {
            // Never faster toward a range end than one can stop from.
            let up = stopping_speed(hi - q, a, dt);
            let down = stopping_speed(q - lo, a, dt);
            v_new = v_new.clamp(-down, up);
            // From a state within the limits the braking bound never asks
            // for more than `a`; keep the acceleration bound regardless.
            v_new = v_new.clamp(v - a * dt, v + a * dt);
        }
        v_new = v_new.clamp(-vmax, vmax);
        next.dq[i] = v_new;
        next.q[i] = q + v_new * dt;
        if let Some((lo, hi)) = joint.range {
            next.q[i] = next.q[i].clamp(lo, hi);
        }
    }
    next
}

/// How braking from `state` goes: every joint slows in proportion, so all
/// stop together in `time` seconds, each at the constant deceleration
/// `|v| / time` and along a straight line to `rest = q + v·time/2`. `time` is
/// the slowest joint's time at its planning deceleration (`max |v|/a`), so
/// no joint brakes harder than its planning deceleration, unless a limited
/// joint would then pass its range end: then `time` shortens until it stops
/// at the end, and the others brake harder in proportion. Synchronised, one
/// still point at `rest` after `time` is exactly this motion for a
/// controller that interpolates a cubic (ros2_controllers' joint trajectory
/// controller): the cubic from `(q, v)` to `(q + v·time/2, 0)` is the
/// constant deceleration, with no overshoot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Braking {
    /// Where the arm comes to rest.
    pub rest: Joints,
    /// How long braking takes, s.
    pub time: f64,
}

/// The synchronised stop from `state` ([`Braking`]).
#[must_use]
pub fn braking(model: &ArmModel, state: &JointState) -> Braking {
    let mut time: f64 = (0..DOF)
        .map(|i| state.dq[i].abs() / model.joints[i].planning_accel)
        .fold(0.0, f64::max);
    for i in 0..DOF {
        let (q, v) = (state.q[i], state.dq[i]);
        if let Some((lo, hi)) = model.joints[i].range {
            if v != 0.0 {
                let room = if v > 0.0 { hi - q } else { q - lo }.max(0.0);
                time = time.min(2.0 * room / v.abs());
            }
        }
    }
    let mut rest = state.q;
    for i in 0..DOF {
        rest[i] += state.dq[i] * time / 2.0;
        if let Some((lo, hi)) = model.joints[i].range {
            rest[i] = rest[i].clamp(lo, hi);
        }
    }
    Braking { rest, time }
}

/// One cycle of braking ([`Braking`]): every joint slows in proportion so
/// that all stop together (never reversing), within range.
#[must_use]
pub fn brake(model: &ArmModel, state: &JointState, dt: f64) -> JointState {
    if !(dt.is_finite() && dt > 0.0) {
        return *state;
    }
    let b = braking(model, state);
    if b.time <= dt {
        return JointState::at_rest(b.rest);
    }
    let keep = 1.0 - dt / b.time;
    let mut next = *state;
    for i in 0..DOF {
        let (v, v_new) = (state.dq[i], state.dq[i] * keep);
        next.dq[i] = v_new;
        next.q[i] = state.q[i] + 0.5 * (v + v_new) * dt;
        if let Some((lo, hi)) = model.joints[i].range {
            next.q[i] = next.q[i].clamp(lo, hi);
        }
    }
    next
}

/// Where the arm comes to rest if it brakes from `state` now
/// ([`braking`]): the configuration the bridge checks for clearance before
/// it commands a motion, and where a streamed stop ends.
#[must_use]
pub fn stopping_configuration(model: &ArmModel, state: &JointState) -> Joints {
    braking(model, state).rest
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn model() -> ArmModel {
        ArmModel::gen3().expect("shipped model")
    }

    fn target() -> impl Strategy<Value = Joints> {
        let value = prop_oneof![
            4 => -4.0f64..4.0,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => -1e9f64..1e9,
        ];
        proptest::array::uniform7(value).prop_map(Joints::from)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn no_sequence_of_targets_breaks_a_range_speed_or_acceleration_limit(
            start in proptest::array::uniform7(-2.0f64..2.0),
            targets in proptest::collection::vec((target(), 1usize..40), 1..12),
            dt in 0.001f64..0.02,
        ) {
            let m = model();
            let mut s = JointState::at_rest(m.clamp(&Joints::from(start)));
            for (desired, cycles) in targets {
                for _ in 0..cycles {
                    let n = step(&m, &s, &desired, dt);
                    for (i, j) in m.joints.iter().enumerate() {
                        prop_assert!(n.q[i].is_finite() && n.dq[i].is_finite());
                        if let Some((lo, hi)) = j.range {
                            prop_assert!((lo..=hi).contains(&n.q[i]), "joint {i} at {}", n.q[i]);
                        }
                        prop_assert!(n.dq[i].abs() <= j.planning_speed * (1.0 + 1e-9));
                        let accel = (n.dq[i] - s.dq[i]).abs() / dt;
                        prop_assert!(accel <= j.planning_accel * (1.0 + 1e-6), "joint {i}: {accel} rad/s²");
                        // Position follows velocity (no jumps).
                        prop_assert!((n.q[i] - s.q[i]).abs() <= j.planning_speed * dt * (1.0 + 1e-9));
                    }
                    s = n;
                }
            }
        }
    }

    #[test]
    fn a_reachable_target_is_reached_and_held_without_overshoot() {
        let m = model();
        let mut s = JointState::at_rest(Joints::zeros());
        let goal = Joints::from([0.5, -0.3, 0.2, 1.0, -0.4, 0.6, 0.1]);
        let mut overshoot: f64 = 0.0;
        for _ in 0..3000 {
            s = step(&m, &s, &goal, 0.01);
            for i in 0..DOF {
                let past = (s.q[i] - goal[i]) * goal[i].signum();
                overshoot = overshoot.max(past);
            }
        }
        assert!((s.q - goal).amax() < 1e-6, "{:?}", s.q - goal);
        assert!(s.dq.amax() < 1e-6);
        assert!(overshoot < 1e-6, "{overshoot}");
    }

    #[test]
    fn braking_stops_where_the_stopping_configuration_said_within_the_limits() {
        let m = model();
        let mut s = JointState::at_rest(Joints::zeros());
        let goal = Joints::from_element(2.0);
        for _ in 0..60 {
            s = step(&m, &s, &goal, 0.01);
        }
        assert!(s.dq.amax() > 0.3, "moving");
        let predicted = stopping_configuration(&m, &s);
        let dt = 0.01;
        for _ in 0..500 {
            let n = brake(&m, &s, dt);
            for (i, j) in m.joints.iter().enumerate() {
                assert!((n.dq[i] - s.dq[i]).abs() <= j.planning_accel * dt * (1.0 + 1e-9));
                assert!(n.dq[i] * s.dq[i] >= 0.0, "never reverses");
            }
            // In sync: every moving joint keeps the same share of its speed.
            if let Some(k) = (0..DOF).find(|&k| s.dq[k].abs() > 1e-6) {
                let share = n.dq[k] / s.dq[k];
                for i in 0..DOF {
                    assert!((n.dq[i] - share * s.dq[i]).abs() < 1e-9);
                }
            }
            s = n;
        }
        assert_eq!(s.dq.amax(), 0.0);
        // The discrete brake stops within one cycle's travel of the prediction.
        assert!((s.q - predicted).amax() < 0.01, "{:?}", s.q - predicted);
    }

    #[test]
    fn near_a_range_end_braking_shortens_to_stop_at_the_end_not_past_it() {
        let m = model();
        // Joint 2 at 2.2 of 2.24 at 0.5 rad/s, joint 1 faster: braking at
        // the planning deceleration would take 0.8 s and pass the end.
        let mut s = JointState::at_rest(Joints::zeros());
        s.q[1] = 2.2;
        s.dq[1] = 0.5;
        s.dq[0] = 0.8;
        let b = braking(&m, &s);
        assert!((b.time - 0.16).abs() < 1e-9, "{}", b.time);
        assert!((b.rest[1] - 2.24).abs() < 1e-9);
        let mut peak = s.q[1];
        for _ in 0..100 {
            s = brake(&m, &s, 0.01);
            peak = peak.max(s.q[1]);
        }
        assert!(peak <= 2.24 + 1e-12, "{peak}");
        assert_eq!(s.dq.amax(), 0.0);
    }

    #[test]
    fn a_target_past_a_range_end_stops_at_the_end() {
        let m = model();
        let mut s = JointState::at_rest(Joints::zeros());
        let mut goal = Joints::zeros();
        goal[1] = 10.0;
        for _ in 0..1000 {
            s = step(&m, &s, &goal, 0.01);
        }
        assert!((s.q[1] - 2.24).abs() < 1e-6, "{}", s.q[1]);
        assert!(s.dq[1].abs() < 1e-6);
    }
}
