//! An arm's base in the table frame and its tool tag in the tool frame:
//! the robot-world/hand-eye problem.
//!
//! Sample `i`: `Bᵢ = tool_in_base` (forward kinematics of the measured
//! joints) and the tool tag's corners seen by a calibrated camera
//! (`camera_in_table` known), which give `Aᵢ = tag_in_table` (per-sample
//! PnP). The unknowns `Z = base_in_table`, `X = tag_in_tool` satisfy
//! `Aᵢ = Z Bᵢ X`.
//!
//! 1. Closed form: M. Shah, "Solving the robot-world/hand-eye calibration
//!    problem using the Kronecker product", ASME J. Mechanisms Robotics
//!    5(3), 031007, 2013 ([`shah`], for `A'ᵢ X' = Z' B'ᵢ`), on
//!    `A'ᵢ = Aᵢ⁻¹` (the table in the tag), `B'ᵢ = Bᵢ⁻¹` (the base in the
//!    tool): then `X' = Z` and `Z' = X⁻¹`. This is exactly OpenCV's
//!    `calibrateRobotWorldHandEye(R_world2cam = A'ᵢ, R_base2gripper = B'ᵢ)`
//!    with its world = our table, its camera = our tag, its gripper = our
//!    tool; it returns `base2world = Z`, `gripper2cam = X⁻¹`.
//! 2. Each sample's PnP ambiguity (a small tag's two planar solutions)
//!    resolved towards the closed form's prediction, and the closed form
//!    solved again.
//! 3. Levenberg–Marquardt of `Z` and `X` on the reprojection error of
//!    every corner of every sample, outliers dropped ([`super::Robust`]).
//!
//! Observability: rotations about parallel axes do not determine the
//! translation along that axis. The samples' relative rotations
//! `Bᵢ⁻¹ Bⱼ` must turn about at least two independent axes
//! ([`conditioning`]); otherwise [`solve_hand_eye`] refuses.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3,
};

use super::lm::fit_corners;
use super::{
    check_pose, sigmas, summarise, tag_in_camera, CalibrationError, DroppedCorner, FitOptions,
    Observation, TagCorners,
};
use crate::camera::Intrinsics;
use crate::pose::Solution;

/// One pose of the arm.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEyeSample {
    /// The tool frame in the arm's base frame (forward kinematics of the
    /// measured joints).
    pub tool_in_base: Isometry3<f64>,
    /// The tool tag's corners in frames the camera took at this pose (one
    /// or more: more average the pixel noise).
    pub frames: Vec<TagCorners>,
}

/// The residuals of one sample at the solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleResidual {
    /// RMS reprojection error of its corners, pixels.
    pub rms_px: f64,
    /// Distance between the tag's PnP position and `Z Bᵢ X`'s, mm.
    pub position_mm: f64,
    /// Angle between the tag's PnP orientation and `Z Bᵢ X`'s, degrees.
    pub angle_deg: f64,
}

/// How well a set of tool poses determines the unknowns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditioning {
    /// Pairs of samples whose relative rotation exceeds 2°.
    pub pairs: usize,
    /// Largest relative rotation, degrees.
    pub largest_rotation_deg: f64,
    /// `sqrt(λ₂/λ₁)` of the scatter `Σ aaᵀ` of those pairs' rotation
    /// axes: 0 when all turn about one axis, 1 when about two (or three)
    /// evenly. Higher is better.
    pub axis_spread: f64,
    /// `sqrt(λ₃/λ₁)`: the third axis's share.
    pub third_axis: f64,
}

/// Below this [`Conditioning::axis_spread`] (relative rotations within
/// about 5° of one axis) [`solve_hand_eye`] refuses.
pub const MIN_AXIS_SPREAD: f64 = 0.087;

