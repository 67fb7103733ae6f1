//! A small dense Levenberg–Marquardt over a list of poses, and the robust
//! corner fit the calibrations share.
//!
//! Each pose has 6 tangent coordinates `(δt, δω)` ([`oplus`]): the
//! translation moved by `δt` and the rotation turned by `exp([δω]×)`, both
//! in the frame the pose maps into (for `camera_in_table`, the table's), so
//! a covariance's blocks are directly the position's (m²) and the
//! orientation's about that frame's axes (rad²). The Jacobian is by central
//! differences (the problems here have at most a few dozen parameters and
//! a few thousand residuals); steps solve `(JᵀJ + λ diag JᵀJ) δ = −Jᵀr`
//! (Marquardt's scaling). `crate::pose`'s Gauss–Newton polish is fixed-size
//! and private to one pose; this one takes any number of poses and gives
//! the normal matrix for the covariance.

use nalgebra::{DMatrix, DVector, Isometry3, Translation3, UnitQuaternion, Vector3};

use super::{CalibrationError, Robust};

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    /// Most iterations.
    pub max_iterations: usize,
    /// Stop when a step lowers the cost by less than this fraction.
    pub tolerance: f64,
    /// Central-difference step, m and rad.
    pub step: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            tolerance: 1e-12,
            step: 1e-6,
        }
    }
}

/// A solved least-squares problem.
#[derive(Debug, Clone, PartialEq)]
pub struct LmFit {
    /// The poses at the minimum.
    pub poses: Vec<Isometry3<f64>>,
    /// The residuals there.
    pub residuals: Vec<f64>,
    /// Their sum of squares.
    pub cost: f64,
    /// `JᵀJ` there (6 columns per pose, [`oplus`]'s order).
    pub normal: DMatrix<f64>,
    /// Iterations taken.
    pub iterations: usize,
}

/// `pose ⊕ δ`: translation `t + δ[0..3]`, rotation `exp([δ[3..6]]×) · R`.
#[must_use]
pub fn oplus(pose: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + Vector3::new(d[0], d[1], d[2])),
        UnitQuaternion::from_scaled_axis(Vector3::new(d[3], d[4], d[5])) * pose.rotation,
    )
}

fn step_all(poses: &[Isometry3<f64>], d: &[f64]) -> Vec<Isometry3<f64>> {
    poses
        .iter()
        .enumerate()
        .map(|(k, p)| oplus(p, &d[6 * k..6 * k + 6]))
        .collect()
}

fn jacobian(
    poses: &[Isometry3<f64>],
    r0: &[f64],
    residuals: &impl Fn(&[Isometry3<f64>], &mut Vec<f64>) -> bool,
    h: f64,
) -> Result<DMatrix<f64>, CalibrationError> {
    let n = 6 * poses.len();
    let m = r0.len();
    let mut j = DMatrix::zeros(m, n);
    let (mut plus, mut minus) = (Vec::new(), Vec::new());
    for c in 0..n {
        let mut d = vec![0.0; n];
        d[c] = h;
        let ok_plus = residuals(&step_all(poses, &d), &mut plus) && plus.len() == m;
        d[c] = -h;
        let ok_minus = residuals(&step_all(poses, &d), &mut minus) && minus.len() == m;
        for i in 0..m {
            j[(i, c)] = match (ok_plus, ok_minus) {
                (true, true) => (plus[i] - minus[i]) / (2.0 * h),
                (true, false) => (plus[i] - r0[i]) / h,
                (false, true) => (r0[i] - minus[i]) / h,
                (false, false) => {
                    return Err(CalibrationError::Failed(
                        "a point crosses behind the camera at the solution".into(),
                    ))
                }
            };
        }
    }
    Ok(j)
}

