//! Where a hand can close on a component: anywhere along its grasp axis.
//!
//! The paper grasps each component at its frame (the pre-grasp and the grasp
//! of section "Bimanual Assembly" are the component's own pose). A parallel
//! gripper can close on a beam anywhere along its length, and a beam whose
//! centre was pushed just out of every hand's set (two-arrows, a front beam
//! shoved past the set edge at x = 0.2 by its neighbour's placement) still
//! has most of its length within reach. So a component's graspable set is a
//! segment of poses: the component's pose slid along its longest horizontal
//! axis, as far as the fingers stay on the part. For a cube the segment is
//! the centre alone. The simulated gripper, the world model's grasp inference
//! and the planner share this one definition (`docs/method.md`).

use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use crate::feature::{feature_distance_sq, pose_feature};

/// How far from a component's end the fingers' centre stays at least, m:
/// room for the finger pads and for perception error. For a part whose
/// cross-section is wider, its half-width is used instead.
pub const FINGER_MARGIN: f64 = 0.03;

/// The segment of grasp poses of a cuboid component, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspAxis {
    /// Unit vector along the longest horizontal edge, component frame.
    pub axis: Vector3<f64>,
    /// Grasps lie at `s · axis` for `|s| ≤ half_length`, m (0 for a cube).
    pub half_length: f64,
}

impl GraspAxis {
    /// The grasp segment of a cuboid with these half extents.
    #[must_use]
    pub fn of(half_extents: &Vector3<f64>) -> Self {
        let (long, short, axis) = if half_extents.x >= half_extents.y {
            (half_extents.x, half_extents.y, Vector3::x())
        } else {
            (half_extents.y, half_extents.x, Vector3::y())
        };
        let half_length = (long - short.max(FINGER_MARGIN)).max(0.0);
        Self {
            axis,
            // NaN extents (never from a checked scenario) grasp at the centre.
            half_length: if half_length.is_finite() {
                half_length
            } else {
                0.0
            },
        }
    }

    /// The grasp pose `s` (m, clamped to the segment) along the axis of a
    /// component at `part`: the part's orientation, slid along its axis.
    #[must_use]
    pub fn pose_at(&self, part: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
        let s = if s.is_finite() {
            s.clamp(-self.half_length, self.half_length)
        } else {
            0.0
        };
        part * Translation3::from(self.axis * s)
    }

    /// The grasp pose of a component at `part` nearest to the point `p`.
    #[must_use]
    pub fn nearest(&self, part: &Isometry3<f64>, p: &Vector3<f64>) -> Isometry3<f64> {
        let local = part.inverse_transform_point(&Point3::from(*p));
        self.pose_at(part, local.coords.dot(&self.axis))
    }

    /// Squared feature distance (equation `eq:contact`'s `‖h̃ − c̃‖²`) from a
    /// hand to the nearest grasp pose of a component at `part`: what a
    /// closing gripper is compared with, where the paper uses the
    /// component's own pose.
    #[must_use]
    pub fn distance_sq(&self, part: &Isometry3<f64>, hand: &Isometry3<f64>) -> f64 {
        let grasp = self.nearest(part, &hand.translation.vector);
        feature_distance_sq(&pose_feature(hand), &pose_feature(&grasp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::feature::table_pose;

    #[test]
    fn a_beam_grasps_along_its_length_and_a_cube_at_its_centre() {
        let beam = GraspAxis::of(&Vector3::new(0.15, 0.021, 0.021));
        assert_eq!(beam.axis, Vector3::x());
        assert!((beam.half_length - 0.12).abs() < 1e-12);
        let cube = GraspAxis::of(&Vector3::new(0.021, 0.021, 0.021));
        assert_eq!(cube.half_length, 0.0);
        // A part long along its own y grasps along y.
        let across = GraspAxis::of(&Vector3::new(0.02, 0.2, 0.02));
        assert_eq!(across.axis, Vector3::y());
        // A wide slab keeps the fingers its half-width from the ends.
        let slab = GraspAxis::of(&Vector3::new(0.2, 0.05, 0.02));
        assert!((slab.half_length - 0.15).abs() < 1e-12);
    }

    #[test]
    fn grasp_poses_slide_along_the_turned_axis_and_stop_at_its_ends() {
        let beam = GraspAxis::of(&Vector3::new(0.15, 0.021, 0.021));
        let part = table_pose(0.5, 0.1, 0.021, std::f64::consts::FRAC_PI_2);
        // Turned 90°: the axis points along world +y.
        let g = beam.pose_at(&part, 0.05);
        assert!((g.translation.vector - Vector3::new(0.5, 0.15, 0.021)).norm() < 1e-12);
        assert_eq!(g.rotation, part.rotation);
        let end = beam.pose_at(&part, 1.0);
        assert!((end.translation.vector.y - (0.1 + 0.12)).abs() < 1e-12);
        assert_eq!(beam.pose_at(&part, f64::NAN), part);
        // The nearest grasp to a point beside the beam is its foot on the axis.
        let n = beam.nearest(&part, &Vector3::new(0.53, 0.04, 0.3));
        assert!((n.translation.vector - Vector3::new(0.5, 0.04, 0.021)).norm() < 1e-12);
    }

    #[test]
    fn a_hand_over_any_point_of_the_segment_is_at_a_grasp_and_beyond_its_end_is_not() {
        let beam = GraspAxis::of(&Vector3::new(0.15, 0.021, 0.021));
        let part = table_pose(0.5, 0.1, 0.021, 0.3);
        let on = beam.pose_at(&part, -0.1);
        assert!(beam.distance_sq(&part, &on) < 1e-20);
        assert!(beam.distance_sq(&part, &part) < 1e-20);
        // Past the end of the segment the distance grows again.
        let past = part * Translation3::new(0.14, 0.0, 0.0);
        assert!((beam.distance_sq(&part, &past) - 0.02f64.powi(2)).abs() < 1e-12);
        // Turned the wrong way round the hand is far in features.
        let turned = table_pose(0.5, 0.1, 0.021, 0.3 + std::f64::consts::PI);
        assert!(beam.distance_sq(&part, &turned) > 3.9);
    }
}
