//! Several calibrated cameras compared on the tags they see in common.
//!
//! For each tag seen by two or more cameras, its pose in the table as each
//! sees it, `camera_in_table · tag_in_camera`; pairwise distances and
//! angles between them; and per camera, its disagreement with the
//! consensus of the others (the mean of their poses of the tag), median
//! and max over the tags, the position measured across the camera's line
//! of sight to the tag (its distance along it, from the tag's apparent size,
//! is a single small tag's least certain coordinate). A camera is named as the one that disagrees when
//! its median exceeds a threshold and the others agree once it is left
//! out; with only two cameras (or several off) nothing can say which, and
//! the verdict says so.

use std::collections::{BTreeMap, HashMap, HashSet};

use nalgebra::Isometry3;

use super::{check_pose, tag_in_camera, CalibrationError, TagCorners};
use crate::camera::Intrinsics;

/// What one camera sees: where it is and the tags' poses in it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraView {
    /// The camera's name.
    pub name: String,
    /// Its calibrated pose in the table frame.
    pub camera_in_table: Isometry3<f64>,
    /// Tags seen: id and the tag's frame in the camera frame.
    pub tags_in_camera: Vec<(u32, Isometry3<f64>)>,
}

impl CameraView {
    /// A view from a frame's corners, each tag's pose by PnP (the better
    /// planar solution, [`super::tag_in_camera`]); tags without a size in
    /// `sizes` (black square edge, m, by id) are skipped.
    ///
    /// # Errors
    /// Non-finite corners; a tag whose corners give no pose.
    pub fn from_corners(
        name: &str,
        intrinsics: &Intrinsics,
        camera_in_table: Isometry3<f64>,
        corners: &[TagCorners],
        sizes: &HashMap<u32, f64>,
    ) -> Result<Self, CalibrationError> {
        Self::from_frames(
            name,
            intrinsics,
            camera_in_table,
            std::slice::from_ref(&corners.to_vec()),
            sizes,
        )
    }

    /// A view from several frames of still tags: each tag's pose by PnP on
    /// its corners in every frame that shows it (as [`Self::from_corners`]).
    ///
    /// # Errors
    /// Non-finite corners; a tag whose corners give no pose.
    pub fn from_frames(
        name: &str,
        intrinsics: &Intrinsics,
        camera_in_table: Isometry3<f64>,
        frames: &[Vec<TagCorners>],
        sizes: &HashMap<u32, f64>,
    ) -> Result<Self, CalibrationError> {
        let mut by_id: BTreeMap<u32, Vec<TagCorners>> = BTreeMap::new();
        for c in frames.iter().flatten() {
            if sizes.contains_key(&c.id) {
                by_id.entry(c.id).or_default().push(*c);
            }
        }
        let mut tags_in_camera = Vec::with_capacity(by_id.len());
        for (id, seen) in by_id {
            let s = tag_in_camera(intrinsics, &seen, sizes[&id])
                .map_err(|e| CalibrationError::Failed(format!("camera {name}: {e}")))?;
            tags_in_camera.push((id, s.best.pose));
        }
        Ok(Self {
            name: name.to_owned(),
            camera_in_table,
            tags_in_camera,
        })
    }
}

/// Disagreement beyond which a camera is suspect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    /// Median position disagreement across the camera's line of sight to
    /// the tag, mm.
    pub position_mm: f64,
    /// Median orientation disagreement, degrees (a small tag's own
    /// orientation from one camera is good to about a degree).
    pub angle_deg: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            position_mm: 3.0,
            angle_deg: 2.0,
        }
    }
}

/// Two cameras' poses of one tag compared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairDisagreement {
    /// Tag id.
    pub tag: u32,
    /// The cameras, indices into the input.
    pub cameras: (usize, usize),
    /// Distance between their positions of the tag, mm.
    pub position_mm: f64,
    /// Angle between their orientations of it, degrees.
    pub angle_deg: f64,
}

/// One camera against the consensus of the others.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraAgreement {
    /// The camera's name.
    pub name: String,
    /// Tags it shares with another camera.
    pub tags: usize,
    /// Median position disagreement over those tags, across its line of
    /// sight to each, mm (0 with none).
    pub median_mm: f64,
    /// Largest, mm.
    pub max_mm: f64,
    /// Median orientation disagreement, degrees.
    pub median_deg: f64,
    /// Largest, degrees.
    pub max_deg: f64,
}

/// The outcome.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// No two cameras see a tag in common.
    NothingShared,
    /// Every camera within the thresholds.
    Agree,
    /// This camera disagrees with the others, which agree among themselves.
    Disagrees {
        /// Its name.
        camera: String,
        /// Its median disagreement, mm.
        median_mm: f64,
        /// Its median disagreement, degrees.
        median_deg: f64,
    },
    /// Cameras beyond the thresholds, but no single one to blame (two
    /// cameras only, or several off).
    Undecided {
        /// The cameras beyond the thresholds.
        cameras: Vec<String>,
    },
}

