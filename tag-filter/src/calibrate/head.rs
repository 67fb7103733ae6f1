//! A camera on a pan/tilt head ([`crate::camera::Extrinsics::PanTilt`],
//! `world_state::PanTiltHead`): `camera_in_tilt`, and optionally the head's
//! base in the table frame, from views of surveyed tags at known head
//! angles.
//!
//! The model is the head's: `camera_in_table(pan, tilt) = base · Hᵢ ·
//! camera_in_tilt`, `Hᵢ = Rz(panᵢ) · Ry(tiltᵢ)`.
//!
//! Observability:
//! - with the base known, `camera_in_tilt` is fully determined by any one
//!   view (it is that view's camera pose moved through the head); more
//!   views average;
//! - with the base solved too, the problem is the robot-world/hand-eye one
//!   (`camera_in_table = Z Hᵢ X`, [`super::hand_eye`]): pan alone (all
//!   `Hᵢ` about z) leaves the base's rotation about and offset along its z
//!   traded against `camera_in_tilt`'s; tilt alone the same about y; views
//!   at two or more pans *and* two or more tilts determine all 12. A
//!   constant zero offset of either encoder is absorbed: pan's in the
//!   base's yaw, tilt's in `camera_in_tilt`.
//!
//! Initial guess: each view's camera pose ([`super::camera::solve_camera`]),
//! then `camera_in_tilt = (base · Hᵢ)⁻¹ · camera_in_table` averaged (base
//! known) or Shah's closed form ([`super::hand_eye::closed_form`]); then
//! Levenberg–Marquardt on every corner of every view.

use nalgebra::{DMatrix, Isometry3, Translation3, UnitQuaternion, Vector3};

use super::camera::solve_camera;
use super::hand_eye::{check_conditioning, closed_form};
use super::lm::fit_corners;
use super::{
    check_pose, reprojection, sigmas, summarise, survey_index, surveyed_observations,
    CalibrationError, DroppedCorner, FitOptions, SurveyedTag, TagCorners,
};
use crate::camera::Intrinsics;

/// One view of the head: its angles and the frames taken there.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadView {
    /// Pan angle, rad (about the base's z).
    pub pan: f64,
    /// Tilt angle, rad (about the panned y).
    pub tilt: f64,
    /// Frames at these angles, each a frame's detections.
    pub frames: Vec<Vec<TagCorners>>,
}

/// The head's base: known, or solved with `camera_in_tilt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HeadBase {
    /// The base's pose in the table frame is known (e.g. surveyed).
    Known(Isometry3<f64>),
    /// Solve it too (needs views at ≥ 2 pans and ≥ 2 tilts).
    Solve,
}

/// A calibrated head.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadFit {
    /// The head's base in the table frame (the given one when known).
    pub base: Isometry3<f64>,
    /// The camera's optical frame in the tilt link's frame.
    pub camera_in_tilt: Isometry3<f64>,
    /// Whether `base` was solved.
    pub base_solved: bool,
    /// RMS reprojection error of the used corners, pixels.
    pub rms_px: f64,
    /// Largest error of a used corner, pixels.
    pub max_px: f64,
    /// Corners used.
    pub corners_used: usize,
    /// Views with a used corner.
    pub views_used: usize,
    /// Covariance in [`super::lm::oplus`]'s tangent space, `(tx, ty, tz,
    /// rx, ry, rz)` of `camera_in_tilt` (in the tilt link's frame), then,
    /// with the base solved, of `base` (in the table frame): 6×6 or 12×12.
    pub covariance: DMatrix<f64>,
    /// σ of `camera_in_tilt`'s position along the tilt link's axes, m.
    pub sigma_camera_translation_m: Vector3<f64>,
    /// σ of its rotation about the tilt link's axes, degrees.
    pub sigma_camera_rotation_deg: Vector3<f64>,
    /// σ of the base's position (m) and rotation (degrees) about the table's
    /// axes, when solved.
    pub sigma_base: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Corners left out as outliers (`frame` is the view index).
    pub dropped: Vec<DroppedCorner>,
}

impl HeadFit {
    /// The camera in the table frame at head angles `(pan, tilt)`, rad.
    #[must_use]
    pub fn camera_in_table(&self, pan: f64, tilt: f64) -> Isometry3<f64> {
        self.base * head_rotation(pan, tilt) * self.camera_in_tilt
    }
}