/// Score tool poses (in the base frame) for the hand-eye problem; a
/// command choosing joint poses keeps [`Conditioning::axis_spread`] high.
#[must_use]
pub fn conditioning(tool_in_base: &[Isometry3<f64>]) -> Conditioning {
    let mut scatter = Matrix3::zeros();
    let mut pairs = 0;
    let mut largest: f64 = 0.0;
    for (i, a) in tool_in_base.iter().enumerate() {
        for b in &tool_in_base[i + 1..] {
            let rel = a.rotation.inverse() * b.rotation;
            let Some((axis, angle)) = rel.axis_angle() else {
                continue;
            };
            largest = largest.max(angle);
            if angle > 2f64.to_radians() {
                scatter += axis.into_inner() * axis.into_inner().transpose();
                pairs += 1;
            }
        }
    }
    let mut l: Vec<f64> = scatter.symmetric_eigenvalues().iter().copied().collect();
    l.sort_by(|a, b| b.total_cmp(a));
    let ratio = |k: usize| {
        if l[0] > 0.0 {
            (l[k].max(0.0) / l[0]).sqrt()
        } else {
            0.0
        }
    };
    Conditioning {
        pairs,
        largest_rotation_deg: largest.to_degrees(),
        axis_spread: ratio(1),
        third_axis: ratio(2),
    }
}

/// Refuse samples whose relative rotations do not span two axes.
pub(crate) fn check_conditioning(
    links: &[Isometry3<f64>],
    what: &str,
) -> Result<Conditioning, CalibrationError> {
    let c = conditioning(links);
    if c.pairs == 0 || c.axis_spread < MIN_AXIS_SPREAD {
        return Err(CalibrationError::Degenerate(format!(
            "the {what}' relative rotations turn about one axis only (axis spread {:.3}, \
             at least {MIN_AXIS_SPREAD} needed; largest rotation {:.1}°): the translation \
             along that axis is not determined; add poses that rotate about another axis",
            c.axis_spread, c.largest_rotation_deg
        )));
    }
    Ok(c)
}

/// Shah's closed form of `AᵢX = ZBᵢ`: rotations from the singular vectors
/// of `K = Σ Rʙᵢ ⊗ Rᴀᵢ` (for which `K vec(Rx) = n vec(Rz)`), each scaled to
/// determinant +1 and made orthonormal; then translations by least squares
/// of `Rᴀᵢ tx − tz = Rz tʙᵢ − tᴀᵢ`. Returns `(X, Z)`.
///
/// # Errors
/// Fewer than 2 samples, or lengths differing; a degenerate solution.
pub fn shah(
    a: &[Isometry3<f64>],
    b: &[Isometry3<f64>],
) -> Result<(Isometry3<f64>, Isometry3<f64>), CalibrationError> {
    if a.len() != b.len() || a.len() < 2 {
        return Err(CalibrationError::TooFew(format!(
            "{} and {} poses; the closed form needs at least 2 pairs",
            a.len(),
            b.len()
        )));
    }
    let mut k = SMatrix::<f64, 9, 9>::zeros();
    for (ai, bi) in a.iter().zip(b) {
        let ra = ai.rotation.to_rotation_matrix().into_inner();
        let rb = bi.rotation.to_rotation_matrix().into_inner();
        k += rb.kronecker(&ra);
    }
    let svd = k.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(CalibrationError::Failed("no SVD of Shah's K".into()));
    };
    let first = svd
        .singular_values
        .iter()
        .enumerate()
        .max_by(|x, y| x.1.total_cmp(y.1))
        .map_or(0, |(i, _)| i);
    let vx = Matrix3::from_column_slice(v_t.row(first).transpose().as_slice());
    let vz = Matrix3::from_column_slice(u.column(first).as_slice());
    let rx = nearest_rotation(&vx)?;
    let rz = nearest_rotation(&vz)?;
    let n = a.len();
    let mut m = DMatrix::zeros(3 * n, 6);
    let mut rhs = DVector::zeros(3 * n);
    for (i, (ai, bi)) in a.iter().zip(b).enumerate() {
        let ra = ai.rotation.to_rotation_matrix().into_inner();
        m.view_mut((3 * i, 0), (3, 3)).copy_from(&ra);
        m.view_mut((3 * i, 3), (3, 3))
            .copy_from(&(-Matrix3::identity()));
        let r = rz * bi.translation.vector - ai.translation.vector;
        rhs.rows_mut(3 * i, 3).copy_from(&r);
    }
    let t = m
        .svd(true, true)
        .solve(&rhs, 1e-12)
        .map_err(|e| CalibrationError::Failed(format!("Shah's translation: {e}")))?;
    let pose = |r: Matrix3<f64>, t: Vector3<f64>| {
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    };
    Ok((
        pose(rx, Vector3::new(t[0], t[1], t[2])),
        pose(rz, Vector3::new(t[3], t[4], t[5])),
    ))
}