/// The comparison of several cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct Agreement {
    /// Every pair of cameras on every tag they share.
    pub pairs: Vec<PairDisagreement>,
    /// Per camera, in input order.
    pub cameras: Vec<CameraAgreement>,
    /// Which camera, if any, disagrees.
    pub verdict: Verdict,
}

/// Compare cameras on the tags they share.
///
/// # Errors
/// Two cameras of one name, a tag twice in one view, non-finite poses.
pub fn compare(
    views: &[CameraView],
    thresholds: &Thresholds,
) -> Result<Agreement, CalibrationError> {
    let mut names = HashSet::new();
    for v in views {
        if !names.insert(v.name.as_str()) {
            return Err(CalibrationError::Invalid(format!(
                "camera {} twice",
                v.name
            )));
        }
        check_pose(&format!("camera {}", v.name), &v.camera_in_table)?;
        let mut ids = HashSet::new();
        for (id, p) in &v.tags_in_camera {
            if !ids.insert(*id) {
                return Err(CalibrationError::Invalid(format!(
                    "tag {id} twice in camera {}",
                    v.name
                )));
            }
            check_pose(&format!("tag {id} in camera {}", v.name), p)?;
        }
    }
    let (pairs, cameras) = disagreements(views, &vec![true; views.len()]);
    let verdict = verdict(views, &cameras, thresholds);
    Ok(Agreement {
        pairs,
        cameras,
        verdict,
    })
}

fn over(c: &CameraAgreement, t: &Thresholds) -> bool {
    c.tags > 0 && (c.median_mm > t.position_mm || c.median_deg > t.angle_deg)
}

fn verdict(views: &[CameraView], cameras: &[CameraAgreement], t: &Thresholds) -> Verdict {
    if cameras.iter().all(|c| c.tags == 0) {
        return Verdict::NothingShared;
    }
    let off: Vec<usize> = (0..cameras.len())
        .filter(|&i| over(&cameras[i], t))
        .collect();
    let score = |c: &CameraAgreement| (c.median_mm / t.position_mm).max(c.median_deg / t.angle_deg);
    let Some(&worst) = off
        .iter()
        .max_by(|&&a, &&b| score(&cameras[a]).total_cmp(&score(&cameras[b])))
    else {
        return Verdict::Agree;
    };
    let mut keep = vec![true; views.len()];
    keep[worst] = false;
    let (_, rest) = disagreements(views, &keep);
    let rest_shares = rest.iter().enumerate().any(|(i, c)| keep[i] && c.tags > 0);
    if rest_shares && !rest.iter().enumerate().any(|(i, c)| keep[i] && over(c, t)) {
        Verdict::Disagrees {
            camera: cameras[worst].name.clone(),
            median_mm: cameras[worst].median_mm,
            median_deg: cameras[worst].median_deg,
        }
    } else {
        Verdict::Undecided {
            cameras: off.iter().map(|&i| cameras[i].name.clone()).collect(),
        }
    }
}

/// Pairwise and per-camera disagreements among the cameras `keep`s.
fn disagreements(
    views: &[CameraView],
    keep: &[bool],
) -> (Vec<PairDisagreement>, Vec<CameraAgreement>) {
    // Per tag: (camera, tag in table).
    let mut by_tag: BTreeMap<u32, Vec<(usize, Isometry3<f64>)>> = BTreeMap::new();
    for (i, v) in views.iter().enumerate().filter(|(i, _)| keep[*i]) {
        for (id, p) in &v.tags_in_camera {
            by_tag
                .entry(*id)
                .or_default()
                .push((i, v.camera_in_table * p));
        }
    }
    let mut pairs = Vec::new();
    let mut per: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); views.len()];
    for (tag, seen) in by_tag.iter().filter(|(_, s)| s.len() >= 2) {
        for (k, (a, pa)) in seen.iter().enumerate() {
            for (b, pb) in &seen[k + 1..] {
                let (dt, dr) = super::pose_difference(pa, pb);
                pairs.push(PairDisagreement {
                    tag: *tag,
                    cameras: (*a, *b),
                    position_mm: dt * 1e3,
                    angle_deg: dr.to_degrees(),
                });
            }
            let others: Vec<Isometry3<f64>> = seen
                .iter()
                .filter(|(c, _)| c != a)
                .map(|(_, p)| *p)
                .collect();
            let consensus = super::head::mean_pose(&others);
            let (_, dr) = super::pose_difference(pa, &consensus);
            per[*a]
                .0
                .push(lateral(&views[*a].camera_in_table, pa, &consensus) * 1e3);
            per[*a].1.push(dr.to_degrees());
        }
    }
    let cameras = views
        .iter()
        .zip(per)
        .map(|(v, (mut mm, mut deg))| CameraAgreement {
            name: v.name.clone(),
            tags: mm.len(),
            max_mm: mm.iter().copied().fold(0.0, f64::max),
            max_deg: deg.iter().copied().fold(0.0, f64::max),
            median_mm: median(&mut mm),
            median_deg: median(&mut deg),
        })
        .collect();
    (pairs, cameras)
}