/// The head's rotation at `(pan, tilt)`.
fn head_rotation(pan: f64, tilt: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pan)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt),
    )
}

/// Calibrate a pan/tilt head from views of surveyed tags.
///
/// # Errors
/// Invalid input (non-finite angles); a view without surveyed tags; with
/// the base solved, views not turning about two axes
/// ([`CalibrationError::Degenerate`]); the solve failing.
pub fn solve_head(
    intrinsics: &Intrinsics,
    tags: &[SurveyedTag],
    views: &[HeadView],
    base: HeadBase,
    options: &FitOptions,
) -> Result<HeadFit, CalibrationError> {
    let survey = survey_index(tags)?;
    if views.is_empty() {
        return Err(CalibrationError::TooFew("no head views".into()));
    }
    let mut links = Vec::with_capacity(views.len());
    let mut cameras = Vec::with_capacity(views.len());
    for (i, v) in views.iter().enumerate() {
        if !(v.pan.is_finite() && v.tilt.is_finite()) {
            return Err(CalibrationError::Invalid(format!(
                "view {i}: head angles pan {} tilt {}",
                v.pan, v.tilt
            )));
        }
        links.push(head_rotation(v.pan, v.tilt));
        let fit = solve_camera(intrinsics, tags, &v.frames, options)
            .map_err(|e| CalibrationError::Failed(format!("view {i}: {e}")))?;
        cameras.push(fit.camera_in_table);
    }
    let (base_start, camera_start) = match base {
        HeadBase::Known(b) => {
            check_pose("head base", &b)?;
            let each: Vec<Isometry3<f64>> = cameras
                .iter()
                .zip(&links)
                .map(|(c, h)| (b * h).inverse() * c)
                .collect();
            (b, mean_pose(&each))
        }
        HeadBase::Solve => {
            if views.len() < 3 {
                return Err(CalibrationError::TooFew(format!(
                    "{} views; solving the head's base needs at least 3, at two pans and two tilts",
                    views.len()
                )));
            }
            check_conditioning(&links, "head views")?;
            closed_form(&cameras, &links)?
        }
    };
    let mut observations = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let mut o = surveyed_observations(&survey, &v.frames, 0)?;
        for x in &mut o {
            x.frame = i;
        }
        observations.extend(o);
    }
    let solve_base = matches!(base, HeadBase::Solve);
    let start: Vec<Isometry3<f64>> = if solve_base {
        vec![camera_start, base_start]
    } else {
        vec![camera_start]
    };
    let fit = fit_corners(
        &start,
        observations.len(),
        |p, r| {
            let b = if solve_base { p[1] } else { base_start };
            let table_in_camera: Vec<Isometry3<f64>> =
                links.iter().map(|h| (b * h * p[0]).inverse()).collect();
            reprojection(intrinsics, &observations, |o| table_in_camera[o.frame], r)
        },
        &options.robust,
        &options.lm,
    )?;
    let s = summarise(&observations, &fit);
    let (sigma_camera_translation_m, sigma_camera_rotation_deg) = sigmas(&fit.covariance, 0);
    Ok(HeadFit {
        base: if solve_base {
            fit.fit.poses[1]
        } else {
            base_start
        },
        camera_in_tilt: fit.fit.poses[0],
        base_solved: solve_base,
        rms_px: s.rms_px,
        max_px: s.max_px,
        corners_used: fit.used.iter().filter(|u| **u).count(),
        views_used: s.frames_used,
        sigma_base: solve_base.then(|| sigmas(&fit.covariance, 6)),
        covariance: fit.covariance,
        sigma_camera_translation_m,
        sigma_camera_rotation_deg,
        dropped: s.dropped,
    })
}