/// `m` scaled to determinant +1 (Shah's `sign(det) / |det|^⅓`) and made
/// orthonormal (the nearest rotation, by SVD).
fn nearest_rotation(m: &Matrix3<f64>) -> Result<Matrix3<f64>, CalibrationError> {
    let det = m.determinant();
    if !(det.is_finite() && det.abs() > 1e-12) {
        return Err(CalibrationError::Degenerate(
            "Shah's rotation is singular".into(),
        ));
    }
    let m = m * (det.signum() / det.abs().cbrt());
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(CalibrationError::Failed("no SVD of a rotation".into()));
    };
    let mut fix = Matrix3::identity();
    fix[(2, 2)] = (u * v_t).determinant().signum();
    Ok(u * fix * v_t)
}

/// The closed form in this crate's terms: `things_in_table[i] = Z ·
/// links_in_base[i] · X`; returns `(Z, X)` (base in table, thing in link).
///
/// # Errors
/// As [`shah`].
pub fn closed_form(
    things_in_table: &[Isometry3<f64>],
    links_in_base: &[Isometry3<f64>],
) -> Result<(Isometry3<f64>, Isometry3<f64>), CalibrationError> {
    let a: Vec<Isometry3<f64>> = things_in_table.iter().map(Isometry3::inverse).collect();
    let b: Vec<Isometry3<f64>> = links_in_base.iter().map(Isometry3::inverse).collect();
    let (x, z) = shah(&a, &b)?;
    Ok((x, z.inverse()))
}

/// A solved hand-eye calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEyeFit {
    /// The arm's base frame in the table frame (`Z`).
    pub base_in_table: Isometry3<f64>,
    /// The tool tag's frame in the tool frame (`X`).
    pub tag_in_tool: Isometry3<f64>,
    /// Shah's closed form `(Z, X)` before the refinement.
    pub closed_form: (Isometry3<f64>, Isometry3<f64>),
    /// RMS reprojection error of the used corners, pixels.
    pub rms_px: f64,
    /// Largest reprojection error of a used corner, pixels.
    pub max_px: f64,
    /// Corners used.
    pub corners_used: usize,
    /// Per sample, in input order.
    pub samples: Vec<SampleResidual>,
    /// Covariance of `(Z, X)`, 12×12, [`super::lm::oplus`]'s tangent
    /// space: `Z`'s `(tx, ty, tz, rx, ry, rz)` in the table frame, then
    /// `X`'s in the tool frame; m² and rad².
    pub covariance: DMatrix<f64>,
    /// σ of the base's position along the table's axes, m.
    pub sigma_base_translation_m: Vector3<f64>,
    /// σ of the base's rotation about the table's axes, degrees.
    pub sigma_base_rotation_deg: Vector3<f64>,
    /// σ of the tag's position along the tool's axes, m.
    pub sigma_tag_translation_m: Vector3<f64>,
    /// σ of the tag's rotation about the tool's axes, degrees.
    pub sigma_tag_rotation_deg: Vector3<f64>,
    /// Corners left out as outliers (`frame` is the sample index).
    pub dropped: Vec<DroppedCorner>,
    /// The samples' conditioning.
    pub conditioning: Conditioning,
}