/// How far `consensus` is from `seen` across the line of sight of the
/// camera at `camera` to the tag, m. A single small tag's distance from the
/// camera is its least certain coordinate (from its apparent size: about
/// `z² σ / (f s)`, 18 mm for a 7 cm tag 1.5 m from a 914 px camera at
/// 0.5 px), while across the line of sight it is `z σ / f` (0.8 mm); a
/// camera that is off by a turn or a shift shows across it.
fn lateral(camera: &Isometry3<f64>, seen: &Isometry3<f64>, consensus: &Isometry3<f64>) -> f64 {
    let d = consensus.translation.vector - seen.translation.vector;
    let ray = seen.translation.vector - camera.translation.vector;
    match ray.try_normalize(1e-9) {
        Some(u) => (d - u * d.dot(&u)).norm(),
        None => d.norm(),
    }
}

fn median(v: &mut [f64]) -> f64 {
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
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn view(
        name: &str,
        camera: Isometry3<f64>,
        believed: Isometry3<f64>,
        tags: &[(u32, Isometry3<f64>)],
    ) -> CameraView {
        // The camera is truly at `camera` but believed at `believed`.
        CameraView {
            name: name.into(),
            camera_in_table: believed,
            tags_in_camera: tags
                .iter()
                .map(|(id, t)| (*id, camera.inverse() * t))
                .collect(),
        }
    }

    #[test]
    fn the_camera_that_is_off_is_named_and_two_cannot_be_told_apart() {
        let tags: Vec<(u32, Isometry3<f64>)> = (0..5)
            .map(|i| (i, Isometry3::translation(0.1 * f64::from(i), 0.05, 0.0)))
            .collect();
        let down = |x: f64| {
            Isometry3::from_parts(
                Translation3::new(x, 0.0, 1.2),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            )
        };
        let off = Isometry3::translation(0.006, 0.0, 0.0) * down(0.3);
        let views = vec![
            view("a", down(0.0), down(0.0), &tags),
            view("b", down(0.3), off, &tags),
            view("c", down(0.5), down(0.5), &tags[1..]),
        ];
        let t = Thresholds::default();
        let a = compare(&views, &t).expect("compare");
        assert_eq!(a.pairs.len(), 5 + 4 + 4);
        match &a.verdict {
            Verdict::Disagrees {
                camera, median_mm, ..
            } => {
                assert_eq!(camera, "b");
                // 6 mm along x, seen across lines of sight at most 14°
                // from the vertical.
                assert!((5.6..=6.0).contains(median_mm), "{median_mm}");
            }
            v => panic!("{v:?}"),
        }
        assert!(
            (2.8..=3.0).contains(&a.cameras[0].median_mm),
            "{:?}",
            a.cameras[0]
        );
        // A camera whose tags all come out 2 cm too far along its lines of
        // sight (a single small tag's depth from its apparent size) agrees.
        let b = down(0.3);
        let deep: Vec<(u32, Isometry3<f64>)> = tags
            .iter()
            .map(|(id, t)| {
                let ray = (t.translation.vector - b.translation.vector).normalize();
                (
                    *id,
                    Isometry3::translation(ray.x * 0.02, ray.y * 0.02, ray.z * 0.02) * t,
                )
            })
            .collect();
        let depth = vec![
            view("a", down(0.0), down(0.0), &tags),
            view("b", b, b, &tags),
            CameraView {
                name: "b-deep".into(),
                camera_in_table: b,
                tags_in_camera: deep.iter().map(|(id, t)| (*id, b.inverse() * t)).collect(),
            },
        ];
        let d = compare(&depth, &t).expect("compare");
        assert_eq!(d.verdict, Verdict::Agree, "{:?}", d.cameras);
        // Two cameras: which one is off is not known.
        let two = compare(&views[..2], &t).expect("compare");
        assert!(matches!(two.verdict, Verdict::Undecided { ref cameras } if cameras.len() == 2));
        // All right: agree; nothing shared; a name twice.
        let fine = vec![
            view("a", down(0.0), down(0.0), &tags),
            view("c", down(0.5), down(0.5), &tags),
        ];
        assert_eq!(compare(&fine, &t).expect("fine").verdict, Verdict::Agree);
        let apart = vec![
            view("a", down(0.0), down(0.0), &tags[..2]),
            view("c", down(0.5), down(0.5), &tags[2..]),
        ];
        assert_eq!(
            compare(&apart, &t).expect("apart").verdict,
            Verdict::NothingShared
        );
        let twice = vec![views[0].clone(), views[0].clone()];
        assert!(matches!(
            compare(&twice, &t),
            Err(CalibrationError::Invalid(_))
        ));
    }
}
