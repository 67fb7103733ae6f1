//! Calibration of a cell from AprilTags: the math only (no I/O, no async).
//!
//! - [`camera`]: a camera's optical frame in the table frame, from tags
//!   surveyed on the table ([`camera::solve_camera`]);
//! - [`head`]: a camera on a pan/tilt head, `camera_in_tilt` (and the head's
//!   base) from views at known head angles ([`head::solve_head`]);
//! - [`hand_eye`]: an arm's base in the table frame and the tool tag in the
//!   tool frame, the robot-world/hand-eye problem `AX = ZB` (Shah's closed
//!   form, then Levenberg–Marquardt on the corners) ([`hand_eye::solve_hand_eye`]);
//! - [`agreement`]: several calibrated cameras compared on the tags they
//!   all see, and the one that disagrees named ([`agreement::compare`]);
//! - [`lm`]: the small dense Levenberg–Marquardt over poses they share.
//!
//! Every fit minimises the reprojection error, in pixels through the lens
//! model ([`crate::camera::Intrinsics::project`]), of every tag corner it
//! is given (detector order, OpenCV pixel convention:
//! [`crate::apriltag::Detection::corners_cv`], [`crate::pose::tag_corners`]),
//! drops corners beyond `k` median absolute deviations ([`Robust`]) and
//! reports them, and gives the covariance of its poses from `(JᵀJ)⁻¹ σ²`
//! in the tangent space of [`lm::oplus`]: per pose `(δt, δω)`, translation
//! first, both in the frame the pose maps into. Method, observability and
//! measured accuracy: `docs/calibration.md`.
//!
//! A camera 1.2 m above the table, located from three surveyed tags:
//!
//! ```
//! use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
//! use tag_filter::calibrate::camera::solve_camera;
//! use tag_filter::calibrate::{FitOptions, SurveyedTag, TagCorners};
//! use tag_filter::camera::Intrinsics;
//! use tag_filter::pose::tag_corners;
//!
//! let intrinsics = Intrinsics::ideal(1280, 720, 60.0);
//! let truth = Isometry3::from_parts(
//!     Translation3::new(0.1, -0.6, 1.2),
//!     UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.4, 0.0, 0.1),
//! );
//! let tags: Vec<SurveyedTag> = [(0, -0.2, 0.0), (1, 0.2, 0.05), (2, 0.0, -0.2)]
//!     .into_iter()
//!     .map(|(id, x, y)| SurveyedTag { id, size: 0.05, pose: Isometry3::translation(x, y, 0.0) })
//!     .collect();
//! // What the camera sees (here: projected; in a cell: the detector's corners_cv).
//! let frame: Vec<TagCorners> = tags
//!     .iter()
//!     .map(|t| TagCorners {
//!         id: t.id,
//!         corners_px: tag_corners(t.size).map(|c| {
//!             let p = intrinsics
//!                 .project(&(truth.inverse() * t.pose * c))
//!                 .expect("in front");
//!             [p.x, p.y]
//!         }),
//!     })
//!     .collect();
//! let fit = solve_camera(&intrinsics, &tags, &[frame], &FitOptions::default())?;
//! assert!((fit.camera_in_table.translation.vector - truth.translation.vector).norm() < 1e-6);
//! assert!(fit.rms_px < 1e-6 && fit.corners_used == 12 && fit.dropped.is_empty());
//! # Ok::<(), tag_filter::calibrate::CalibrationError>(())
//! ```

pub mod agreement;
pub mod camera;
pub mod hand_eye;
pub mod head;
pub mod lm;

use nalgebra::{DMatrix, Isometry3, Vector2, Vector3};

use crate::camera::Intrinsics;
use crate::pose::{self, Solutions};

/// A tag fixed at a surveyed pose in the table frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurveyedTag {
    /// Tag id.
    pub id: u32,
    /// Edge of the black square, m.
    pub size: f64,
    /// The tag's frame ([`crate::pose`]'s) in the table frame.
    pub pose: Isometry3<f64>,
}

/// One tag's four corners as the detector saw them in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagCorners {
    /// Tag id.
    pub id: u32,
    /// Corners in the detector's order, pixels, OpenCV convention (pixel
    /// centres at integers: [`crate::apriltag::Detection::corners_cv`]).
    pub corners_px: [[f64; 2]; 4],
}