/// Solve base and tool tag from samples of one arm seen by one calibrated
/// camera. `tag_id`, `tag_size`: the tool tag (black square edge, m);
/// samples whose corners are of another id are an error.
///
/// # Errors
/// Invalid input; fewer than 3 samples; relative rotations about one axis
/// only ([`CalibrationError::Degenerate`]); the solve failing.
pub fn solve_hand_eye(
    intrinsics: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    tag_id: u32,
    tag_size: f64,
    samples: &[HandEyeSample],
    options: &FitOptions,
) -> Result<HandEyeFit, CalibrationError> {
    intrinsics
        .validate()
        .map_err(|e| CalibrationError::Invalid(e.to_string()))?;
    check_pose("camera_in_table", camera_in_table)?;
    if !(tag_size.is_finite() && tag_size > 0.0) {
        return Err(CalibrationError::Invalid(format!("tag size {tag_size} m")));
    }
    if samples.len() < 3 {
        return Err(CalibrationError::TooFew(format!(
            "{} samples; the hand-eye problem needs at least 3 (two relative rotations)",
            samples.len()
        )));
    }
    for (i, s) in samples.iter().enumerate() {
        check_pose(&format!("sample {i}'s tool_in_base"), &s.tool_in_base)?;
        if s.frames.is_empty() {
            return Err(CalibrationError::TooFew(format!(
                "sample {i} has no frames"
            )));
        }
        if let Some(c) = s.frames.iter().find(|c| c.id != tag_id) {
            return Err(CalibrationError::Invalid(format!(
                "sample {i} shows tag {}, not the tool tag {tag_id}",
                c.id
            )));
        }
    }
    let links: Vec<Isometry3<f64>> = samples.iter().map(|s| s.tool_in_base).collect();
    let conditioning = check_conditioning(&links, "tool poses")?;
    // Per-sample PnP: both planar solutions, in the table frame.
    let mut solutions: Vec<(Solution, Option<Solution>)> = Vec::with_capacity(samples.len());
    for (i, s) in samples.iter().enumerate() {
        let sol = tag_in_camera(intrinsics, &s.frames, tag_size)
            .map_err(|e| CalibrationError::Failed(format!("sample {i}: {e}")))?;
        solutions.push((sol.best, sol.second));
    }
    let in_table = |s: &Solution| camera_in_table * s.pose;
    let mut tags: Vec<Isometry3<f64>> = solutions.iter().map(|(b, _)| in_table(b)).collect();
    let (mut z, mut x) = closed_form(&tags, &links)?;
    // Resolve each sample's planar ambiguity towards the prediction.
    for _ in 0..2 {
        let mut changed = false;
        for (i, (best, second)) in solutions.iter().enumerate() {
            let predicted = z * links[i] * x;
            let pick = match second {
                Some(s)
                    if in_table(s).rotation.angle_to(&predicted.rotation)
                        < in_table(best).rotation.angle_to(&predicted.rotation) =>
                {
                    in_table(s)
                }
                _ => in_table(best),
            };
            if pick != tags[i] {
                tags[i] = pick;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        (z, x) = closed_form(&tags, &links)?;
    }
    let closed = (z, x);
    let observations: Vec<Observation> = samples
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            s.frames.iter().flat_map(move |c| {
                crate::pose::tag_corners(tag_size)
                    .into_iter()
                    .zip(c.corners_px)
                    .enumerate()
                    .map(move |(k, (p, px))| Observation {
                        frame: i,
                        id: tag_id,
                        corner: k,
                        point: p,
                        pixel: nalgebra::Vector2::new(px[0], px[1]),
                    })
            })
        })
        .collect();
    let table_in_camera = camera_in_table.inverse();
    let fit = fit_corners(
        &[z, x],
        observations.len(),
        |p, r| {
            super::reprojection(
                intrinsics,
                &observations,
                |o| table_in_camera * p[0] * links[o.frame] * p[1],
                r,
            )
        },
        &options.robust,
        &options.lm,
    )?;
    let (z, x) = (fit.fit.poses[0], fit.fit.poses[1]);
    let s = summarise(&observations, &fit);
    let per_sample = (0..samples.len())
        .map(|i| {
            let e: Vec<f64> = observations
                .iter()
                .zip(&fit.errors_px)
                .filter_map(|(o, e)| (o.frame == i).then_some(*e))
                .collect();
            let predicted = z * links[i] * x;
            let (dt, dr) = super::pose_difference(&tags[i], &predicted);
            SampleResidual {
                rms_px: (e.iter().map(|v| v * v).sum::<f64>() / e.len().max(1) as f64).sqrt(),
                position_mm: dt * 1e3,
                angle_deg: dr.to_degrees(),
            }
        })
        .collect();
    let (sigma_base_translation_m, sigma_base_rotation_deg) = sigmas(&fit.covariance, 0);
    let (sigma_tag_translation_m, sigma_tag_rotation_deg) = sigmas(&fit.covariance, 6);
    Ok(HandEyeFit {
        base_in_table: z,
        tag_in_tool: x,
        closed_form: closed,
        rms_px: s.rms_px,
        max_px: s.max_px,
        corners_used: fit.used.iter().filter(|u| **u).count(),
        samples: per_sample,
        covariance: fit.covariance,
        sigma_base_translation_m,
        sigma_base_rotation_deg,
        sigma_tag_translation_m,
        sigma_tag_rotation_deg,
        dropped: s.dropped,
        conditioning,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A cell: a camera 1.3 m up looking down at an arm whose base is at
    /// `base`, a 6 cm tag on its tool; `n` random tool poses facing the
    /// camera, turning about all three axes (or only about the base's
    /// vertical with `vertical_only`).
    pub(crate) struct Cell {
        pub intrinsics: Intrinsics,
        pub camera_in_table: Isometry3<f64>,
        pub base_in_table: Isometry3<f64>,
        pub tag_in_tool: Isometry3<f64>,
        pub tool_in_base: Vec<Isometry3<f64>>,
        pub size: f64,
    }

    pub(crate) fn cell(n: usize, vertical_only: bool, seed: u64) -> Cell {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let camera_in_table = Isometry3::from_parts(
            Translation3::new(0.0, -0.5, 1.3),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.35, 0.0, 0.0),
        );
        let base_in_table = Isometry3::from_parts(
            Translation3::new(-0.25, 0.1, 0.02),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.6),
        );
        // The tag on the tool's flange, 6 cm out along the tool's z, facing
        // along it.
        let tag_in_tool = Isometry3::from_parts(
            Translation3::new(0.01, -0.02, 0.06),
            UnitQuaternion::from_euler_angles(0.05, 0.03, 0.4),
        );
        let table_in_base = base_in_table.inverse();
        let mut tool_in_base = Vec::new();
        while tool_in_base.len() < n {
            let at = nalgebra::Point3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.25..0.05),
                rng.random_range(0.25..0.45),
            );
            // The tag faces up (towards the camera) tilted by 11-46°
            // about a random horizontal axis, turned about the vertical.
            let (tilt, dir, yaw) = if vertical_only {
                (0.0, 0.0, rng.random_range(-1.5..1.5))
            } else {
                (
                    rng.random_range(0.2..0.8),
                    rng.random_range(0.0..std::f64::consts::TAU),
                    rng.random_range(-1.5..1.5),
                )
            };
            let axis = nalgebra::Unit::new_normalize(Vector3::new(dir.cos(), dir.sin(), 0.0));
            let tag_in_table = Isometry3::from_parts(
                Translation3::from(at.coords),
                UnitQuaternion::from_axis_angle(&axis, tilt)
                    * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            );
            let tool = table_in_base * tag_in_table * tag_in_tool.inverse();
            let tool = if vertical_only {
                // Keep the tool's own attitude fixed but for the yaw: the
                // relative rotations are then about the vertical only.
                let flat = base_in_table.rotation.inverse()
                    * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
                Isometry3::from_parts(tool.translation, flat)
            } else {
                tool
            };
            tool_in_base.push(tool);
        }
        Cell {
            intrinsics: Intrinsics::ideal(1280, 720, 60.0),
            camera_in_table,
            base_in_table,
            tag_in_tool,
            tool_in_base,
            size: 0.06,
        }
    }

    pub(crate) fn samples(c: &Cell, frames: usize, sigma: f64, seed: u64) -> Vec<HandEyeSample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).expect("sigma");
        let table_in_camera = c.camera_in_table.inverse();
        c.tool_in_base
            .iter()
            .map(|b| {
                let tag_in_camera = table_in_camera * c.base_in_table * b * c.tag_in_tool;
                HandEyeSample {
                    tool_in_base: *b,
                    frames: (0..frames)
                        .map(|_| TagCorners {
                            id: 9,
                            corners_px: crate::pose::tag_corners(c.size).map(|p| {
                                let uv = c.intrinsics.project(&(tag_in_camera * p)).expect("front");
                                [uv.x + noise.sample(&mut rng), uv.y + noise.sample(&mut rng)]
                            }),
                        })
                        .collect(),
                }
            })
            .collect()
    }

    #[test]
    fn the_covariance_of_base_and_tag_is_honest_over_seeds() {
        // Mean over seeds of eᵀ Σ⁻¹ e per 3-D block (base position, base
        // rotation, tag position, tag rotation): χ² with 3 degrees of
        // freedom, mean 3 (30 seeds: 3 ± 0.45 at one standard deviation).
        let mut sums = [0.0f64; 4];
        let n = 30;
        for seed in 0..n {
            let c = cell(40, false, 100 + seed);
            let s = samples(&c, 1, 0.3, 500 + seed);
            let fit = solve_hand_eye(
                &c.intrinsics,
                &c.camera_in_table,
                9,
                c.size,
                &s,
                &FitOptions::default(),
            )
            .expect("fit");
            let dz = fit.base_in_table.translation.vector - c.base_in_table.translation.vector;
            let rz =
                (fit.base_in_table.rotation * c.base_in_table.rotation.inverse()).scaled_axis();
            let dx = fit.tag_in_tool.translation.vector - c.tag_in_tool.translation.vector;
            let rx = (fit.tag_in_tool.rotation * c.tag_in_tool.rotation.inverse()).scaled_axis();
            for (k, e) in [dz, rz, dx, rx].iter().enumerate() {
                let cov = fit.covariance.view((3 * k, 3 * k), (3, 3)).into_owned();
                let chi = e.transpose() * cov.try_inverse().expect("inv") * e;
                sums[k] += chi[0] / n as f64;
            }
        }
        assert!(sums.iter().all(|m| (1.8..4.5).contains(m)), "{sums:?}");
    }

    #[test]
    fn shah_recovers_exact_poses() {
        let c = cell(6, false, 1);
        let tags: Vec<Isometry3<f64>> = c
            .tool_in_base
            .iter()
            .map(|b| c.base_in_table * b * c.tag_in_tool)
            .collect();
        let (z, x) = closed_form(&tags, &c.tool_in_base).expect("closed form");
        let (dz, rz) = super::super::pose_difference(&z, &c.base_in_table);
        let (dx, rx) = super::super::pose_difference(&x, &c.tag_in_tool);
        assert!(
            dz < 1e-9 && rz < 1e-9 && dx < 1e-9 && rx < 1e-9,
            "{dz} {rz} {dx} {rx}"
        );
    }

    #[test]
    fn base_and_tag_are_found_from_noisy_corners() {
        let mut worst = [0.0f64; 4];
        const N: usize = 40;
        for seed in 0..5 {
            let c = cell(N, false, 10 + seed);
            let s = samples(&c, 3, 0.3, seed);
            let fit = solve_hand_eye(
                &c.intrinsics,
                &c.camera_in_table,
                9,
                c.size,
                &s,
                &FitOptions::default(),
            )
            .expect("hand-eye");
            let (dz, rz) = super::super::pose_difference(&fit.base_in_table, &c.base_in_table);
            let (dx, rx) = super::super::pose_difference(&fit.tag_in_tool, &c.tag_in_tool);
            for (w, v) in worst
                .iter_mut()
                .zip([dz, rz.to_degrees(), dx, rx.to_degrees()])
            {
                *w = w.max(v);
            }
            assert!(fit.rms_px < 0.5 && fit.samples.len() == N);
            assert!(fit.conditioning.axis_spread > 0.3);
            assert!(fit.sigma_base_translation_m.norm() < 0.002);
        }
        println!(
            "hand-eye, 5 seeds, 40 poses × 3 frames, 0.3 px: worst base {:.3} mm {:.4}°, tag {:.3} mm {:.4}°",
            worst[0] * 1e3,
            worst[1],
            worst[2] * 1e3,
            worst[3]
        );
        assert!(
            worst[0] < 0.001 && worst[1] < 0.1 && worst[2] < 0.001 && worst[3] < 0.1,
            "base {} m {}°, tag {} m {}°",
            worst[0],
            worst[1],
            worst[2],
            worst[3]
        );
    }

    #[test]
    fn rotations_about_the_vertical_only_are_refused() {
        let c = cell(12, true, 3);
        let s = samples(&c, 1, 0.3, 0);
        let e = solve_hand_eye(
            &c.intrinsics,
            &c.camera_in_table,
            9,
            c.size,
            &s,
            &FitOptions::default(),
        )
        .expect_err("degenerate");
        assert!(matches!(e, CalibrationError::Degenerate(_)), "{e}");
        assert!(e.to_string().contains("one axis"), "{e}");
        assert!(conditioning(&c.tool_in_base).axis_spread < 0.01);
        let good = cell(12, false, 3);
        assert!(conditioning(&good.tool_in_base).axis_spread > 0.3);
        // Too few samples and a wrong tag id are refused too.
        let e = solve_hand_eye(
            &c.intrinsics,
            &c.camera_in_table,
            9,
            c.size,
            &s[..2],
            &FitOptions::default(),
        );
        assert!(matches!(e, Err(CalibrationError::TooFew(_))));
        let e = solve_hand_eye(
            &c.intrinsics,
            &c.camera_in_table,
            8,
            c.size,
            &s,
            &FitOptions::default(),
        );
        assert!(matches!(e, Err(CalibrationError::Invalid(_))));
    }
}
