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

use nalgebra::{Isometry3, Point3, Vector2};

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
/// [`Detection::corners_cv`] gives.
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
    let mut points: Vec<Correspondence> = Vec::new();
    let mut pixels: Vec<Vector2<f64>> = Vec::new();
    let mut seeds: Vec<Isometry3<f64>> = Vec::new();
    let mut tags_seen = 0;
    let mut single: Option<Solutions> = None;
    for tag in tags {
        let Some(d) = detections.iter().find(|d| d.id == tag.id) else {
            continue;
        };
        let corners = d.corners_cv();
        let own = tag_correspondences(camera, &corners, &Isometry3::identity(), tag.size)
            .map_err(BundleError::Geometry)?;
        // Each tag alone: both of its planar solutions seed the bundle.
        if let Ok(s) = pose::solve(&own, &[]) {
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
    })
}
