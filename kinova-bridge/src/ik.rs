//! Inverse kinematics of the redundant 7-DoF arm: damped least squares on the
//! 6-D tool-pose error (Nakamura & Hanafusa, Wampler), the damping
//! `λ² = min(‖e‖², λ²_max)` (error-dependent, as in Sugihara's
//! Levenberg-Marquardt IK, so it vanishes at the solution), warm-started from
//! the current joints; then a self-motion step in the null space of the
//! Jacobian: a posture preference and joint-limit avoidance.
//! Pure math: no I/O, no allocation.
//!
//! The planner's hand target is `(x, y, z, ψ)` with the gripper pointing down
//! at the table ([`hand_target_in_base`]); every solve is of a full pose, so
//! the one redundant degree of freedom is what the null-space task shapes.

use nalgebra::{Isometry3, Matrix6, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::gen3::{ArmModel, Joints, DOF};

/// Settings of [`solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkParams {
    /// Iterations at most.
    pub max_iterations: usize,
    /// Success when the tool point is this close, m.
    pub position_tolerance: f64,
    /// Success when the tool orientation is this close, rad.
    pub orientation_tolerance: f64,
    /// Largest damping `λ_max` of the least-squares step.
    pub max_damping: f64,
    /// Largest joint change of one iteration, rad.
    pub max_step: f64,
    /// Gain of the posture preference in the null space.
    pub posture_gain: f64,
    /// Gain of the joint-limit avoidance in the null space.
    pub limit_gain: f64,
    /// Largest joint change of the self-motion step, rad per solve.
    pub max_null_step: f64,
}

impl Default for IkParams {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            position_tolerance: 1e-5,
            orientation_tolerance: 1e-5,
            max_damping: 0.1,
            max_step: 0.4,
            posture_gain: 0.05,
            limit_gain: 0.2,
            max_null_step: 0.01,
        }
    }
}

/// What [`solve`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// The joints: within every range; the nearest the solver got when the
    /// target is out of reach.
    pub q: Joints,
    /// Remaining distance of the tool point, m.
    pub position_error: f64,
    /// Remaining angle of the tool orientation, rad.
    pub orientation_error: f64,
    /// Iterations used.
    pub iterations: usize,
    /// Within both tolerances.
    pub reached: bool,
}

/// The tool pose the planner's hand target asks for, in the arm's base
/// frame: the grasp point at `(x, y, z)` of the table frame, the gripper
/// pointing down (tool z along the table's −z) and turned by `yaw` about the
/// table's z. `base` is the arm's base pose in the table frame.
#[must_use]
pub fn hand_target_in_base(
    base: &Isometry3<f64>,
    x: f64,
    y: f64,
    z: f64,
    yaw: f64,
) -> Isometry3<f64> {
    let down = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    base.inverse() * Isometry3::from_parts(Translation3::new(x, y, z), down)
}

/// The 6-D error `(p* − p, log(R* Rᵀ))` of `pose` against `target`.
#[must_use]
pub fn pose_error(pose: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - pose.translation.vector;
    let dw = (target.rotation * pose.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dw.x, dw.y, dw.z)
}

