//! What a scenario file gets for what it leaves out: the default values of
//! every parameter table, the default camera rig (as few cameras looking
//! straight down as see where the parts can be) and the default tags (on
//! each component's top face).

use nalgebra::{Isometry3, Vector3};

use super::{
    CameraSpec, DetectionNoise, PlannerParams, Randomise, RuntimeParams, SimParams, TagSpec,
};
use crate::feature::table_pose;
use crate::model::{ComponentKind, ComponentSpec};

impl Default for PlannerParams {
    fn default() -> Self {
        Self {
            step_size: 0.2,
            contact_threshold: 1e-4,
            goal_threshold: 1e-4,
            release_threshold: 2.5e-5,
            reopen_threshold: 2e-4,
            pregrasp_height: 0.16,
            pregrasp_switch: 0.01,
            preplace_height: 0.1,
            preplace_switch: 1e-3,
            contact_scale: 1.0,
            barrier_weight: 1e-5,
            max_translation: 0.1,
            max_rotation: 0.5,
            workspace_margin: 0.02,
            handover_tolerance: 0.05,
            repeat_cost: 4.0,
            stall_ticks: 5,
        }
    }
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            table_height: 0.0,
            contact_slop: 0.003,
            substep_length: 0.01,
            grasp_threshold: 1e-4,
            grasp_yaw_tolerance_deg: 0.0,
            slip_distance: 0.05,
            gravity: false,
            hand_collider: false,
            hand_size: [0.06, 0.14, 0.075],
            hand_clearance: 0.045,
            render_supersample: 1,
        }
    }
}
impl Default for RuntimeParams {
    fn default() -> Self {
        Self {
            tick_hz: 10.0,
            snapshot_hz: 30.0,
            control_hz: 100.0,
            camera_hz: 30.0,
            peer_stale_ms: 300,
            input_stale_ms: 500,
            perception_stale_ms: 1000,
            watchdog_ms: 300,
            agent_lost_release_ms: 1000,
            max_speed: 0.5,
            max_accel: 2.0,
            max_yaw_rate: 2.0,
        }
    }
}

impl Default for DetectionNoise {
    fn default() -> Self {
        Self {
            position_m: 0.0005,
            yaw_deg: 0.2,
            dropout: 0.05,
            latency_ms: 20,
        }
    }
}

/// Perception of the cell: cameras, tags, simulated noise.
impl Default for Randomise {
    fn default() -> Self {
        Self {
            offset_x: 0.0,
            offset_y: 0.0,
            yaw_deg: 0.0,
            max_tries: 1000,
        }
    }
}

/// Default camera image size and field of view: 1280×720 (a mono8 frame of
/// 900 KiB, inside the bus's 1 MiB bound) and 70° (a RealSense D435's
/// colour camera is 69°, Intel's datasheet).
pub const DEFAULT_CAMERA: (u32, u32, f64) = (1280, 720, 70.0);

/// Height of the default cameras above the table, m.
pub const DEFAULT_CAMERA_HEIGHT: f64 = 1.5;

/// How much neighbouring default cameras' views overlap on the table, m:
/// a tag crossing the seam is whole in one of them.
pub const DEFAULT_CAMERA_OVERLAP: f64 = 0.15;

/// How far beyond where the parts' centres can be the default cameras see,
/// m: a tag's print and a margin.
pub const DEFAULT_CAMERA_MARGIN: f64 = 0.1;