/// Minimise `Σ r²` over `poses` from `start`. `residuals` fills its buffer
/// (always the same length) and returns false where the poses are invalid
/// (a point behind the camera).
///
/// # Errors
/// The start is invalid, or there are fewer residuals than parameters.
pub fn levenberg_marquardt(
    start: &[Isometry3<f64>],
    residuals: impl Fn(&[Isometry3<f64>], &mut Vec<f64>) -> bool,
    options: &LmOptions,
) -> Result<LmFit, CalibrationError> {
    let n = 6 * start.len();
    let mut poses = start.to_vec();
    let mut r = Vec::new();
    if !residuals(&poses, &mut r) || r.iter().any(|v| !v.is_finite()) {
        return Err(CalibrationError::Failed(
            "the starting poses put a point behind the camera".into(),
        ));
    }
    if r.len() < n {
        return Err(CalibrationError::TooFew(format!(
            "{} residuals for {n} unknowns",
            r.len()
        )));
    }
    let sq = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut cost = sq(&r);
    let mut lambda = 1e-3;
    let mut trial = Vec::new();
    let mut iterations = 0;
    while iterations < options.max_iterations && cost > 0.0 {
        iterations += 1;
        let j = jacobian(&poses, &r, &residuals, options.step)?;
        let a = j.transpose() * &j;
        let g = j.transpose() * DVector::from_column_slice(&r);
        let scale = a.diagonal().max().max(1e-300);
        let mut accepted = false;
        while lambda < 1e12 {
            let mut damped = a.clone();
            for k in 0..n {
                damped[(k, k)] += lambda * a[(k, k)].max(1e-9 * scale);
            }
            let Some(chol) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let d = -chol.solve(&g);
            let next = step_all(&poses, d.as_slice());
            if residuals(&next, &mut trial) && trial.iter().all(|v| v.is_finite()) {
                let c = sq(&trial);
                if c < cost {
                    let converged = cost - c <= options.tolerance * cost;
                    poses = next;
                    std::mem::swap(&mut r, &mut trial);
                    cost = c;
                    lambda = (lambda / 3.0).max(1e-12);
                    accepted = true;
                    if converged {
                        lambda = f64::INFINITY;
                    }
                    break;
                }
            }
            lambda *= 4.0;
        }
        if !accepted || lambda.is_infinite() {
            break;
        }
    }
    let j = jacobian(&poses, &r, &residuals, options.step)?;
    Ok(LmFit {
        normal: j.transpose() * &j,
        poses,
        residuals: r,
        cost,
        iterations,
    })
}

/// The covariance `(JᵀJ)⁻¹ σ²`, `σ² = cost / (m − n)`, of a fit with `m`
/// residuals; `None` when `JᵀJ` is singular (an eigenvalue under 1e-12 of
/// the largest: an unobservable direction).
#[must_use]
pub fn covariance(fit: &LmFit) -> Option<DMatrix<f64>> {
    let n = fit.normal.nrows();
    let m = fit.residuals.len();
    let sigma2 = if m > n {
        fit.cost / (m - n) as f64
    } else {
        0.0
    };
    let eig = fit.normal.clone().symmetric_eigen();
    let max = eig.eigenvalues.max();
    if max.is_nan() || max <= 0.0 || eig.eigenvalues.min() <= 1e-12 * max {
        return None;
    }
    let inv = DMatrix::from_diagonal(&eig.eigenvalues.map(|l| sigma2 / l));
    Some(&eig.eigenvectors * inv * eig.eigenvectors.transpose())
}

/// A robust fit of poses to corners.
#[derive(Debug, Clone, PartialEq)]
pub struct CornerFit {
    /// The final least-squares fit (its residuals are the used corners').
    pub fit: LmFit,
    /// Each corner's reprojection error at the solution, pixels (used or
    /// not).
    pub errors_px: Vec<f64>,
    /// Whether each corner was used.
    pub used: Vec<bool>,
    /// The covariance of the poses ([`covariance`]).
    pub covariance: DMatrix<f64>,
}