/// The mean of poses: mean position, normalised sign-aligned quaternion
/// sum (the chordal mean, for rotations close together).
pub(crate) fn mean_pose(poses: &[Isometry3<f64>]) -> Isometry3<f64> {
    let n = poses.len().max(1) as f64;
    let t = poses
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / n;
    let Some(first) = poses.first() else {
        return Isometry3::identity();
    };
    let mut q = nalgebra::Vector4::zeros();
    for p in poses {
        let c = p.rotation.coords;
        q += if c.dot(&first.rotation.coords) < 0.0 {
            -c
        } else {
            c
        };
    }
    let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q));
    Isometry3::from_parts(Translation3::from(t), rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::camera::tests::frames;

    /// A head 1.3 m up whose camera at `(0, 0.3)` is the camera scene's.
    fn head() -> world_state::PanTiltHead {
        let (_, _, camera) = crate::calibrate::camera::tests::scene();
        let base = Isometry3::from_parts(
            Translation3::new(0.05, -0.75, 1.3),
            UnitQuaternion::from_euler_angles(0.02, -0.01, 1.6),
        );
        world_state::PanTiltHead {
            base,
            camera_in_tilt: (base * head_rotation(0.0, 0.3)).inverse() * camera,
            pan: 0.0,
            tilt: 0.3,
            sweep: None,
        }
    }

    fn views(h: &world_state::PanTiltHead, angles: &[(f64, f64)]) -> Vec<HeadView> {
        let (intrinsics, tags, _) = crate::calibrate::camera::tests::scene();
        angles
            .iter()
            .enumerate()
            .map(|(i, &(pan, tilt))| HeadView {
                pan,
                tilt,
                frames: frames(
                    &intrinsics,
                    &tags,
                    &h.camera_in_table(pan, tilt),
                    3,
                    0.3,
                    i as u64,
                ),
            })
            .collect()
    }

    #[test]
    fn camera_in_tilt_and_base_are_found_from_pans_and_tilts_and_pan_alone_is_refused() {
        let (intrinsics, tags, _) = crate::calibrate::camera::tests::scene();
        let h = head();
        // The camera must see the tags: check the views' poses look down.
        let angles = [
            (-0.08, 0.25),
            (0.0, 0.3),
            (0.1, 0.35),
            (0.05, 0.4),
            (-0.1, 0.32),
            (0.08, 0.22),
        ];
        let v = views(&h, &angles);
        let known = solve_head(
            &intrinsics,
            &tags,
            &v,
            HeadBase::Known(h.base),
            &FitOptions::default(),
        )
        .expect("known base");
        let (dt, dr) = crate::calibrate::pose_difference(&known.camera_in_tilt, &h.camera_in_tilt);
        println!(
            "head, base known: camera_in_tilt {:.3} mm {:.4}°",
            dt * 1e3,
            dr.to_degrees()
        );
        assert!(
            dt < 0.002 && dr.to_degrees() < 0.2,
            "{dt} {}",
            dr.to_degrees()
        );
        assert_eq!(known.covariance.nrows(), 6);
        let both = solve_head(
            &intrinsics,
            &tags,
            &v,
            HeadBase::Solve,
            &FitOptions::default(),
        )
        .expect("both");
        let (dt, dr) = crate::calibrate::pose_difference(
            &both.camera_in_table(0.0, 0.3),
            &h.camera_in_table(0.0, 0.3),
        );
        assert!(
            dt < 0.002 && dr.to_degrees() < 0.2,
            "{dt} {}",
            dr.to_degrees()
        );
        // Apart, base and camera_in_tilt are as good as their sigmas say:
        // small head angles trade them against each other.
        println!(
            "head, base solved: the camera at (0, 0.3) {:.3} mm {:.4}°",
            dt * 1e3,
            dr.to_degrees()
        );
        let (st, sr) = both.sigma_base.expect("solved");
        let e = both.base.translation.vector - h.base.translation.vector;
        for k in 0..3 {
            assert!(
                e[k].abs() < 5.0 * st[k],
                "base axis {k}: {} vs σ {}",
                e[k],
                st[k]
            );
        }
        assert!(both.base.rotation.angle_to(&h.base.rotation).to_degrees() < 5.0 * sr.norm());
        assert!(both.covariance.nrows() == 12);
        let pan_only: Vec<(f64, f64)> = angles.iter().map(|(p, _)| (*p, 0.3)).collect();
        let e = solve_head(
            &intrinsics,
            &tags,
            &views(&h, &pan_only),
            HeadBase::Solve,
            &FitOptions::default(),
        )
        .expect_err("pan only");
        assert!(matches!(e, CalibrationError::Degenerate(_)), "{e}");
    }
}