/// Solve for joints that put the tool at `target` (base frame), starting
/// from `seed` (the current joints). Two stages: damped least squares on the
/// pose error until it is within tolerance; then one self-motion step in the
/// null space of the Jacobian toward `posture` and away from the range ends
/// (at most [`IkParams::max_null_step`] per joint), re-converged and kept
/// only if the pose is still within tolerance. Called once per control cycle
/// with the previous solution as the seed, the self-motion drifts the arm
/// toward its preferred posture while the tool stays on target. A non-finite
/// target returns the seed clamped into range, not reached; a non-finite
/// seed is replaced by `posture`.
#[must_use]
pub fn solve(
    model: &ArmModel,
    target: &Isometry3<f64>,
    seed: &Joints,
    posture: &Joints,
    params: &IkParams,
) -> IkSolution {
    let finite_target = target.translation.vector.iter().all(|v| v.is_finite())
        && target.rotation.coords.iter().all(|v| v.is_finite());
    let q = if seed.iter().all(|v| v.is_finite()) {
        model.clamp(seed)
    } else {
        model.clamp(posture)
    };
    if !finite_target {
        return unreached(model, &q, target, 0);
    }
    let first = converge(model, target, &q, params, params.max_iterations);
    if !first.reached {
        return first;
    }
    let j = model.jacobian(&first.q);
    let Some(inv) = (j * j.transpose() + Matrix6::identity() * 1e-12).try_inverse() else {
        return first;
    };
    let null = SMatrix::<f64, DOF, DOF>::identity() - j.transpose() * inv * j;
    let mut dq = null * secondary_task(model, &first.q, posture, params);
    let largest = dq.amax();
    if largest > params.max_null_step {
        dq *= params.max_null_step / largest;
    }
    if largest < 1e-12 {
        return first;
    }
    let moved = converge(model, target, &model.clamp(&(first.q + dq)), params, 10);
    if moved.reached {
        IkSolution {
            iterations: first.iterations + moved.iterations,
            ..moved
        }
    } else {
        first
    }
}

/// The secondary task's joint velocity: toward `posture`, and away from the
/// range ends (the gradient of `−Σ ((q − mid)/half)⁴`: negligible mid-range,
/// strong near the ends).
fn secondary_task(model: &ArmModel, q: &Joints, posture: &Joints, params: &IkParams) -> Joints {
    Joints::from_fn(|i, _| {
        // A continuous joint goes to its posture the short way round: the
        // Home posture's 3.14 and a joint read as -3.14 are one angle.
        let to_posture = if model.continuous(i) {
            world_state::wrap_angle(posture[i] - q[i])
        } else {
            posture[i] - q[i]
        };
        let mut z = params.posture_gain * to_posture;
        if let Some((lo, hi)) = model.joints[i].range {
            let mid = 0.5 * (lo + hi);
            let half = 0.5 * (hi - lo);
            let u = (q[i] - mid) / half;
            z -= params.limit_gain * 4.0 * u.powi(3) / half;
        }
        z
    })
}

/// Damped least squares on the pose error from `q`: at most `iterations`
/// steps, each clipped to [`IkParams::max_step`] and clamped into range.
/// Returns the best iterate.
fn converge(
    model: &ArmModel,
    target: &Isometry3<f64>,
    q: &Joints,
    params: &IkParams,
    iterations: usize,
) -> IkSolution {
    let mut q = *q;
    let mut best = (f64::INFINITY, q);
    for iteration in 0..iterations {
        let frames = model.frames(&q);
        let e = pose_error(&frames[DOF + 1], target);
        let (ep, ew) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
        if ep < params.position_tolerance && ew < params.orientation_tolerance {
            return IkSolution {
                q,
                position_error: ep,
                orientation_error: ew,
                iterations: iteration,
                reached: true,
            };
        }
        // Rank the iterates by a combined error (1 rad ~ 0.1 m).
        let score = ep + 0.1 * ew;
        if score < best.0 {
            best = (score, q);
        }
        let j = ArmModel::jacobian_of(&frames);
        let damping2 = e.norm_squared().min(params.max_damping.powi(2)) + 1e-9;
        let Some(inv) = (j * j.transpose() + Matrix6::identity() * damping2).try_inverse() else {
            break;
        };
        let mut dq = j.transpose() * inv * e;
        let largest = dq.amax();
        if largest > params.max_step {
            dq *= params.max_step / largest;
        }
        q = model.clamp(&(q + dq));
    }
    unreached(model, &best.1, target, iterations)
}

