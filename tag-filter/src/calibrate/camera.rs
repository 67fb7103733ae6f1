//! A camera's optical frame in the table frame from tags surveyed on the
//! table, seen in many frames by the (fixed) camera.
//!
//! 1. Initial guess: per frame, every corner of the surveyed tags in it
//!    solved at once by [`crate::pose::solve`] (IPPE when the tags are
//!    coplanar, as on a flat table; otherwise seeded by each tag's own
//!    two solutions moved to the table); the frame whose solution
//!    reprojects all frames best wins.
//! 2. Levenberg–Marquardt ([`super::lm`]) on the reprojection error of
//!    every corner of every frame through the lens model, outliers beyond
//!    `k` MADs dropped and reported ([`super::Robust`]).

use nalgebra::{Isometry3, Matrix6, Vector3};

use super::lm::{fit_corners, CornerFit};
use super::{
    reprojection, sigmas, summarise, survey_index, surveyed_observations, CalibrationError,
    DroppedCorner, FitOptions, Observation, SurveyedTag, TagCorners,
};
use crate::camera::Intrinsics;
use crate::pose::{self, Correspondence};

/// A camera located in the table frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFit {
    /// The camera's optical frame in the table frame.
    pub camera_in_table: Isometry3<f64>,
    /// RMS reprojection error of the used corners, pixels.
    pub rms_px: f64,
    /// Largest reprojection error of a used corner, pixels.
    pub max_px: f64,
    /// Corners used.
    pub corners_used: usize,
    /// Frames with a used corner.
    pub frames_used: usize,
    /// Covariance of `camera_in_table` in [`super::lm::oplus`]'s tangent
    /// space, order `(tx, ty, tz, rx, ry, rz)`: the camera's position (m)
    /// and its rotation about the table's axes (rad), from `(JᵀJ)⁻¹ σ²`,
    /// σ² the residuals' variance.
    pub covariance: Matrix6<f64>,
    /// Standard deviation of the camera's position along the table's axes, m.
    pub sigma_translation_m: Vector3<f64>,
    /// Standard deviation of its rotation about the table's axes, degrees.
    pub sigma_rotation_deg: Vector3<f64>,
    /// RMS reprojection error per tag id (used corners), pixels.
    pub per_tag: Vec<(u32, f64)>,
    /// Corners left out as outliers.
    pub dropped: Vec<DroppedCorner>,
}

/// Locate a fixed camera: the initial guess ([`initial_camera`]) refined
/// ([`refine_camera`]). `frames[f]` is frame `f`'s detections; tags not in
/// `tags` are ignored.
///
/// # Errors
/// Invalid input; no frame with a surveyed tag; the solve failing.
pub fn solve_camera(
    intrinsics: &Intrinsics,
    tags: &[SurveyedTag],
    frames: &[Vec<TagCorners>],
    options: &FitOptions,
) -> Result<CameraFit, CalibrationError> {
    let start = initial_camera(intrinsics, tags, frames)?;
    refine_camera(intrinsics, tags, frames, &start, options)
}

