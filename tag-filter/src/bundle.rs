//! One component's pose from all visible corners of its tags (a bundle):
//! the paper's "poses from consistent April tags", solved jointly rather
//! than tag by tag.
//!
//! 1. Each visible tag's corners are undistorted and put in the
//!    component's frame through the tag's offset;
//! 2. seeds: both planar solutions of each tag alone, moved to the
//!    component; for coplanar tags IPPE on the whole bundle as well;
//! 3. orthogonal iteration and a Gauss-Newton polish on all corners from
//!    every seed ([`crate::pose::solve`]); the two best distinct minima
//!    kept;
//! 4. [`crate::pose::choose`]: the clearly better fit, else the one lying
//!    flatter on the table, else the one nearer the previous filtered pose;
//! 5. with the table prior, roll and pitch are fixed to the table's (and z
//!    too for a part resting at a known height, or at the support height —
//!    table or another part's top — the image agrees with) and
//!    `(x, y, [z,] yaw)` re-solved on the image ([`crate::pose::on_table`]).
//!
//! Quality published with the pose: tags seen, RMS reprojection error in
//! pixels, the ambiguity ratio, and why the solution was chosen.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector2, Vector3};

use crate::apriltag::Detection;
use crate::camera::Intrinsics;
use crate::pose::{self, choose, on_table, tag_corners, Choice, Chosen, Correspondence, Solutions};

/// A tag of a component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagModel {
    /// Tag id.
    pub id: u32,
    /// Edge of the black square, m.
    pub size: f64,
    /// The tag's frame in the component's frame.
    pub offset: Isometry3<f64>,
}

/// How much the table constrains a component.
#[derive(Debug, Clone, PartialEq)]
pub enum TablePrior {
    /// No constraint: the full 6-degree-of-freedom bundle pose.
    Free,
    /// Parts lie flat: roll and pitch are the table's.
    Flat,
    /// Flat and resting with the component's origin at this height, m.
    Resting(f64),
    /// Flat, and resting at one of these heights (m) if the image allows:
    /// the support's height nearest the flat solution's z, within
    /// `within` m, is taken when fixing z there costs at most twice the
    /// flat solution's image error plus 0.5 px² per corner (noise); else
    /// the flat solution (a carried part).
    Supported {
        /// Candidate heights of the component's origin (on the table, on
        /// top of each other part).
        heights: Vec<f64>,
        /// Largest distance of the flat z from a support height, m.
        within: f64,
    },
}

/// How one tag of a bundle fits on its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagFit {
    /// Tag id.
    pub id: u32,
    /// RMS reprojection error of the tag's own best planar solution over
    /// its four corners, pixels.
    pub reprojection_px: f64,
    /// [`Solutions::ambiguity`] of the tag alone: near 1 its two planar
    /// solutions fit its corners equally well.
    pub ambiguity: f64,
    /// The detector's decision margin.
    pub decision_margin: f64,
}

/// A component's pose from one camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The component in the table frame.
    pub pose: Isometry3<f64>,
    /// The bundle's solutions (camera frame) before the table prior.
    pub solutions: Solutions,
    /// Why this solution.
    pub chosen: Chosen,
    /// Tags of the component used.
    pub tags_seen: usize,
    /// RMS reprojection error of the published pose over all used
    /// corners, pixels.
    pub reprojection_px: f64,
    /// [`Solutions::ambiguity`] of the bundle.
    pub ambiguity: f64,
    /// Each tag used, with its own fit, in the model's order.
    pub tags: Vec<TagFit>,
    /// Ids of the tags seen but dropped before the joint solve for
    /// disagreeing with the others ([`Consensus`]).
    pub dropped: Vec<u32>,
}

/// How a bundle's tags are checked against each other before the joint
/// solve. Each tag's own pose (from its four corners alone) says where its
/// centre is and, through its offset, how the component is turned; two tags
/// agree when the distance between their centres as seen is the model's
/// within `max_distance_error` and their rotations of the component (the
/// nearer pair of their planar solutions, so the ambiguity's flip does not
/// count) are within `max_angle_error`. The tag agreeing with the most
/// others is the consensus; when it and those agreeing with it are a strict
/// majority, the others are dropped (with two tags that disagree neither
/// is: the joint fit, [`Estimate::reprojection_px`], shows it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Consensus {
    /// Largest difference between two tags' centre distance as seen and as
    /// modelled, m.
    pub max_distance_error: f64,
    /// Largest angle between two tags' rotations of the component, rad.
    pub max_angle_error: f64,
}