/// Why a calibration could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Input out of range: non-finite numbers, a non-positive tag size,
    /// an id twice in one frame or in the survey.
    #[error("invalid calibration input: {0}")]
    Invalid(String),
    /// Not enough observations for the unknowns.
    #[error("too few observations: {0}")]
    TooFew(String),
    /// The observations do not determine the unknowns.
    #[error("degenerate observations: {0}")]
    Degenerate(String),
    /// The solver found no valid solution (a point behind the camera, no
    /// pose from the corners).
    #[error("calibration failed: {0}")]
    Failed(String),
}

/// Dropping corners whose reprojection error is an outlier: after each
/// fit, corners beyond `max(floor_px, median + k · 1.4826 · MAD)` of all
/// corners' errors are left out and the fit repeated (at most
/// `max_rounds` times, until the set is stable).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Robust {
    /// `k`, in robust standard deviations (1.4826 · MAD).
    pub k: f64,
    /// Corners within this error are never dropped, pixels.
    pub floor_px: f64,
    /// Most refits.
    pub max_rounds: usize,
}

impl Default for Robust {
    fn default() -> Self {
        Self {
            k: 5.0,
            floor_px: 1.0,
            max_rounds: 5,
        }
    }
}

/// Options shared by the fits.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FitOptions {
    /// Outlier rejection.
    pub robust: Robust,
    /// The solver.
    pub lm: lm::LmOptions,
}

/// A corner left out of a fit as an outlier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroppedCorner {
    /// Index of its frame (or sample, or view) in the input.
    pub frame: usize,
    /// Tag id.
    pub id: u32,
    /// Corner index, detector order.
    pub corner: usize,
    /// Its reprojection error at the final fit, pixels.
    pub error_px: f64,
}

/// The pose of a tag of edge `size` in the camera frame from its four
/// corners in one or more frames of a still tag (IPPE and orthogonal
/// iteration on all of them, both planar solutions: [`crate::pose::solve`]).
///
/// # Errors
/// No frames, ids differing, non-finite corners, a corner outside the lens
/// model, degenerate corners.
pub fn tag_in_camera(
    intrinsics: &Intrinsics,
    frames: &[TagCorners],
    size: f64,
) -> Result<Solutions, CalibrationError> {
    let Some(first) = frames.first() else {
        return Err(CalibrationError::TooFew("no corners of the tag".into()));
    };
    let mut points = Vec::with_capacity(4 * frames.len());
    for c in frames {
        check_corners(c)?;
        if c.id != first.id {
            return Err(CalibrationError::Invalid(format!(
                "tags {} and {} given as one",
                first.id, c.id
            )));
        }
        points.extend(
            crate::bundle::tag_correspondences(
                intrinsics,
                &c.corners_px,
                &Isometry3::identity(),
                size,
            )
            .map_err(|e| CalibrationError::Failed(format!("tag {}: {e}", c.id)))?,
        );
    }
    pose::solve(&points, &[])
        .map_err(|e| CalibrationError::Failed(format!("tag {}: {e}", first.id)))
}

/// Translation (m) and rotation (rad) from `a` to `b`.
#[must_use]
pub fn pose_difference(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

/// The standard deviations of one pose's 6 tangent coordinates at
/// `offset` in a covariance: translation (m) and rotation (deg).
fn sigmas(covariance: &DMatrix<f64>, offset: usize) -> (Vector3<f64>, Vector3<f64>) {
    let s = |k: usize| covariance[(offset + k, offset + k)].max(0.0).sqrt();
    (
        Vector3::new(s(0), s(1), s(2)),
        Vector3::new(s(3), s(4), s(5)).map(f64::to_degrees),
    )
}

/// Check a tag's corners are finite.
fn check_corners(c: &TagCorners) -> Result<(), CalibrationError> {
    if c.corners_px.iter().flatten().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(CalibrationError::Invalid(format!(
            "tag {}: non-finite corner {:?}",
            c.id, c.corners_px
        )))
    }
}

/// Check a pose is finite.
fn check_pose(what: &str, p: &Isometry3<f64>) -> Result<(), CalibrationError> {
    if p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
    {
        Ok(())
    } else {
        Err(CalibrationError::Invalid(format!(
            "{what}: non-finite pose {p:?}"
        )))
    }
}