/// The initial guess of [`solve_camera`]: the camera in the table frame
/// from the single frame whose all-corner PnP solution reprojects every
/// frame's corners best.
///
/// # Errors
/// Invalid input; no frame gives a pose.
pub fn initial_camera(
    intrinsics: &Intrinsics,
    tags: &[SurveyedTag],
    frames: &[Vec<TagCorners>],
) -> Result<Isometry3<f64>, CalibrationError> {
    intrinsics
        .validate()
        .map_err(|e| CalibrationError::Invalid(e.to_string()))?;
    let survey = survey_index(tags)?;
    let all = surveyed_observations(&survey, frames, 0)?;
    if all.is_empty() {
        return Err(CalibrationError::TooFew(
            "no surveyed tag in any frame".into(),
        ));
    }
    let mut candidates: Vec<Isometry3<f64>> = Vec::new();
    for frame in frames {
        let mut points = Vec::new();
        let mut seeds = Vec::new();
        for c in frame {
            let Some(tag) = survey.get(&c.id) else {
                continue;
            };
            let Ok(own) = crate::bundle::tag_correspondences(
                intrinsics,
                &c.corners_px,
                &Isometry3::identity(),
                tag.size,
            ) else {
                continue;
            };
            // Each tag alone: table_in_camera = tag_in_camera · table_in_tag.
            if let Ok(s) = pose::solve(&own, &[]) {
                let inv = tag.pose.inverse();
                seeds.push(s.best.pose * inv);
                if let Some(second) = s.second {
                    seeds.push(second.pose * inv);
                }
            }
            points.extend(own.iter().map(|p| Correspondence {
                object: tag.pose * p.object,
                image: p.image,
            }));
        }
        if let Ok(s) = pose::solve(&points, &seeds) {
            candidates.push(s.best.pose.inverse());
            candidates.extend(s.second.map(|x| x.pose.inverse()));
        }
    }
    let mut r = Vec::new();
    candidates
        .into_iter()
        .filter_map(|c| {
            let to_camera = c.inverse();
            reprojection(intrinsics, &all, |_| to_camera, &mut r)
                .then(|| (c, r.iter().map(|v| v * v).sum::<f64>()))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(c, _)| c)
        .ok_or_else(|| CalibrationError::Failed("no frame's corners give a camera pose".into()))
}

/// Refine a camera pose from `start` (e.g. a scenario's typed pose, or
/// [`initial_camera`]'s) on every corner of every frame.
///
/// # Errors
/// Invalid input; too few corners (fewer than 4); `start` putting a
/// corner behind the camera; degenerate geometry.
pub fn refine_camera(
    intrinsics: &Intrinsics,
    tags: &[SurveyedTag],
    frames: &[Vec<TagCorners>],
    start: &Isometry3<f64>,
    options: &FitOptions,
) -> Result<CameraFit, CalibrationError> {
    intrinsics
        .validate()
        .map_err(|e| CalibrationError::Invalid(e.to_string()))?;
    super::check_pose("start", start)?;
    let survey = survey_index(tags)?;
    let observations = surveyed_observations(&survey, frames, 0)?;
    if observations.len() < 4 {
        return Err(CalibrationError::TooFew(format!(
            "{} corners of surveyed tags; a camera pose needs at least 4",
            observations.len()
        )));
    }
    let fit = fit_camera(intrinsics, &observations, start, options)?;
    let s = summarise(&observations, &fit);
    let covariance = Matrix6::from_fn(|i, j| fit.covariance[(i, j)]);
    let (sigma_translation_m, sigma_rotation_deg) = sigmas(&fit.covariance, 0);
    Ok(CameraFit {
        camera_in_table: fit.fit.poses[0],
        rms_px: s.rms_px,
        max_px: s.max_px,
        corners_used: fit.used.iter().filter(|u| **u).count(),
        frames_used: s.frames_used,
        covariance,
        sigma_translation_m,
        sigma_rotation_deg,
        per_tag: s.per_tag,
        dropped: s.dropped,
    })
}

fn fit_camera(
    intrinsics: &Intrinsics,
    observations: &[Observation],
    start: &Isometry3<f64>,
    options: &FitOptions,
) -> Result<CornerFit, CalibrationError> {
    fit_corners(
        &[*start],
        observations.len(),
        |p, r| {
            let to_camera = p[0].inverse();
            reprojection(intrinsics, observations, |_| to_camera, r)
        },
        &options.robust,
        &options.lm,
    )
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// Six 5 cm tags on the table, a 1280×720 camera 1.2 m up looking
    /// down obliquely (35° from vertical) at them.
    pub(crate) fn scene() -> (Intrinsics, Vec<SurveyedTag>, Isometry3<f64>) {
        let intrinsics = Intrinsics::ideal(1280, 720, 60.0);
        let tags = [
            (0, -0.25, -0.1, 0.3),
            (1, 0.0, -0.15, -0.2),
            (2, 0.25, -0.1, 1.0),
            (3, -0.25, 0.2, 0.0),
            (4, 0.05, 0.25, 2.5),
            (5, 0.3, 0.2, -1.4),
        ]
        .map(|(id, x, y, yaw)| SurveyedTag {
            id,
            size: 0.05,
            pose: Isometry3::from_parts(
                Translation3::new(x, y, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
        })
        .to_vec();
        let camera = Isometry3::from_parts(
            Translation3::new(0.05, -0.8, 1.2),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 35f64.to_radians(), 0.0, 0.0),
        );
        (intrinsics, tags, camera)
    }

    /// `n` frames of the tags' corners projected, with pixel noise σ.
    pub(crate) fn frames(
        intrinsics: &Intrinsics,
        tags: &[SurveyedTag],
        camera: &Isometry3<f64>,
        n: usize,
        sigma: f64,
        seed: u64,
    ) -> Vec<Vec<TagCorners>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).expect("sigma");
        (0..n)
            .map(|_| {
                tags.iter()
                    .map(|t| TagCorners {
                        id: t.id,
                        corners_px: pose::tag_corners(t.size).map(|c| {
                            let p = intrinsics
                                .project(&(camera.inverse() * t.pose * c))
                                .expect("in front");
                            [p.x + noise.sample(&mut rng), p.y + noise.sample(&mut rng)]
                        }),
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn a_camera_is_found_from_noisy_corners_and_a_wrong_start_and_its_sigma_is_honest() {
        let (intrinsics, tags, truth) = scene();
        let wrong = Isometry3::from_parts(
            Translation3::new(0.06, -0.04, 0.05),
            UnitQuaternion::from_euler_angles(0.05, -0.07, 0.06),
        ) * truth;
        let mut normalised = Vec::new();
        let (mut worst_t, mut worst_r) = (0.0f64, 0.0f64);
        for seed in 0..20 {
            let f = frames(&intrinsics, &tags, &truth, 10, 0.3, seed);
            let from_guess =
                solve_camera(&intrinsics, &tags, &f, &FitOptions::default()).expect("camera");
            let fit = refine_camera(&intrinsics, &tags, &f, &wrong, &FitOptions::default())
                .expect("camera");
            let (dt, dr) =
                super::super::pose_difference(&fit.camera_in_table, &from_guess.camera_in_table);
            assert!(dt < 1e-7 && dr < 1e-8, "same minimum: {dt} {dr}");
            let e = fit.camera_in_table.translation.vector - truth.translation.vector;
            worst_t = worst_t.max(e.norm());
            worst_r = worst_r.max(fit.camera_in_table.rotation.angle_to(&truth.rotation));
            for k in 0..3 {
                normalised.push(e[k] / fit.sigma_translation_m[k]);
            }
            // Gaussian noise: at most a rare corner beyond 5 MADs.
            assert!(fit.corners_used >= 238 && fit.frames_used == 10);
            assert!(fit.rms_px > 0.2 && fit.rms_px < 0.6, "{}", fit.rms_px);
            assert_eq!(fit.per_tag.len(), 6);
        }
        assert!(
            worst_t < 0.002 && worst_r.to_degrees() < 0.2,
            "{worst_t} m {}°",
            worst_r.to_degrees()
        );
        // Errors over sigmas: unit variance, within what 60 samples allow.
        let var = normalised.iter().map(|x| x * x).sum::<f64>() / normalised.len() as f64;
        println!(
            "camera, 20 seeds, 10 frames, 0.3 px: worst {:.3} mm {:.4}°, mean (error/σ)² {var:.2}",
            worst_t * 1e3,
            worst_r.to_degrees()
        );
        assert!((0.5..2.0).contains(&var), "{var}");
    }

    #[test]
    fn corrupted_corners_are_dropped_and_named() {
        let (intrinsics, tags, truth) = scene();
        let mut f = frames(&intrinsics, &tags, &truth, 5, 0.3, 7);
        f[2][4].corners_px[1][0] += 25.0;
        f[4][0].corners_px[3][1] -= 12.0;
        let fit = solve_camera(&intrinsics, &tags, &f, &FitOptions::default()).expect("camera");
        let mut dropped: Vec<(usize, u32, usize)> = fit
            .dropped
            .iter()
            .map(|d| (d.frame, d.id, d.corner))
            .collect();
        dropped.sort_unstable();
        assert_eq!(dropped, vec![(2, 4, 1), (4, 0, 3)]);
        assert!(fit.dropped.iter().all(|d| d.error_px > 10.0));
        let (dt, dr) = super::super::pose_difference(&fit.camera_in_table, &truth);
        assert!(dt < 0.002 && dr.to_degrees() < 0.2);
        assert!(fit.max_px < 1.5);
    }

    #[test]
    fn bad_input_is_refused_clearly() {
        let (intrinsics, tags, truth) = scene();
        let f = frames(&intrinsics, &tags, &truth, 1, 0.0, 0);
        let opts = FitOptions::default();
        let e = solve_camera(&intrinsics, &tags, &[], &opts).expect_err("no frames");
        assert!(matches!(e, CalibrationError::TooFew(_)), "{e}");
        let mut twice = f.clone();
        let first = twice[0][0];
        twice[0].push(first);
        let e = solve_camera(&intrinsics, &tags, &twice, &opts)
            .expect_err("twice")
            .to_string();
        assert!(e.contains("tag 0 twice in frame 0"), "{e}");
        let mut nan = f.clone();
        nan[0][1].corners_px[0][0] = f64::NAN;
        let e = solve_camera(&intrinsics, &tags, &nan, &opts)
            .expect_err("nan")
            .to_string();
        assert!(e.contains("non-finite"), "{e}");
        let mut small = tags.clone();
        small[0].size = 0.0;
        let e = solve_camera(&intrinsics, &small, &f, &opts)
            .expect_err("size")
            .to_string();
        assert!(e.contains("size"), "{e}");
        // Only unknown tags: nothing to solve from.
        let unknown: Vec<Vec<TagCorners>> = f
            .iter()
            .map(|fr| {
                fr.iter()
                    .map(|c| TagCorners {
                        id: c.id + 100,
                        ..*c
                    })
                    .collect()
            })
            .collect();
        assert!(matches!(
            solve_camera(&intrinsics, &tags, &unknown, &opts),
            Err(CalibrationError::TooFew(_))
        ));
        // A start looking away from the table.
        let away = truth * Isometry3::rotation(Vector3::new(std::f64::consts::PI, 0.0, 0.0));
        assert!(matches!(
            refine_camera(&intrinsics, &tags, &f, &away, &opts),
            Err(CalibrationError::Failed(_))
        ));
    }
}
