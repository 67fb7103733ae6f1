//! The paper's "universal joint" feature map and the goal loss.
//!
//! Section "Bimanual Assembly": every pose `x ∈ SE(3)` is mapped to `x̃` by
//! replacing each free orientation angle `θ` by `(sin θ, cos θ)`. On a table the
//! only free angle is the yaw, so a pose becomes the 5-vector
//! `x̃ = (x, y, z, sin ψ, cos ψ)`. Hands and components use the same map.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector5};

/// Dimension of the universal-joint feature vector on a table.
pub const FEATURE_DIM: usize = 5;

/// A pose in universal-joint features `(x, y, z, sin ψ, cos ψ)`.
pub type Feature = Vector5<f64>;

/// Index of `sin ψ` in a [`Feature`].
pub const SIN_YAW: usize = 3;
/// Index of `cos ψ` in a [`Feature`].
pub const COS_YAW: usize = 4;

/// A table pose: position plus yaw (rotation about +z), roll and pitch zero.
#[must_use]
pub fn table_pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// Yaw (rotation about +z) of a pose, in radians, in `(-π, π]`.
#[must_use]
pub fn yaw_of(pose: &Isometry3<f64>) -> f64 {
    // For a rotation R, yaw = atan2(R10, R00); exact for pure yaw rotations and
    // the standard z-y-x Euler yaw otherwise.
    let (r00, r10) = heading_column(&pose.rotation);
    r10.atan2(r00)
}

/// `(R00, R10)`: the first column of the rotation matrix in the table plane,
/// straight from the quaternion (the two entries [`yaw_of`] needs, not all
/// nine).
fn heading_column(q: &UnitQuaternion<f64>) -> (f64, f64) {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z))
}

/// `(sin ψ, cos ψ)` of a pose's yaw [`yaw_of`] without evaluating the angle:
/// the pose's x axis projected on the table plane, normalised. The feature
/// map runs on every part and hand every planner tick, and `atan2` followed
/// by `sin_cos` was a third of a tick (`docs/benchmarks.md`). An x axis
/// standing vertical has no heading; like `atan2(0, 0) = 0` it reads as yaw 0.
#[must_use]
pub fn yaw_sin_cos(pose: &Isometry3<f64>) -> (f64, f64) {
    let (c, s) = heading_column(&pose.rotation);
    // Both entries lie in [-1, 1]: no overflow for `hypot` to guard against,
    // and it costs as much as the rest of the feature map.
    let norm = (s * s + c * c).sqrt();
    if norm > 0.0 {
        (s / norm, c / norm)
    } else {
        (0.0, 1.0)
    }
}

/// A table pose with its yaw given as `(sin ψ, cos ψ)` (a unit pair, as
/// [`yaw_sin_cos`] gives): the quaternion from the half-angle identities,
/// without evaluating `ψ`. Its scalar part is `cos(ψ/2) ≥ 0`, as
/// [`table_pose`]'s for `ψ ∈ (-π, π]`.
#[must_use]
pub fn table_pose_sin_cos(x: f64, y: f64, z: f64, sin: f64, cos: f64) -> Isometry3<f64> {
    // (1 + cos ψ, sin ψ) = 2 cos(ψ/2) (cos(ψ/2), sin(ψ/2)); for cos ψ < 0,
    // (|sin ψ|, sign(sin ψ) (1 − cos ψ)) = 2 |sin(ψ/2)| (cos(ψ/2), sin(ψ/2)).
    // Either normalised is (cos(ψ/2), sin(ψ/2)), free of cancellation.
    let (w, k) = if cos >= 0.0 {
        (1.0 + cos, sin)
    } else {
        (sin.abs(), (1.0 - cos).copysign(sin))
    };
    let norm = (w * w + k * k).sqrt();
    let rotation = UnitQuaternion::new_unchecked(Quaternion::new(w / norm, 0.0, 0.0, k / norm));
    Isometry3::from_parts(Translation3::new(x, y, z), rotation)
}

/// Wrap an angle to `(-π, π]`.
#[must_use]
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut w = a % two_pi;
    if w <= -std::f64::consts::PI {
        w += two_pi;
    } else if w > std::f64::consts::PI {
        w -= two_pi;
    }
    w
}

/// The universal-joint feature map `x ↦ x̃` (section "Bimanual Assembly").
#[must_use]
pub fn pose_feature(pose: &Isometry3<f64>) -> Feature {
    let t = &pose.translation.vector;
    let (sin, cos) = yaw_sin_cos(pose);
    Feature::new(t.x, t.y, t.z, sin, cos)
}

/// Inverse of [`pose_feature`] for any feature vector: the `(sin, cos)` pair is
/// re-normalised (the authors' code does the same after every step). When the
/// pair is too close to zero to define an angle, the yaw of `fallback` is
/// kept (the pose the feature was stepped from).
#[must_use]
pub fn feature_pose(feature: &Feature, fallback: &Isometry3<f64>) -> Isometry3<f64> {
    let (s, c) = (feature[SIN_YAW], feature[COS_YAW]);
    let norm = (s * s + c * c).sqrt();
    let (s, c) = if norm > 1e-9 && norm.is_finite() {
        (s / norm, c / norm)
    } else {
        yaw_sin_cos(fallback)
    };
    table_pose_sin_cos(feature[0], feature[1], feature[2], s, c)
}