/// Fit `start` to `corners` corners whose residuals (2 per corner, pixels)
/// `residuals` gives, dropping outliers as [`Robust`] says.
///
/// # Errors
/// As [`levenberg_marquardt`]; too few corners left; a singular normal
/// matrix ([`CalibrationError::Degenerate`]).
pub fn fit_corners(
    start: &[Isometry3<f64>],
    corners: usize,
    residuals: impl Fn(&[Isometry3<f64>], &mut Vec<f64>) -> bool,
    robust: &Robust,
    options: &LmOptions,
) -> Result<CornerFit, CalibrationError> {
    let mut used = vec![true; corners];
    let mut poses = start.to_vec();
    let mut all = Vec::new();
    let mut round = 0;
    loop {
        let mask = used.clone();
        let masked = |p: &[Isometry3<f64>], r: &mut Vec<f64>| {
            let mut full = Vec::with_capacity(2 * corners);
            if !residuals(p, &mut full) || full.len() != 2 * corners {
                return false;
            }
            r.clear();
            for (k, u) in mask.iter().enumerate() {
                if *u {
                    r.extend_from_slice(&full[2 * k..2 * k + 2]);
                }
            }
            true
        };
        let fit = levenberg_marquardt(&poses, masked, options)?;
        poses.clone_from(&fit.poses);
        if !residuals(&poses, &mut all) || all.len() != 2 * corners {
            return Err(CalibrationError::Failed(
                "a corner behind the camera at the solution".into(),
            ));
        }
        let errors: Vec<f64> = all.chunks(2).map(|c| c[0].hypot(c[1])).collect();
        let mut e: Vec<f64> = errors
            .iter()
            .zip(&used)
            .filter_map(|(e, u)| u.then_some(*e))
            .collect();
        let median = median_of(&mut e);
        let mut dev: Vec<f64> = e.iter().map(|x| (x - median).abs()).collect();
        let mad = median_of(&mut dev);
        let limit = robust.floor_px.max(median + robust.k * 1.4826 * mad);
        let next: Vec<bool> = errors.iter().map(|e| *e <= limit).collect();
        if next == used || round == robust.max_rounds {
            let covariance = covariance(&fit).ok_or_else(|| {
                CalibrationError::Degenerate(
                    "the normal matrix is singular: the observations do not determine every unknown"
                        .into(),
                )
            })?;
            return Ok(CornerFit {
                fit,
                errors_px: errors,
                used,
                covariance,
            });
        }
        let left = next.iter().filter(|u| **u).count();
        if 2 * left < 6 * start.len() + 2 {
            return Err(CalibrationError::TooFew(format!(
                "{left} of {corners} corners left after dropping outliers (beyond {limit:.2} px)"
            )));
        }
        used = next;
        round += 1;
    }
}

/// The median of `v` (reordered), 0 for none.
fn median_of(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_poses_are_found_from_points_and_a_singular_problem_says_so() {
        // Residuals: each pose's images of three points minus targets.
        let truth = [
            Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.2, 0.1, -0.3)),
            Isometry3::new(Vector3::new(-0.5, 0.0, 1.0), Vector3::new(-0.1, 0.4, 0.2)),
        ];
        let pts = [
            nalgebra::Point3::new(1.0, 0.0, 0.0),
            nalgebra::Point3::new(0.0, 1.0, 0.0),
            nalgebra::Point3::new(0.0, 0.0, 1.0),
        ];
        let f = |p: &[Isometry3<f64>], r: &mut Vec<f64>| {
            r.clear();
            for (pose, t) in p.iter().zip(&truth) {
                for q in &pts {
                    r.extend((pose * q - t * q).iter());
                }
            }
            true
        };
        let start = [
            truth[0] * Isometry3::rotation(Vector3::new(0.3, 0.0, 0.1)),
            Isometry3::identity(),
        ];
        let fit = levenberg_marquardt(&start, f, &LmOptions::default()).expect("fit");
        for (p, t) in fit.poses.iter().zip(&truth) {
            let (dt, dr) = super::super::pose_difference(p, t);
            assert!(dt < 1e-9 && dr < 1e-9, "{dt} {dr}");
        }
        // One point per pose leaves its rotation free.
        let g = |p: &[Isometry3<f64>], r: &mut Vec<f64>| {
            r.clear();
            for (pose, t) in p.iter().zip(&truth) {
                r.extend((pose * pts[0] - t * pts[0]).iter());
                r.extend((pose * pts[0] - t * pts[0]).iter());
            }
            true
        };
        let fit = levenberg_marquardt(&start, g, &LmOptions::default()).expect("fit");
        assert!(covariance(&fit).is_none());
    }
}
