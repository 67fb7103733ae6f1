//! Which part rests on which. Parts on a table stand upright (roll and pitch
//! zero, `docs/scenarios.md`), so a part is an upright cuboid: its centre,
//! its yaw and its half extents. Pure geometry, shared by the planner (a
//! part whose goal rests on other parts' goals waits for them,
//! `docs/method.md`), the scenario check (with gravity a goal must rest on
//! something) and the simulator (a released part settles on what is under
//! it).

use nalgebra::{Isometry3, Vector2, Vector3};

use crate::feature::yaw_sin_cos;
use crate::model::{ComponentId, ComponentSpec};

/// Whether the footprints of two upright cuboids (their rectangles in the
/// table plane) overlap by more than `margin` along every separating axis
/// (the separating-axis test on the four edge normals). Touching side by
/// side within `margin` is not overlapping.
#[must_use]
pub fn footprints_overlap(
    a: &Isometry3<f64>,
    a_half: &Vector3<f64>,
    b: &Isometry3<f64>,
    b_half: &Vector3<f64>,
    margin: f64,
) -> bool {
    let d = (b.translation.vector - a.translation.vector).xy();
    // Footprints whose circumscribed circles are apart are apart along one
    // of the four normals too (by at least `margin` when it is not
    // negative): the test most pairs end at, without their headings.
    let reach = a_half.xy().norm() + b_half.xy().norm();
    if margin >= 0.0 && d.norm_squared() >= reach * reach {
        return false;
    }
    let axes = |pose: &Isometry3<f64>| {
        let (s, c) = yaw_sin_cos(pose);
        [Vector2::new(c, s), Vector2::new(-s, c)]
    };
    let (ua, ub) = (axes(a), axes(b));
    let radius = |u: &Vector2<f64>, axes: &[Vector2<f64>; 2], half: &Vector3<f64>| {
        half.x * axes[0].dot(u).abs() + half.y * axes[1].dot(u).abs()
    };
    ua.iter()
        .chain(&ub)
        .all(|u| d.dot(u).abs() < radius(u, &ua, a_half) + radius(u, &ub, b_half) - margin)
}

/// Whether an upright cuboid `upper` rests on `lower`: its bottom face lies
/// within `tolerance` of the other's top face and their footprints overlap
/// by more than `tolerance`.
#[must_use]
pub fn rests_on(
    upper: &Isometry3<f64>,
    upper_half: &Vector3<f64>,
    lower: &Isometry3<f64>,
    lower_half: &Vector3<f64>,
    tolerance: f64,
) -> bool {
    let bottom = upper.translation.vector.z - upper_half.z;
    let top = lower.translation.vector.z + lower_half.z;
    (bottom - top).abs() <= tolerance
        && footprints_overlap(upper, upper_half, lower, lower_half, tolerance)
}

/// Whether two upright cuboids overlap by more than `margin`: their
/// footprints do ([`footprints_overlap`]) and so do their height intervals.
#[must_use]
pub fn uprights_overlap(
    a: &Isometry3<f64>,
    a_half: &Vector3<f64>,
    b: &Isometry3<f64>,
    b_half: &Vector3<f64>,
    margin: f64,
) -> bool {
    let dz = (a.translation.vector.z - b.translation.vector.z).abs();
    dz < a_half.z + b_half.z - margin && footprints_overlap(a, a_half, b, b_half, margin)
}