fn unreached(
    model: &ArmModel,
    q: &Joints,
    target: &Isometry3<f64>,
    iterations: usize,
) -> IkSolution {
    let e = pose_error(&model.fk(q), target);
    IkSolution {
        q: *q,
        position_error: e.fixed_rows::<3>(0).norm(),
        orientation_error: e.fixed_rows::<3>(3).norm(),
        iterations,
        reached: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn model() -> ArmModel {
        ArmModel::gen3().expect("shipped model")
    }

    fn home() -> Joints {
        Joints::from(crate::gen3::HOME)
    }

    fn random_q(m: &ArmModel, rng: &mut ChaCha8Rng) -> Joints {
        Joints::from_fn(|i, _| match m.joints[i].range {
            Some((lo, hi)) => rng.random_range(lo * 0.95..hi * 0.95),
            None => rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        })
    }

    /// Round trips IK(FK(q)): success share, worst errors among successes.
    fn round_trips(warm: f64, n: usize) -> (usize, f64, f64) {
        let m = model();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let p = IkParams::default();
        let (mut ok, mut worst_p, mut worst_w) = (0, 0.0f64, 0.0f64);
        for _ in 0..n {
            let q = random_q(&m, &mut rng);
            let target = m.fk(&q);
            let seed = if warm > 0.0 {
                m.clamp(&(q + Joints::from_fn(|_, _| rng.random_range(-warm..warm))))
            } else {
                home()
            };
            let s = solve(&m, &target, &seed, &home(), &p);
            if s.reached {
                ok += 1;
                // Checked independently of the solver's own report.
                let e = pose_error(&m.fk(&s.q), &target);
                worst_p = worst_p.max(e.fixed_rows::<3>(0).norm());
                worst_w = worst_w.max(e.fixed_rows::<3>(3).norm());
                assert!(m.within_limits(&s.q));
            }
        }
        (ok, worst_p, worst_w)
    }

    #[test]
    fn round_trips_from_a_warm_start_reach_every_configuration_to_a_tenth_of_a_millimetre() {
        // Warm start: the current joints within ±0.1 rad of the answer, as
        // the bridge solves each cycle.
        let n = 2000;
        let (ok, p, w) = round_trips(0.1, n);
        println!(
            "warm start: {ok}/{n} reached, worst {:.2e} m, {:.2e} deg",
            p,
            w.to_degrees()
        );
        assert!(ok >= n * 998 / 1000, "{ok}/{n}");
        assert!(p < 1e-4, "{p} m");
        assert!(w.to_degrees() < 0.01, "{w} rad");
    }

    #[test]
    fn round_trips_from_the_home_posture_are_counted() {
        // Cold start from home for every target: a harder problem (several
        // solution branches); the share is reported, and most must succeed.
        let n = 1000;
        let (ok, p, w) = round_trips(0.0, n);
        println!(
            "cold start: {ok}/{n} reached, worst {:.2e} m, {:.2e} deg",
            p,
            w.to_degrees()
        );
        assert!(ok >= n * 8 / 10, "{ok}/{n}");
        assert!(p < 1e-4 && w.to_degrees() < 0.01);
    }

    #[test]
    #[allow(clippy::approx_constant)] // Kinova's rounded Home value (3.14), read wrapped.
    fn a_continuous_joint_read_wrapped_goes_to_its_posture_the_short_way_round() {
        // Home with joint 3 read as -3.14 instead of 3.14, as ros2_kortex
        // reports it: the same arm. Repeated solves on the same target must
        // not turn joint 3 a full turn toward Home's +3.14.
        let m = model();
        let mut q = home();
        q[2] = -3.14;
        let target = m.fk(&q);
        let start = q;
        // The posture term alone (the limit term moves joint 3 a little to
        // keep joint 4 off its end, which is not what this is about).
        let p = IkParams {
            limit_gain: 0.0,
            ..IkParams::default()
        };
        for _ in 0..300 {
            let s = solve(&m, &target, &q, &home(), &p);
            assert!(s.reached);
            q = s.q;
        }
        assert!(
            (q[2] - start[2]).abs() < 0.05,
            "joint 3 went from {} to {}",
            start[2],
            q[2]
        );
        // The unwrapped measurement of that arm is continuous with the state.
        let unwrapped = m.unwrap_near(&start, &home());
        assert!((unwrapped[2] - (-3.14 + std::f64::consts::TAU)).abs() < 1e-12);
        assert!((unwrapped - home()).amax() < 1e-2);
        // Limited joints are as read.
        let mut far = home();
        far[1] = 2.0;
        assert_eq!(m.unwrap_near(&far, &home())[1], 2.0);
    }

    #[test]
    fn repeated_solves_drift_toward_the_posture_and_away_from_a_limit_with_the_tool_held() {
        // The bridge solves once per cycle from the previous solution: on a
        // fixed target, the self-motion moves the elbow, not the tool.
        let m = model();
        // The posture term alone first (home's joint 4 lies near its range
        // end, where the limit term would pull the other way).
        let p = IkParams {
            limit_gain: 0.0,
            ..IkParams::default()
        };
        let start = Joints::from([0.4, 0.6, 2.5, -2.3, 0.5, 1.2, 1.0]);
        let target = m.fk(&start);
        let posture = home();
        let mut q = start;
        for _ in 0..300 {
            let s = solve(&m, &target, &q, &posture, &p);
            assert!(s.reached);
            // Each solve moves a joint by at most the self-motion step plus
            // the re-convergence.
            assert!(
                (s.q - q).amax() < 2.0 * p.max_null_step,
                "{}",
                (s.q - q).amax()
            );
            q = s.q;
        }
        assert!((q - posture).norm() < (start - posture).norm() - 0.05);
        let e = pose_error(&m.fk(&q), &target);
        assert!(e.fixed_rows::<3>(0).norm() < 1e-5 && e.fixed_rows::<3>(3).norm() < 1e-5);

        // Joint 6 near its end (2.0 of 2.09): the limit term pushes it back.
        let near = Joints::from([0.2, 0.5, 0.3, 1.5, 0.4, 2.0, 0.0]);
        let target = m.fk(&near);
        let mut q = near;
        let p = IkParams::default();
        for _ in 0..300 {
            q = solve(&m, &target, &q, &near, &p).q;
        }
        assert!(q[5] < 2.0 - 0.05, "joint 6 at {}", q[5]);
    }

    #[test]
    fn a_planner_target_pointing_down_is_reached_with_the_gripper_down() {
        let m = model();
        let base = Isometry3::identity();
        let target = hand_target_in_base(&base, 0.5, 0.1, 0.2, 0.4);
        let s = solve(&m, &target, &home(), &home(), &IkParams::default());
        assert!(s.reached, "{s:?}");
        let tool = m.fk(&s.q);
        let z = tool.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-4, "{z:?}");
        // Yaw about the table's z: the tool's x axis turned by 0.4 rad.
        let x = tool.rotation * Vector3::x();
        assert!((x.y.atan2(x.x) - 0.4).abs() < 1e-4, "{x:?}");
    }

    #[test]
    fn an_unreachable_or_non_finite_target_returns_joints_in_range_flagged() {
        let m = model();
        let far = hand_target_in_base(&Isometry3::identity(), 3.0, 0.0, 0.2, 0.0);
        let s = solve(&m, &far, &home(), &home(), &IkParams::default());
        assert!(!s.reached);
        assert!(m.within_limits(&s.q));
        // The nearest it got: pointing at the target, stretched out.
        assert!(s.position_error < 3.0 - 0.9, "{}", s.position_error);
        let nan = hand_target_in_base(&Isometry3::identity(), f64::NAN, 0.0, 0.2, 0.0);
        let s = solve(&m, &nan, &home(), &home(), &IkParams::default());
        assert!(!s.reached && m.within_limits(&s.q));
        assert_eq!(s.q, m.clamp(&home()));
        let bad_seed = Joints::from_element(f64::INFINITY);
        let s = solve(&m, &m.fk(&home()), &bad_seed, &home(), &IkParams::default());
        assert!(s.reached && m.within_limits(&s.q));
    }
}