impl Default for Consensus {
    /// 2 cm and 20°: a tag's depth from its own corners is its weakest
    /// coordinate (about 1 % of the distance), and a small tag's own
    /// rotation is off by degrees (`docs/perception.md`, one tag); a tag
    /// knocked or stuck on a few centimetres off is beyond them.
    fn default() -> Self {
        Self {
            max_distance_error: 0.02,
            max_angle_error: 20f64.to_radians(),
        }
    }
}

/// One tag of a bundle as [`consensus`] judges it: its own pose's centre in
/// the camera frame and both of its planar solutions' rotations of the
/// component (`None`: its own pose was not solved, and it is kept), and its
/// centre in the component's frame.
pub type TagView = (
    Option<(Vector3<f64>, [UnitQuaternion<f64>; 2])>,
    Vector3<f64>,
);

/// Which of a bundle's tags agree with the consensus ([`Consensus`]): one
/// flag per tag.
#[must_use]
pub fn consensus(tags: &[TagView], limits: &Consensus) -> Vec<bool> {
    let n = tags.len();
    let agrees = |i: usize, j: usize| {
        let (Some((ci, ri)), Some((cj, rj))) = (&tags[i].0, &tags[j].0) else {
            return true;
        };
        let seen = (ci - cj).norm();
        let model = (tags[i].1 - tags[j].1).norm();
        let angle = ri
            .iter()
            .flat_map(|a| rj.iter().map(move |b| a.angle_to(b)))
            .fold(f64::INFINITY, f64::min);
        (seen - model).abs() <= limits.max_distance_error && angle <= limits.max_angle_error
    };
    let counts: Vec<usize> = (0..n)
        .map(|i| (0..n).filter(|&j| agrees(i, j)).count())
        .collect();
    let Some(anchor) = (0..n).max_by_key(|&i| (counts[i], std::cmp::Reverse(i))) else {
        return Vec::new();
    };
    if 2 * counts[anchor] <= n {
        return vec![true; n];
    }
    (0..n).map(|j| agrees(anchor, j)).collect()
}

/// The correspondences of one tag's corners (undistorted), or why not.
///
/// # Errors
/// A corner outside the lens model's valid field.
pub fn tag_correspondences(
    camera: &Intrinsics,
    corners_cv: &[[f64; 2]; 4],
    tag_in_object: &Isometry3<f64>,
    size: f64,
) -> Result<[Correspondence; 4], String> {
    let object = tag_corners(size);
    let mut out = [Correspondence {
        object: Point3::origin(),
        image: Vector2::zeros(),
    }; 4];
    for (k, (c, o)) in corners_cv.iter().zip(object).enumerate() {
        let image = camera
            .undistort(Vector2::new(c[0], c[1]))
            .ok_or_else(|| format!("corner {k} outside the lens model"))?;
        out[k] = Correspondence {
            object: tag_in_object * o,
            image,
        };
    }
    Ok(out)
}

/// RMS reprojection error of a pose, pixels (through the lens model).
#[must_use]
pub fn reprojection_px(
    camera: &Intrinsics,
    pose: &Isometry3<f64>,
    object: &[Point3<f64>],
    pixels: &[Vector2<f64>],
) -> f64 {
    let mut sum = 0.0;
    for (o, p) in object.iter().zip(pixels) {
        match camera.project(&(pose * o)) {
            Some(uv) => sum += (uv - p).norm_squared(),
            None => return f64::INFINITY,
        }
    }
    (sum / object.len().max(1) as f64).sqrt()
}

/// Why a frame gave no pose for a component.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BundleError {
    /// None of its tags is in the frame.
    #[error("no tag of the component seen")]
    NotSeen,
    /// A corner could not be undistorted, or the geometry is degenerate.
    #[error("{0}")]
    Geometry(String),
}