/// The surveyed tags by id, checked.
fn survey_index(
    tags: &[SurveyedTag],
) -> Result<std::collections::HashMap<u32, SurveyedTag>, CalibrationError> {
    let mut out = std::collections::HashMap::new();
    for t in tags {
        if !(t.size.is_finite() && t.size > 0.0) {
            return Err(CalibrationError::Invalid(format!(
                "tag {}: size {} m",
                t.id, t.size
            )));
        }
        check_pose(&format!("surveyed tag {}", t.id), &t.pose)?;
        if out.insert(t.id, *t).is_some() {
            return Err(CalibrationError::Invalid(format!(
                "tag {} surveyed twice",
                t.id
            )));
        }
    }
    Ok(out)
}

/// One observed corner of a known point: where it is in the frame the
/// fit's model maps from, and where it was seen.
#[derive(Debug, Clone, Copy)]
struct Observation {
    /// Frame, sample or view index.
    frame: usize,
    /// Tag id.
    id: u32,
    /// Corner index.
    corner: usize,
    /// The corner in its model frame (table, or tag), m.
    point: nalgebra::Point3<f64>,
    /// Where it was seen, pixels.
    pixel: Vector2<f64>,
}

/// The observations of surveyed tags in `frames`: unknown ids skipped, an
/// id twice in a frame an error.
fn surveyed_observations(
    survey: &std::collections::HashMap<u32, SurveyedTag>,
    frames: &[Vec<TagCorners>],
    frame_offset: usize,
) -> Result<Vec<Observation>, CalibrationError> {
    let mut out = Vec::new();
    for (f, frame) in frames.iter().enumerate() {
        let mut seen = std::collections::HashSet::new();
        for c in frame {
            check_corners(c)?;
            if !seen.insert(c.id) {
                return Err(CalibrationError::Invalid(format!(
                    "tag {} twice in frame {}",
                    c.id,
                    f + frame_offset
                )));
            }
            let Some(tag) = survey.get(&c.id) else {
                continue;
            };
            for (k, (px, p)) in c
                .corners_px
                .iter()
                .zip(pose::tag_corners(tag.size))
                .enumerate()
            {
                out.push(Observation {
                    frame: f + frame_offset,
                    id: c.id,
                    corner: k,
                    point: tag.pose * p,
                    pixel: Vector2::new(px[0], px[1]),
                });
            }
        }
    }
    Ok(out)
}

/// Residuals (pixels, 2 per observation) of observations whose points are
/// mapped into the camera frame by `to_camera(observation)`; false with a
/// point behind the camera.
fn reprojection(
    intrinsics: &Intrinsics,
    observations: &[Observation],
    to_camera: impl Fn(&Observation) -> Isometry3<f64>,
    r: &mut Vec<f64>,
) -> bool {
    r.clear();
    for o in observations {
        let Some(uv) = intrinsics.project(&(to_camera(o) * o.point)) else {
            return false;
        };
        r.push(uv.x - o.pixel.x);
        r.push(uv.y - o.pixel.y);
    }
    true
}

/// Summary of a corner fit: RMS and max error (px) over the used corners,
/// per-tag RMS, and the dropped corners.
struct Summary {
    rms_px: f64,
    max_px: f64,
    per_tag: Vec<(u32, f64)>,
    dropped: Vec<DroppedCorner>,
    frames_used: usize,
}

fn summarise(observations: &[Observation], fit: &lm::CornerFit) -> Summary {
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    let mut per_tag: std::collections::BTreeMap<u32, (f64, usize)> = Default::default();
    let mut dropped = Vec::new();
    let mut frames = std::collections::BTreeSet::new();
    for (o, (&e, &used)) in observations.iter().zip(fit.errors_px.iter().zip(&fit.used)) {
        if used {
            sum += e * e;
            max = max.max(e);
            let t = per_tag.entry(o.id).or_default();
            t.0 += e * e;
            t.1 += 1;
            frames.insert(o.frame);
        } else {
            dropped.push(DroppedCorner {
                frame: o.frame,
                id: o.id,
                corner: o.corner,
                error_px: e,
            });
        }
    }
    let used = fit.used.iter().filter(|u| **u).count().max(1);
    Summary {
        rms_px: (sum / used as f64).sqrt(),
        max_px: max,
        per_tag: per_tag
            .into_iter()
            .map(|(id, (s, n))| (id, (s / n as f64).sqrt()))
            .collect(),
        dropped,
        frames_used: frames.len(),
    }
}