/// For every component (by id), the components its **goal** rests on, with
/// `tolerance` as in [`rests_on`]: the square's pins rest on the ends of its
/// beams. A part whose goal lies on the table rests on none.
#[must_use]
pub fn goal_supports(components: &[ComponentSpec], tolerance: f64) -> Vec<Vec<ComponentId>> {
    components
        .iter()
        .map(|upper| {
            components
                .iter()
                .filter(|lower| {
                    lower.id != upper.id
                        && rests_on(
                            &upper.goal,
                            &upper.half_extents(),
                            &lower.goal,
                            &lower.half_extents(),
                            tolerance,
                        )
                })
                .map(|lower| lower.id)
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::feature::table_pose;
    use crate::model::ComponentKind;

    fn part(id: u16, size: [f64; 3], goal: Isometry3<f64>) -> ComponentSpec {
        ComponentSpec {
            id: ComponentId(id),
            name: format!("p{id}"),
            kind: ComponentKind::Beam,
            size: Vector3::from(size),
            goal,
            start: None,
        }
    }

    #[test]
    fn footprints_overlap_by_the_separating_axes_whatever_the_yaw() {
        let beam = Vector3::new(0.33, 0.021, 0.021);
        let pin = Vector3::new(0.021, 0.021, 0.021);
        let along_x = table_pose(0.0, 0.0, 0.021, 0.0);
        // A pin over the end of the beam overlaps; beyond it, not.
        assert!(footprints_overlap(
            &along_x,
            &beam,
            &table_pose(0.32, 0.0, 0.07, 0.0),
            &pin,
            0.003
        ));
        assert!(!footprints_overlap(
            &along_x,
            &beam,
            &table_pose(0.36, 0.0, 0.07, 0.0),
            &pin,
            0.003
        ));
        // Side by side, touching within the margin: not overlapping.
        assert!(!footprints_overlap(
            &along_x,
            &beam,
            &table_pose(0.0, 0.043, 0.021, 0.0),
            &beam,
            0.003
        ));
        // Turned 90° the beam covers what lies along y, and no longer the
        // pin at its old end; a 45° turn tested against a corner.
        let along_y = table_pose(0.0, 0.0, 0.021, std::f64::consts::FRAC_PI_2);
        assert!(footprints_overlap(
            &along_y,
            &beam,
            &table_pose(0.0, 0.3, 0.07, 0.0),
            &pin,
            0.003
        ));
        assert!(!footprints_overlap(
            &along_y,
            &beam,
            &table_pose(0.32, 0.0, 0.07, 0.0),
            &pin,
            0.003
        ));
        let diagonal = table_pose(0.0, 0.0, 0.021, std::f64::consts::FRAC_PI_4);
        let corner = 0.33 * std::f64::consts::FRAC_1_SQRT_2;
        assert!(footprints_overlap(
            &diagonal,
            &beam,
            &table_pose(corner, corner, 0.07, 0.0),
            &pin,
            0.003
        ));
        assert!(!footprints_overlap(
            &diagonal,
            &beam,
            &table_pose(corner, -corner, 0.07, 0.0),
            &pin,
            0.003
        ));
    }

    #[test]
    fn uprights_overlap_only_when_footprints_and_heights_both_do() {
        let beam = Vector3::new(0.15, 0.021, 0.021);
        let goal = table_pose(0.35, -0.1, 0.021, 215f64.to_radians());
        // Two-arrows seed 11: a beam lying across the goal of another.
        let across = table_pose(0.279, -0.141, 0.021, 107f64.to_radians());
        assert!(uprights_overlap(&goal, &beam, &across, &beam, 0.003));
        // The same beam carried over it, or stacked on it: clear.
        let over = table_pose(0.279, -0.141, 0.14, 107f64.to_radians());
        assert!(!uprights_overlap(&goal, &beam, &over, &beam, 0.003));
        let stacked = table_pose(0.279, -0.141, 0.0625, 107f64.to_radians());
        assert!(!uprights_overlap(&goal, &beam, &stacked, &beam, 0.003));
        // Beside it on the table: clear.
        let beside = table_pose(0.35, 0.1, 0.021, 0.0);
        assert!(!uprights_overlap(&goal, &beam, &beside, &beam, 0.003));
    }

    #[test]
    fn the_squares_pins_rest_on_its_beams_and_the_beams_on_nothing() {
        // The square's layout (scenarios/square.toml): beams at 0.04, pins
        // at 0.08 over the ends of beam1 and beam3.
        let parts = [
            part(0, [0.66, 0.042, 0.042], table_pose(0.0, 0.0, 0.04, 0.0)),
            part(1, [0.042, 0.042, 0.042], table_pose(0.316, 0.0, 0.08, 0.0)),
            part(
                2,
                [0.50, 0.042, 0.042],
                table_pose(0.316, 0.277, 0.04, std::f64::consts::FRAC_PI_2),
            ),
            part(
                3,
                [0.042, 0.042, 0.042],
                table_pose(0.316, 0.554, 0.08, 0.0),
            ),
            part(4, [0.66, 0.042, 0.042], table_pose(0.0, 0.554, 0.04, 0.0)),
        ];
        let supports = goal_supports(&parts, 0.003);
        assert_eq!(
            supports,
            vec![
                vec![],
                vec![ComponentId(0)],
                vec![],
                vec![ComponentId(4)],
                vec![]
            ]
        );
        // A pin 5 mm clear of the beam's top, or sunk 7 mm into it, rests
        // on nothing within 3 mm.
        let mut lifted = parts.clone();
        lifted[1].goal = table_pose(0.316, 0.0, 0.087, 0.0);
        assert!(goal_supports(&lifted, 0.003)[1].is_empty());
        lifted[1].goal = table_pose(0.316, 0.0, 0.075, 0.0);
        assert!(goal_supports(&lifted, 0.003)[1].is_empty());
    }
}