/// Estimate a component's pose from a frame's detections (already free of
/// duplicated ids). `detections` in the OpenCV pixel convention is what
/// [`Detection::corners_cv`] gives. Tags that disagree with the others are
/// dropped first, with the default [`Consensus`] ([`estimate_with`]).
///
/// # Errors
/// [`BundleError::NotSeen`] when none of `tags` is detected;
/// [`BundleError::Geometry`] for corners outside the lens model or
/// degenerate geometry.
pub fn estimate(
    tags: &[TagModel],
    detections: &[Detection],
    camera: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    previous: Option<&Isometry3<f64>>,
    prior: TablePrior,
    choice: &Choice,
) -> Result<Estimate, BundleError> {
    estimate_with(
        tags,
        detections,
        camera,
        camera_in_table,
        previous,
        prior,
        &Rules {
            choice: *choice,
            consensus: Consensus::default(),
        },
    )
}

/// How a bundle is solved: the choice between the planar solutions and the
/// consensus among its tags.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Rules {
    /// Between the two planar solutions.
    pub choice: Choice,
    /// How far tags may disagree before the joint solve.
    pub consensus: Consensus,
}

/// [`estimate`] with its [`Rules`] given.
///
/// # Errors
/// As [`estimate`].
pub fn estimate_with(
    tags: &[TagModel],
    detections: &[Detection],
    camera: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    previous: Option<&Isometry3<f64>>,
    prior: TablePrior,
    rules: &Rules,
) -> Result<Estimate, BundleError> {
    let (choice, limits) = (&rules.choice, &rules.consensus);
    // Each visible tag alone: its corners, its own planar solutions (in the
    // tag's frame) and how well they fit.
    struct Seen<'a> {
        tag: &'a TagModel,
        corners: [[f64; 2]; 4],
        own: [Correspondence; 4],
        solutions: Option<Solutions>,
        fit: TagFit,
    }
    let mut seen: Vec<Seen> = Vec::new();
    for tag in tags {
        let Some(d) = detections.iter().find(|d| d.id == tag.id) else {
            continue;
        };
        let corners = d.corners_cv();
        let own = tag_correspondences(camera, &corners, &Isometry3::identity(), tag.size)
            .map_err(BundleError::Geometry)?;
        let solutions = pose::solve(&own, &[]).ok();
        let pixels: Vec<Vector2<f64>> = corners.iter().map(|c| Vector2::new(c[0], c[1])).collect();
        let object: Vec<Point3<f64>> = own.iter().map(|c| c.object).collect();
        let fit = TagFit {
            id: tag.id,
            reprojection_px: solutions.map_or(f64::INFINITY, |s| {
                reprojection_px(camera, &s.best.pose, &object, &pixels)
            }),
            ambiguity: solutions.map_or(1.0, |s| s.ambiguity()),
            decision_margin: f64::from(d.decision_margin),
        };
        seen.push(Seen {
            tag,
            corners,
            own,
            solutions,
            fit,
        });
    }
    if seen.is_empty() {
        return Err(BundleError::NotSeen);
    }
    // Tags that disagree with the others are dropped before the joint
    // solve.
    let judged: Vec<_> = seen
        .iter()
        .map(|s| {
            let own = s.solutions.map(|x| {
                let inv = s.tag.offset.rotation.inverse();
                let second = x.second.map_or(x.best, |y| y);
                (
                    x.best.pose.translation.vector,
                    [x.best.pose.rotation * inv, second.pose.rotation * inv],
                )
            });
            (own, s.tag.offset.translation.vector)
        })
        .collect();
    let keep = consensus(&judged, limits);
    let mut dropped = Vec::new();
    let mut kept = Vec::new();
    for (s, k) in seen.into_iter().zip(keep) {
        if k {
            kept.push(s);
        } else {
            dropped.push(s.tag.id);
        }
    }
    let mut points: Vec<Correspondence> = Vec::new();
    let mut pixels: Vec<Vector2<f64>> = Vec::new();
    let mut seeds: Vec<Isometry3<f64>> = Vec::new();
    let mut tags_seen = 0;
    let mut single: Option<Solutions> = None;
    let mut fits = Vec::with_capacity(kept.len());
    for Seen {
        tag,
        corners,
        own,
        solutions,
        fit,
    } in kept
    {
        // Each tag alone: both of its planar solutions seed the bundle.
        if let Some(s) = solutions {
            let inv = tag.offset.inverse();
            let moved = |x: pose::Solution| pose::Solution {
                pose: x.pose * inv,
                ..x
            };
            let s = pose::Solutions {
                best: moved(s.best),
                second: s.second.map(moved),
            };
            seeds.push(s.best.pose);
            if let Some(second) = s.second {
                seeds.push(second.pose);
            }
            single = Some(s);
        }
        points.extend(own.iter().map(|c| Correspondence {
            object: tag.offset * c.object,
            image: c.image,
        }));
        pixels.extend(corners.iter().map(|c| Vector2::new(c[0], c[1])));
        fits.push(fit);
        tags_seen += 1;
    }
    if tags_seen == 0 {
        return Err(BundleError::NotSeen);
    }
    // One tag: its own solutions are the bundle's (moved to the component);
    // several: solved jointly from every tag's seeds.
    let solutions = match (tags_seen, single) {
        (1, Some(s)) => s,
        _ => pose::solve(&points, &seeds).map_err(|e| BundleError::Geometry(e.to_string()))?,
    };
    let (chosen_solution, chosen) = choose(&solutions, camera_in_table, previous, choice);
    let mut in_table = camera_in_table * chosen_solution.pose;
    let height = match &prior {
        TablePrior::Free => None,
        TablePrior::Flat | TablePrior::Supported { .. } => Some(None),
        TablePrior::Resting(h) => Some(Some(*h)),
    };
    if let Some(height) = height {
        if let Some((flat, cost)) = on_table(&points, camera_in_table, &in_table, height) {
            in_table = flat;
            if let TablePrior::Supported { heights, within } = &prior {
                // Normalised-coordinate noise of 0.5 px² per corner.
                let noise = 0.5 * points.len() as f64 / (camera.fx * camera.fy);
                let z = in_table.translation.vector.z;
                let nearest = heights
                    .iter()
                    .copied()
                    .filter(|h| (h - z).abs() <= *within)
                    .min_by(|a, b| (a - z).abs().total_cmp(&(b - z).abs()));
                if let Some(h) = nearest {
                    if let Some((rest, c)) = on_table(&points, camera_in_table, &in_table, Some(h))
                    {
                        if c <= 2.0 * cost + noise {
                            in_table = rest;
                        }
                    }
                }
            }
        }
    }
    let object: Vec<Point3<f64>> = points.iter().map(|c| c.object).collect();
    let in_camera = camera_in_table.inverse() * in_table;
    Ok(Estimate {
        pose: in_table,
        reprojection_px: reprojection_px(camera, &in_camera, &object, &pixels),
        ambiguity: solutions.ambiguity(),
        solutions,
        chosen,
        tags_seen,
        tags: fits,
        dropped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::apriltag::Family;
    use nalgebra::{Translation3, Vector3};

    /// A 640×480 camera 0.8 m above a beam, looking down and tilted 20°.
    fn camera() -> (Intrinsics, Isometry3<f64>) {
        let k = Intrinsics::ideal(640, 480, 60.0);
        let camera_in_table = Isometry3::from_parts(
            Translation3::new(0.0, -0.25, 0.8),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.35, 0.0, 0.0),
        );
        (k, camera_in_table)
    }

    /// Four 40 mm tags along a 0.6 m beam's top face.
    fn beam() -> Vec<TagModel> {
        [-0.24, -0.08, 0.08, 0.24]
            .iter()
            .enumerate()
            .map(|(i, x)| TagModel {
                id: u32::try_from(i).expect("id"),
                size: 0.04,
                offset: Isometry3::translation(*x, 0.0, 0.02),
            })
            .collect()
    }

    /// The detections of `tags` on a component at `at`, each tag moved by
    /// `moved[i]` in the component's frame (a tag knocked off its place),
    /// corners exact (library convention: half a pixel more than OpenCV's).
    fn detections(
        tags: &[TagModel],
        at: &Isometry3<f64>,
        moved: &[Isometry3<f64>],
    ) -> Vec<Detection> {
        let (k, camera_in_table) = camera();
        tags.iter()
            .zip(moved)
            .map(|(t, m)| {
                let in_camera = camera_in_table.inverse() * at * m * t.offset;
                let corners = tag_corners(t.size).map(|c| {
                    let uv = k.project(&(in_camera * c)).expect("in front");
                    [uv.x + 0.5, uv.y + 0.5]
                });
                Detection {
                    family: Family::Tag36h11,
                    id: t.id,
                    hamming: 0,
                    decision_margin: 80.0,
                    center: [0.0, 0.0],
                    corners,
                }
            })
            .collect()
    }

    fn solve(found: &[Detection]) -> Estimate {
        let (k, camera_in_table) = camera();
        estimate(
            &beam(),
            found,
            &k,
            &camera_in_table,
            None,
            TablePrior::Free,
            &Choice::default(),
        )
        .expect("estimate")
    }

    #[test]
    fn a_tag_displaced_from_its_place_is_dropped_before_the_joint_solve() {
        let at = world_state::table_pose(0.03, 0.02, 0.0, 0.2);
        let still = vec![Isometry3::identity(); 4];
        let clean = solve(&detections(&beam(), &at, &still));
        assert!(clean.dropped.is_empty());
        assert_eq!(clean.tags_seen, 4);
        assert!(clean.reprojection_px < 1e-6, "{}", clean.reprojection_px);
        assert!((clean.pose.translation.vector - at.translation.vector).norm() < 1e-6);
        // Tag 2 knocked 5 cm along the beam.
        let mut knocked = still.clone();
        knocked[2] = Isometry3::translation(0.05, 0.0, 0.0);
        let e = solve(&detections(&beam(), &at, &knocked));
        assert_eq!(e.dropped, vec![2]);
        assert_eq!(e.tags_seen, 3);
        assert_eq!(e.tags.iter().map(|t| t.id).collect::<Vec<_>>(), [0, 1, 3]);
        assert!((e.pose.translation.vector - at.translation.vector).norm() < 1e-6);
        // Without the consensus the joint solve takes it in: a poor fit,
        // the pose pulled off.
        let (k, camera_in_table) = camera();
        let loose = Rules {
            consensus: Consensus {
                max_distance_error: 1.0,
                max_angle_error: std::f64::consts::PI,
            },
            ..Rules::default()
        };
        let all = estimate_with(
            &beam(),
            &detections(&beam(), &at, &knocked),
            &k,
            &camera_in_table,
            None,
            TablePrior::Free,
            &loose,
        )
        .expect("estimate");
        assert!(all.dropped.is_empty());
        assert!(all.reprojection_px > 3.0, "{}", all.reprojection_px);
        assert!((all.pose.translation.vector - at.translation.vector).norm() > 0.005);
        // A tag turned 90° on its place disagrees too.
        let mut turned = still.clone();
        turned[0] = Isometry3::from_parts(
            Translation3::new(-0.24, 0.0, 0.02),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        ) * Isometry3::translation(0.24, 0.0, -0.02);
        assert_eq!(solve(&detections(&beam(), &at, &turned)).dropped, vec![0]);
    }

    #[test]
    fn two_tags_that_disagree_are_both_kept_and_the_fit_shows_it() {
        let at = world_state::table_pose(0.0, 0.0, 0.0, 0.0);
        let tags = &beam()[..2];
        let moved = [
            Isometry3::identity(),
            Isometry3::translation(0.05, 0.0, 0.0),
        ];
        let (k, camera_in_table) = camera();
        let e = estimate(
            tags,
            &detections(tags, &at, &moved),
            &k,
            &camera_in_table,
            None,
            TablePrior::Free,
            &Choice::default(),
        )
        .expect("estimate");
        assert!(e.dropped.is_empty());
        assert_eq!(e.tags_seen, 2);
        assert!(e.reprojection_px > 3.0, "{}", e.reprojection_px);
        let flags = consensus(&[], &Consensus::default());
        assert!(flags.is_empty());
    }
}
