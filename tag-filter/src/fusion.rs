//! From tag detections to component poses: camera extrinsics, tag-to-
//! component offsets, rejection of inconsistent tags, and fusion of a
//! component's tags (mean position, Markley's quaternion average).

use nalgebra::{
    Isometry3, Matrix4, SymmetricEigen, Translation3, UnitQuaternion, Vector3, Vector4,
};

/// Markley's average of unit quaternions (F. L. Markley et al., "Averaging
/// Quaternions", J. Guidance, Control, and Dynamics 30(4), 2007): the
/// eigenvector of `Σ w_i q_i q_iᵀ` with the largest eigenvalue. Insensitive
/// to the sign ambiguity `q ≡ −q`. `None` for no input.
#[must_use]
pub fn average_rotation(rotations: &[(UnitQuaternion<f64>, f64)]) -> Option<UnitQuaternion<f64>> {
    if rotations.is_empty() {
        return None;
    }
    let mut m = Matrix4::zeros();
    for (q, w) in rotations {
        let v = Vector4::new(q.w, q.i, q.j, q.k);
        m += v * v.transpose() * *w;
    }
    let eig = SymmetricEigen::new(m);
    let (best, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(best);
    let q = nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]);
    (q.norm() > 1e-9).then(|| UnitQuaternion::from_quaternion(q))
}

/// One tag's estimate of its component's pose in the table frame:
/// `camera_in_table · tag_in_camera · tag_in_component⁻¹`.
#[must_use]
pub fn component_from_tag(
    camera_in_table: &Isometry3<f64>,
    tag_in_camera: &Isometry3<f64>,
    tag_in_component: &Isometry3<f64>,
) -> Isometry3<f64> {
    camera_in_table * tag_in_camera * tag_in_component.inverse()
}

/// Thresholds for rejecting inconsistent tags of one component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Consistency {
    /// Largest distance of a tag's estimate from the consensus, m.
    pub max_position_error: f64,
    /// Largest angle of a tag's estimate from the consensus, rad.
    pub max_angle_error: f64,
}

/// Fuse several estimates of one component's pose. The consensus is the
/// estimate with the most others within the thresholds (ties: the first);
/// estimates outside the thresholds of it are rejected; the rest are
/// averaged, weighted. Returns the fused pose and how many were used.
#[must_use]
pub fn fuse(
    estimates: &[(Isometry3<f64>, f64)],
    limits: &Consistency,
) -> Option<(Isometry3<f64>, usize)> {
    let agrees = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
        (a.translation.vector - b.translation.vector).norm() <= limits.max_position_error
            && a.rotation.angle_to(&b.rotation) <= limits.max_angle_error
    };
    let (anchor, _) = estimates
        .iter()
        .enumerate()
        .map(|(i, (a, _))| (i, estimates.iter().filter(|(b, _)| agrees(a, b)).count()))
        .fold(None::<(usize, usize)>, |best, (i, n)| match best {
            Some((_, bn)) if bn >= n => best,
            _ => Some((i, n)),
        })?;
    let anchor_pose = estimates[anchor].0;
    let kept: Vec<&(Isometry3<f64>, f64)> = estimates
        .iter()
        .filter(|(p, _)| agrees(&anchor_pose, p))
        .collect();
    let total: f64 = kept.iter().map(|(_, w)| *w).sum();
    if total.is_nan() || total <= 0.0 {
        return None;
    }
    let position: Vector3<f64> = kept
        .iter()
        .map(|(p, w)| p.translation.vector * *w)
        .sum::<Vector3<f64>>()
        / total;
    let rotations: Vec<(UnitQuaternion<f64>, f64)> =
        kept.iter().map(|(p, w)| (p.rotation, *w)).collect();
    let rotation = average_rotation(&rotations)?;
    Some((
        Isometry3::from_parts(Translation3::from(position), rotation),
        kept.len(),
    ))
}