/// The cameras of a scenario that names none: [`DEFAULT_CAMERA`]s
/// [`DEFAULT_CAMERA_HEIGHT`] above the table looking straight down, as few as
/// cover where the parts' centres can be (every goal, grown by the start
/// offsets of `randomise`) and [`DEFAULT_CAMERA_MARGIN`]. One camera, `top`,
/// above the table origin when it covers that; else a grid of them,
/// `top-r<row>c<col>`, overlapping by [`DEFAULT_CAMERA_OVERLAP`], their
/// images' long side along whichever table axis needs fewer cameras
/// (docs/perception.md).
#[must_use]
pub fn default_cameras(components: &[ComponentSpec], randomise: &Randomise) -> Vec<CameraSpec> {
    let (w_px, h_px, hfov) = DEFAULT_CAMERA;
    let along = 2.0 * DEFAULT_CAMERA_HEIGHT * (hfov.to_radians() / 2.0).tan();
    let across = along * f64::from(h_px) / f64::from(w_px);
    // A part is seen when one of its tags is: of two tags either side of
    // its centre one lies on the inward side of any edge, so the region
    // need only hold the parts' centres and a tag's print (and a margin).
    let reach = DEFAULT_CAMERA_MARGIN;
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for c in components {
        let g = c.goal.translation.vector;
        lo = lo.inf(&g);
        hi = hi.sup(&g);
    }
    let grow = Vector3::new(randomise.offset_x + reach, randomise.offset_y + reach, 0.0);
    let (lo, hi) = (lo - grow, hi + grow);
    let down = |x: f64, y: f64, turned: bool| {
        // Image x along table x (image y along −y), or turned a quarter.
        let yaw = if turned {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, DEFAULT_CAMERA_HEIGHT),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                * nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        )
    };
    let camera = |name: String, pose: Isometry3<f64>| CameraSpec {
        name,
        width: w_px,
        height: h_px,
        hfov_deg: hfov,
        intrinsics: None,
        head: None,
        pose,
    };
    let finite = lo.iter().chain(hi.iter()).all(|v| v.is_finite());
    let fits_at_origin = lo.x >= -along / 2.0
        && hi.x <= along / 2.0
        && lo.y >= -across / 2.0
        && hi.y <= across / 2.0;
    if !finite || fits_at_origin {
        return vec![camera("top".into(), down(0.0, 0.0, false))];
    }
    // Cameras along a side of `extent` with views `view` wide.
    let count = |extent: f64, view: f64| -> usize {
        let n = ((extent - DEFAULT_CAMERA_OVERLAP) / (view - DEFAULT_CAMERA_OVERLAP)).ceil();
        // Bounded: a scenario's goals and offsets are metres, not kilometres.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let n = n.clamp(1.0, 64.0) as usize;
        n
    };
    let (dx, dy) = (hi.x - lo.x, hi.y - lo.y);
    let plain = (count(dx, along), count(dy, across));
    let turned = (count(dx, across), count(dy, along));
    let (turn, (cols, rows), (view_x, view_y)) = if turned.0 * turned.1 < plain.0 * plain.1 {
        (true, turned, (across, along))
    } else {
        (false, plain, (along, across))
    };
    // Centres spread evenly so the views reach the region's edges.
    let centre = |lo: f64, extent: f64, view: f64, n: usize, i: usize| {
        if n == 1 {
            lo + extent / 2.0
        } else {
            #[allow(clippy::cast_precision_loss)]
            let step = (extent - view) / (n - 1) as f64;
            #[allow(clippy::cast_precision_loss)]
            let at = lo + view / 2.0 + step * i as f64;
            at
        }
    };
    let mut out = Vec::with_capacity(cols * rows);
    for r in 0..rows {
        for c in 0..cols {
            let x = centre(lo.x, dx, view_x, cols, c);
            let y = centre(lo.y, dy, view_y, rows, r);
            out.push(camera(format!("top-r{r}c{c}"), down(x, y, turn)));
        }
    }
    out
}

/// The default tag size of a component: the largest tag36h11 whose
/// printed square (white border included, 10/8 of the black square) fits
/// the narrower side of the top face.
#[must_use]
pub fn default_tag_size(c: &ComponentSpec) -> f64 {
    0.8 * c.size.x.min(c.size.y)
}