/// Goal loss `g(c̃) = ‖c̃ − c̃*‖²₂`, equation `eq:goal`.
#[must_use]
#[inline]
pub fn goal_loss(component: &Feature, goal: &Feature) -> f64 {
    (component - goal).norm_squared()
}

/// Gradient of the goal loss with respect to the component features,
/// `∇_c̃ g = 2 (c̃ − c̃*)` (equation `eq:goal`).
#[must_use]
pub fn goal_loss_gradient(component: &Feature, goal: &Feature) -> Feature {
    2.0 * (component - goal)
}

/// Squared feature distance `‖ã − b̃‖²₂`, the quantity the contact test of
/// equation `eq:contact_dynamics` thresholds.
#[must_use]
#[inline]
pub fn feature_distance_sq(a: &Feature, b: &Feature) -> f64 {
    (a - b).norm_squared()
}

/// Squared horizontal distance: position in the table plane plus the yaw pair,
/// leaving out the height. Used to decide when a hand above a component is
/// aligned enough to descend from its pre-grasp.
#[must_use]
pub fn horizontal_distance_sq(a: &Feature, b: &Feature) -> f64 {
    let d = a - b;
    d[0] * d[0] + d[1] * d[1] + d[SIN_YAW] * d[SIN_YAW] + d[COS_YAW] * d[COS_YAW]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..20 {
            let a = f64::from(k) * 0.7;
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }

    #[test]
    fn feature_of_table_pose_is_position_and_yaw_pair() {
        let f = pose_feature(&table_pose(0.1, -0.2, 0.04, std::f64::consts::FRAC_PI_2));
        assert!((f - Feature::new(0.1, -0.2, 0.04, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn goal_loss_gradient_matches_finite_differences() {
        let c = Feature::new(0.3, -0.1, 0.05, 0.6, 0.8);
        let g = Feature::new(-0.2, 0.4, 0.04, 0.0, 1.0);
        let analytic = goal_loss_gradient(&c, &g);
        let h = 1e-6;
        for k in 0..FEATURE_DIM {
            let mut plus = c;
            let mut minus = c;
            plus[k] += h;
            minus[k] -= h;
            let fd = (goal_loss(&plus, &g) - goal_loss(&minus, &g)) / (2.0 * h);
            assert!(
                (fd - analytic[k]).abs() < 1e-6,
                "component {k}: {fd} vs {}",
                analytic[k]
            );
        }
    }

    #[test]
    fn degenerate_yaw_pair_falls_back() {
        let from = table_pose(0.0, 0.0, 0.0, 0.25);
        let p = feature_pose(&Feature::new(1.0, 2.0, 3.0, 0.0, 0.0), &from);
        assert!((yaw_of(&p) - 0.25).abs() < 1e-12);
        assert!((p.rotation.angle_to(&from.rotation)).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn feature_round_trips(x in -2.0..2.0f64, y in -2.0..2.0f64, z in 0.0..1.0f64, yaw in -3.1..3.1f64) {
            let pose = table_pose(x, y, z, yaw);
            let back = feature_pose(&pose_feature(&pose), &Isometry3::identity());
            prop_assert!((back.translation.vector - pose.translation.vector).norm() < 1e-12);
            prop_assert!((yaw_of(&back) - yaw).abs() < 1e-9);
            // The same quaternion as the angle's, sign included (w = cos(ψ/2) ≥ 0).
            prop_assert!((back.rotation.coords - pose.rotation.coords).norm() < 1e-12);
            let (sin, cos) = yaw_sin_cos(&pose);
            prop_assert!((sin - yaw.sin()).abs() < 1e-12 && (cos - yaw.cos()).abs() < 1e-12);
        }

        #[test]
        fn the_half_angle_quaternion_is_the_angle_one(yaw in -std::f64::consts::PI..=std::f64::consts::PI) {
            let by_angle = table_pose(0.1, 0.2, 0.3, yaw);
            let by_pair = table_pose_sin_cos(0.1, 0.2, 0.3, yaw.sin(), yaw.cos());
            prop_assert!((by_angle.rotation.coords - by_pair.rotation.coords).norm() < 1e-12);
            prop_assert!(by_pair.rotation.w >= 0.0);
            prop_assert!((by_pair.rotation.coords.norm() - 1.0).abs() < 1e-15);
        }

        #[test]
        fn heading_of_a_tilted_pose_is_its_yaw(yaw in -3.1..3.1f64, roll in -0.5..0.5f64, pitch in -0.5..0.5f64) {
            let pose = Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            );
            let (sin, cos) = yaw_sin_cos(&pose);
            let psi = yaw_of(&pose);
            prop_assert!((psi - yaw).abs() < 1e-9);
            prop_assert!((sin - psi.sin()).abs() < 1e-12 && (cos - psi.cos()).abs() < 1e-12);
        }
    }
}