/// How well one estimate fits its image: what the filter judges it by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// RMS reprojection error of the pose, pixels (0: not known).
    pub reprojection_px: f64,
    /// [`crate::pose::Solutions::ambiguity`] of the pose (0: not known).
    pub ambiguity: f64,
    /// Whether the pose rests on which planar solution was taken: a tag
    /// pose as a detector reports it, or a bundle solved without the table
    /// prior whose choice only the fit made ([`crate::pose::Chosen::FitAmbiguous`]).
    /// With the table prior roll and pitch are the table's, and the
    /// ambiguity (which of two tilts) does not reach the pose.
    pub ambiguity_counts: bool,
}

/// When an estimate is refused, and how its weight falls with its fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitLimits {
    /// Refused beyond this RMS reprojection error, pixels.
    pub max_reprojection_px: f64,
    /// Refused at or beyond this ambiguity (when it counts).
    pub max_ambiguity: f64,
    /// The reprojection error at which the weight is halved, pixels.
    pub scale_px: f64,
}

impl Default for FitLimits {
    /// 3 px, 0.8 and 1 px: rendered tags fit to 0.03-0.3 px and a
    /// calibrated real camera to a few tenths; a tag moved on its part, a
    /// wrong lens model or a mis-detection fit by pixels.
    fn default() -> Self {
        Self {
            max_reprojection_px: 3.0,
            max_ambiguity: 0.8,
            scale_px: 1.0,
        }
    }
}

/// What the filter does with an estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Used, with this weight ∈ (0, 1] ([`judge`]).
    Use(f64),
    /// Refused: it fits its corners worse than [`FitLimits::max_reprojection_px`].
    PoorFit,
    /// Refused: its two planar solutions fit about equally well and nothing
    /// else chose between them.
    Ambiguous,
}