/// The tags of a scenario that names none: on the top face of each
/// component, beams carrying two (at ±¼ of their length), pins one; each
/// [`default_tag_size`]; ids counting up from 0 in component order.
pub(super) fn default_tags(components: &[ComponentSpec]) -> Vec<TagSpec> {
    let mut tags = Vec::new();
    let mut id = 0u32;
    for c in components {
        let top = c.size.z / 2.0;
        let offsets: Vec<f64> = match c.kind {
            ComponentKind::Beam => vec![-c.size.x / 4.0, c.size.x / 4.0],
            ComponentKind::Pin => vec![0.0],
        };
        for dx in offsets {
            tags.push(TagSpec {
                id,
                component: c.id,
                offset: table_pose(dx, 0.0, top, 0.0),
                size: default_tag_size(c),
            });
            id += 1;
        }
    }
    tags
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::fixture::MINIMAL;
    use crate::scenario::Scenario;

    #[test]
    fn without_cameras_a_scenario_gets_as_many_as_see_where_its_parts_can_be() {
        // Parts start at their goals: the one camera above the origin, as
        // before there was a rig.
        let one = Scenario::parse(MINIMAL, "<test>").expect("parses");
        let top = &one.perception.cameras;
        assert_eq!(top.len(), 1);
        assert_eq!(top[0].name, "top");
        let old_default = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 1.5),
            nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        assert!((top[0].pose.to_homogeneous() - old_default.to_homogeneous()).norm() < 1e-12);
        // The paper's square: parts up to 1 m from their goals.
        let square = Scenario::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/square.toml"
        )))
        .expect("square");
        let rig = &square.perception.cameras;
        assert_eq!(
            rig.len(),
            6,
            "{:?}",
            rig.iter().map(|c| &c.name).collect::<Vec<_>>()
        );
        // Each looks straight down from the default height; every point
        // where a part's centre can start is inside some camera's view by
        // half the overlap (a looking-down pinhole: the view is a rectangle).
        let (w, h, hfov) = DEFAULT_CAMERA;
        let along = 2.0 * DEFAULT_CAMERA_HEIGHT * (hfov.to_radians() / 2.0).tan();
        let across = along * f64::from(h) / f64::from(w);
        for c in rig {
            let down = c.pose.rotation * Vector3::z();
            assert!(
                (down + Vector3::z()).norm() < 1e-12,
                "{} looks down",
                c.name
            );
            assert!((c.pose.translation.z - DEFAULT_CAMERA_HEIGHT).abs() < 1e-12);
        }
        let r = square.randomise;
        let seen = |x: f64, y: f64| {
            rig.iter().any(|c| {
                let image_x = c.pose.rotation * Vector3::x();
                let d = Vector3::new(x, y, 0.0) - c.pose.translation.vector;
                let u = d.dot(&image_x);
                let v = d.dot(&(c.pose.rotation * Vector3::y()));
                u.abs() <= along / 2.0 - DEFAULT_CAMERA_OVERLAP / 2.0 + 1e-9
                    && v.abs() <= across / 2.0 - DEFAULT_CAMERA_OVERLAP / 2.0 + 1e-9
            })
        };
        for comp in &square.components {
            let g = comp.goal.translation.vector;
            for i in 0..=20 {
                for j in 0..=20 {
                    let x = g.x - r.offset_x + 2.0 * r.offset_x * f64::from(i) / 20.0;
                    let y = g.y - r.offset_y + 2.0 * r.offset_y * f64::from(j) / 20.0;
                    assert!(seen(x, y), "({x:.2}, {y:.2}), around {}", comp.name);
                }
            }
        }
    }

    #[test]
    fn minimal_scenario_parses_with_defaults() {
        let s = Scenario::parse(MINIMAL, "<test>").expect("valid");
        assert_eq!(s.components.len(), 1);
        assert_eq!(s.planner, PlannerParams::default());
        assert_eq!(s.arms[0].reachable, s.arms[0].workspace);
    }

    #[test]
    fn tags_have_a_size_by_default() {
        let s = Scenario::parse(MINIMAL, "<test>").expect("parses");
        let tags = &s.perception.tags;
        assert_eq!(tags.len(), 2, "a beam carries two tags");
        assert!(tags.iter().all(|t| (t.size - 0.8 * 0.042).abs() < 1e-12));
        // On the top face, at ±¼ of the beam's length, ids from 0.
        assert_eq!(tags.iter().map(|t| t.id).collect::<Vec<_>>(), [0, 1]);
        for (t, x) in tags.iter().zip([-0.125, 0.125]) {
            let at = t.offset.translation.vector;
            assert!((at - Vector3::new(x, 0.0, 0.021)).norm() < 1e-12, "{at}");
        }
    }
}