/// Judge an estimate by its fit: refused when it fits poorly, or when it is
/// ambiguous and that counts; else weighted
/// `1 / (1 + (px / scale)²) · (1 − ambiguity)` (the second factor when the
/// ambiguity counts), at least 0.01.
#[must_use]
pub fn judge(fit: &Fit, limits: &FitLimits) -> Verdict {
    let px = fit.reprojection_px;
    if px.is_nan() || px > limits.max_reprojection_px {
        return Verdict::PoorFit;
    }
    if fit.ambiguity_counts && fit.ambiguity >= limits.max_ambiguity {
        return Verdict::Ambiguous;
    }
    let scale = limits.scale_px.max(1e-9);
    let mut weight = 1.0 / (1.0 + (px / scale).powi(2));
    if fit.ambiguity_counts {
        weight *= 1.0 - fit.ambiguity.clamp(0.0, 1.0);
    }
    Verdict::Use(weight.clamp(0.01, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::table_pose;

    #[test]
    fn markley_average_handles_sign_flips_and_weights() {
        let a = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2);
        let b = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4);
        let b_flipped = UnitQuaternion::new_unchecked(-b.into_inner());
        let avg = average_rotation(&[(a, 1.0), (b_flipped, 1.0)]).expect("average");
        assert!((avg.euler_angles().2 - 0.3).abs() < 1e-6);
        let weighted = average_rotation(&[(a, 3.0), (b, 1.0)]).expect("average");
        assert!(weighted.euler_angles().2 < 0.3);
        assert!(average_rotation(&[]).is_none());
    }

    #[test]
    fn an_inconsistent_tag_is_rejected() {
        let limits = Consistency {
            max_position_error: 0.02,
            max_angle_error: 0.1,
        };
        let good = [
            (table_pose(0.100, 0.2, 0.02, 0.50), 1.0),
            (table_pose(0.104, 0.2, 0.02, 0.52), 1.0),
            (table_pose(0.098, 0.2, 0.02, 0.49), 1.0),
        ];
        let mut all = good.to_vec();
        all.push((table_pose(0.4, 0.2, 0.02, 0.5), 1.0));
        let (pose, used) = fuse(&all, &limits).expect("fused");
        assert_eq!(used, 3);
        assert!((pose.translation.vector.x - 0.1007).abs() < 1e-3);
    }

    #[test]
    fn poor_fits_and_ambiguous_poses_are_refused_and_the_rest_weighted() {
        let limits = FitLimits::default();
        let fit = |px, ambiguity, counts| Fit {
            reprojection_px: px,
            ambiguity,
            ambiguity_counts: counts,
        };
        assert_eq!(judge(&fit(0.0, 0.0, true), &limits), Verdict::Use(1.0));
        assert_eq!(judge(&fit(1.0, 0.0, true), &limits), Verdict::Use(0.5));
        assert_eq!(judge(&fit(3.5, 0.0, true), &limits), Verdict::PoorFit);
        assert_eq!(judge(&fit(f64::NAN, 0.0, true), &limits), Verdict::PoorFit);
        assert_eq!(judge(&fit(0.0, 0.9, true), &limits), Verdict::Ambiguous);
        // With the table prior the ambiguity does not reach the pose.
        assert_eq!(judge(&fit(0.0, 0.9, false), &limits), Verdict::Use(1.0));
        let Verdict::Use(w) = judge(&fit(1.0, 0.5, true), &limits) else {
            panic!("used");
        };
        assert!((w - 0.25).abs() < 1e-12);
    }

    /// Corners of a 2 cm tag, 1 m in front of a camera with f = 600 px (12
    /// px across), turned `tilt` about x, the first moved by `noise` px
    /// along both axes (what no pose explains).
    fn tiny_tag(tilt: f64, noise: f64) -> crate::pose::Solutions {
        use crate::pose::{solve, tag_corners, Correspondence};
        let pose = Isometry3::from_parts(
            Translation3::new(0.05, -0.03, 1.0),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + tilt, 0.0, 0.3),
        );
        let f = 600.0;
        let signs = [[1.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]];
        let points: Vec<Correspondence> = tag_corners(0.02)
            .iter()
            .zip(signs)
            .map(|(c, [su, sv])| {
                let p = pose * c;
                Correspondence {
                    object: *c,
                    image: nalgebra::Vector2::new(
                        p.x / p.z + su * noise / f,
                        p.y / p.z + sv * noise / f,
                    ),
                }
            })
            .collect();
        solve(&points, &[]).expect("solved")
    }

    #[test]
    fn a_tiny_tag_facing_the_camera_is_flagged_ambiguous_and_a_tilted_one_is_not() {
        let limits = FitLimits::default();
        let facing = tiny_tag(0.0, 0.3);
        assert!(facing.second.is_some());
        let a = facing.ambiguity();
        assert!(a >= limits.max_ambiguity, "ambiguity {a}");
        let as_reported = Fit {
            reprojection_px: 0.2,
            ambiguity: a,
            ambiguity_counts: true,
        };
        assert_eq!(judge(&as_reported, &limits), Verdict::Ambiguous);
        // Tilted 50°, the same noise: the fit decides, and the pose is used.
        let tilted = tiny_tag(50f64.to_radians(), 0.3).ambiguity();
        assert!(tilted < limits.max_ambiguity / 2.0, "ambiguity {tilted}");
        let reported = Fit {
            ambiguity: tilted,
            ..as_reported
        };
        assert!(matches!(judge(&reported, &limits), Verdict::Use(_)));
    }

    #[test]
    fn component_pose_follows_from_extrinsics_and_offsets() {
        let camera = table_pose(0.0, 0.0, 1.5, 0.0)
            * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        let component = table_pose(0.3, -0.1, 0.021, 0.7);
        let tag_in_component = table_pose(0.1, 0.0, 0.021, 0.0);
        let tag_in_camera = camera.inverse() * component * tag_in_component;
        let back = component_from_tag(&camera, &tag_in_camera, &tag_in_component);
        assert!((back.translation.vector - component.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&component.rotation) < 1e-12);
    }
}
