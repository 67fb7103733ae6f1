//! The joint poses `bgbg calibrate arm` visits, chosen without inverse
//! kinematics: joints sampled around a seed (a Halton sequence, so the
//! choice is deterministic), kept when they are inside the model's limits
//! and away from their range ends, clear of the table by the clearance
//! model, and show the tool tag to the camera (every corner in the image,
//! its face turned to the camera, large enough to detect) given the
//! scenario's current estimate of the base; then picked greedily for the
//! hand-eye problem's conditioning (relative rotations about several axes,
//! [`tag_filter::calibrate::hand_eye::conditioning`]) and ordered for a
//! short path. Pure math.

use kinova_bridge::clearance::{capsules, check, ClearanceLimits, GEN3_RADII};
use kinova_bridge::gen3::{ArmModel, Joints, DOF};
use nalgebra::{Isometry3, Vector3};
use tag_filter::calibrate::hand_eye::conditioning;
use tag_filter::camera::Intrinsics;
use tag_filter::pose::tag_corners;

/// What the poses are chosen for: the arm as the scenario believes it, its
/// tool tag, and the camera that is to see it.
#[derive(Debug, Clone)]
pub struct PoseProblem<'a> {
    /// The arm model (limits, kinematics).
    pub model: &'a ArmModel,
    /// The current estimate of the arm's base in the table frame.
    pub base: Isometry3<f64>,
    /// The tool tag in the tool frame ([`ArmModel::fk`]'s).
    pub tag_offset: Isometry3<f64>,
    /// The tool tag's black-square edge, m.
    pub tag_size: f64,
    /// The camera's optical frame in the table frame.
    pub camera: Isometry3<f64>,
    /// The camera's lens model.
    pub intrinsics: &'a Intrinsics,
    /// The table plane's height, m.
    pub table_height: f64,
}

/// How the poses are chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseOptions {
    /// Candidates sampled around the seed.
    pub candidates: usize,
    /// Largest offset from the seed per joint, rad.
    pub amplitude: [f64; DOF],
    /// A limited joint stays within this fraction of its half-range from
    /// the middle of its range.
    pub range_fraction: f64,
    /// Least height of every link but the gripper above the table, m (the
    /// bridge's own clearance is 2 cm: a margin for a base that is off).
    pub table_clearance: f64,
    /// Least height of the tool point above the table, m.
    pub tool_height: f64,
    /// Every tag corner at least this far inside the image, pixels.
    pub image_margin_px: f64,
    /// The tag's face turned at most this far from the camera, degrees.
    pub max_view_angle_deg: f64,
    /// The tag's shortest projected edge at least this long, pixels.
    pub min_edge_px: f64,
}

impl Default for PoseOptions {
    fn default() -> Self {
        Self {
            candidates: 800,
            amplitude: [0.6, 0.45, 0.6, 0.5, 1.0, 0.8, 1.2],
            range_fraction: 0.8,
            table_clearance: 0.06,
            tool_height: 0.08,
            image_margin_px: 20.0,
            max_view_angle_deg: 55.0,
            min_edge_px: 12.0,
        }
    }
}

/// A candidate the camera sees: its joints, the tool pose they give and how
/// squarely the tag faces the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// The joints.
    pub q: Joints,
    /// The tool frame in the base frame.
    pub tool_in_base: Isometry3<f64>,
    /// Cosine of the angle between the tag's normal and the line of sight.
    pub facing: f64,
    /// The tag's shortest projected edge, pixels.
    pub edge_px: f64,
}

/// The `i`-th element of the Halton sequence of base `b`, in [0, 1).
fn halton(mut i: usize, b: usize) -> f64 {
    let (mut f, mut r) = (1.0, 0.0);
    #[allow(clippy::cast_precision_loss)]
    while i > 0 {
        f /= b as f64;
        r += f * (i % b) as f64;
        i /= b;
    }
    r
}

const PRIMES: [usize; DOF] = [2, 3, 5, 7, 11, 13, 17];

impl PoseProblem<'_> {
    /// Whether the camera sees the tool tag at joints `q`, and how well.
    #[must_use]
    pub fn view(&self, q: &Joints, options: &PoseOptions) -> Option<Candidate> {
        let tool_in_base = self.model.fk(q);
        let tag = self.base * tool_in_base * self.tag_offset;
        let in_camera = self.camera.inverse() * tag;
        let centre = in_camera.translation.vector;
        if centre.z <= 0.0 {
            return None;
        }
        let normal = in_camera.rotation * Vector3::z();
        let facing = -normal.dot(&centre.normalize());
        if facing < options.max_view_angle_deg.to_radians().cos() {
            return None;
        }
        let (w, h) = (
            f64::from(self.intrinsics.width),
            f64::from(self.intrinsics.height),
        );
        let m = options.image_margin_px;
        let mut px = Vec::with_capacity(4);
        for c in tag_corners(self.tag_size) {
            let uv = self.intrinsics.project(&(in_camera * c))?;
            if !(uv.x >= m && uv.x <= w - 1.0 - m && uv.y >= m && uv.y <= h - 1.0 - m) {
                return None;
            }
            px.push(uv);
        }
        let edge_px = (0..4)
            .map(|k| (px[k] - px[(k + 1) % 4]).norm())
            .fold(f64::INFINITY, f64::min);
        (edge_px >= options.min_edge_px).then_some(Candidate {
            q: *q,
            tool_in_base,
            facing,
            edge_px,
        })
    }

    /// Whether `q` is inside the model's limits, away from the range ends,
    /// and clear of the table.
    #[must_use]
    pub fn admissible(&self, q: &Joints, options: &PoseOptions) -> bool {
        if !self.model.within_limits(q) {
            return false;
        }
        let away_from_ends = self.model.joints.iter().enumerate().all(|(i, j)| {
            j.range.is_none_or(|(lo, hi)| {
                let (mid, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
                (q[i] - mid).abs() <= options.range_fraction * half
            })
        });
        if !away_from_ends {
            return false;
        }
        let limits = ClearanceLimits {
            table_height: self.table_height,
            floor: self.table_height + options.tool_height,
            table_clearance: options.table_clearance,
            ..ClearanceLimits::default()
        };
        let caps = capsules(self.model, &self.base, q, &GEN3_RADII);
        check(&caps, &[], &limits).is_none()
    }

    /// The candidates around `seed` the camera sees, in sampling order.
    #[must_use]
    pub fn candidates(&self, seed: &Joints, options: &PoseOptions) -> Vec<Candidate> {
        (1..=options.candidates)
            .filter_map(|i| {
                let q = Joints::from_fn(|j, _| {
                    seed[j] + options.amplitude[j] * (2.0 * halton(i, PRIMES[j]) - 1.0)
                });
                if self.admissible(&q, options) {
                    self.view(&q, options)
                } else {
                    None
                }
            })
            .collect()
    }
}

/// Why no poses could be chosen.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PoseError {
    /// Too few sampled joint poses show the tag to the camera.
    #[error(
        "only {found} of the sampled joint poses show the tool tag to the camera inside the \
         arm's limits and clear of the table ({wanted} wanted): check the camera, the tool tag's \
         offset and the base in the scenario, or use another --camera"
    )]
    TooFew {
        /// Candidates found.
        found: usize,
        /// Poses wanted.
        wanted: usize,
    },
}

/// The smallest rotation angle between `pose` and any of `others`, rad.
fn nearest_rotation(pose: &Isometry3<f64>, others: &[Isometry3<f64>]) -> f64 {
    others
        .iter()
        .map(|o| pose.rotation.angle_to(&o.rotation))
        .fold(f64::INFINITY, f64::min)
}

/// `n` poses for the hand-eye problem from the candidates around `seed`:
/// the most squarely seen first, then each the one that most improves the
/// relative rotations' spread over axes and its distance in rotation from
/// those chosen; ordered as a nearest-neighbour path from `seed`.
///
/// # Errors
/// [`PoseError::TooFew`] when fewer than `n` candidates are seen.
pub fn choose_poses(
    problem: &PoseProblem<'_>,
    seed: &Joints,
    n: usize,
    options: &PoseOptions,
) -> Result<Vec<Candidate>, PoseError> {
    let pool = problem.candidates(seed, options);
    if pool.len() < n {
        return Err(PoseError::TooFew {
            found: pool.len(),
            wanted: n,
        });
    }
    let mut chosen: Vec<Candidate> = Vec::with_capacity(n);
    let mut used = vec![false; pool.len()];
    while chosen.len() < n {
        let tools: Vec<Isometry3<f64>> = chosen.iter().map(|c| c.tool_in_base).collect();
        let mut best: Option<(usize, f64)> = None;
        for (i, c) in pool.iter().enumerate() {
            if used[i] {
                continue;
            }
            let score = if tools.is_empty() {
                c.facing
            } else {
                let mut with = tools.clone();
                with.push(c.tool_in_base);
                let k = conditioning(&with);
                let apart = (nearest_rotation(&c.tool_in_base, &tools) / 0.5).min(1.0);
                k.axis_spread + k.third_axis + 0.5 * apart + 0.2 * c.facing
            };
            if best.is_none_or(|(_, s)| score > s) {
                best = Some((i, score));
            }
        }
        let Some((i, _)) = best else { break };
        used[i] = true;
        chosen.push(pool[i]);
    }
    // A short path: always on to the nearest pose not visited yet.
    let mut ordered = Vec::with_capacity(chosen.len());
    let mut here = *seed;
    while !chosen.is_empty() {
        let (k, _) = chosen
            .iter()
            .enumerate()
            .map(|(k, c)| (k, (c.q - here).amax()))
            .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
        let next = chosen.swap_remove(k);
        here = next.q;
        ordered.push(next);
    }
    Ok(ordered)
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinova_bridge::gen3::HOME;
    use nalgebra::{Translation3, UnitQuaternion};

    /// An arm on the table at the origin, a camera 1.2 m up looking down at
    /// the space in front of it, a tag on the tool facing out of the
    /// gripper (down at Home).
    fn setup<'a>(model: &'a ArmModel, intrinsics: &'a Intrinsics) -> PoseProblem<'a> {
        let camera = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 1.3),
            UnitQuaternion::from_euler_angles(
                std::f64::consts::PI,
                0.0,
                -std::f64::consts::FRAC_PI_2,
            ),
        );
        PoseProblem {
            model,
            base: Isometry3::identity(),
            tag_offset: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            ),
            tag_size: 0.04,
            camera,
            intrinsics,
            table_height: 0.0,
        }
    }

    #[test]
    fn the_poses_chosen_are_inside_the_limits_clear_of_the_table_seen_and_well_conditioned() {
        let model = ArmModel::gen3().expect("model");
        let intrinsics = Intrinsics::ideal(1280, 720, 70.0);
        let problem = setup(&model, &intrinsics);
        let seed = Joints::from(HOME);
        let options = PoseOptions::default();
        let poses = choose_poses(&problem, &seed, 8, &options).expect("poses");
        assert_eq!(poses.len(), 8);
        for p in &poses {
            assert!(problem.admissible(&p.q, &options), "{:?}", p.q);
            assert!(problem.view(&p.q, &options).is_some());
            assert!((p.q - seed).amax() <= 1.2 + 1e-9);
        }
        let tools: Vec<_> = poses.iter().map(|p| p.tool_in_base).collect();
        let k = conditioning(&tools);
        assert!(k.axis_spread > 0.3, "{k:?}");
        // Deterministic.
        let again = choose_poses(&problem, &seed, 8, &options).expect("poses");
        assert_eq!(poses, again);
    }

    #[test]
    fn a_camera_that_cannot_see_the_tag_is_refused_with_the_count() {
        let model = ArmModel::gen3().expect("model");
        let intrinsics = Intrinsics::ideal(1280, 720, 70.0);
        let mut problem = setup(&model, &intrinsics);
        // Looking up at the ceiling.
        problem.camera = Isometry3::translation(0.5, 0.0, 1.3);
        let err = choose_poses(&problem, &Joints::from(HOME), 6, &PoseOptions::default())
            .expect_err("nothing seen");
        assert_eq!(
            err,
            PoseError::TooFew {
                found: 0,
                wanted: 6
            }
        );
    }

    #[test]
    fn joints_near_a_range_end_or_through_the_table_are_not_admissible() {
        let model = ArmModel::gen3().expect("model");
        let intrinsics = Intrinsics::ideal(1280, 720, 70.0);
        let problem = setup(&model, &intrinsics);
        let options = PoseOptions::default();
        // Home's joint_4 (-2.27 rad) is at 88 % of its half-range (±2.57).
        assert!(!problem.admissible(&Joints::from(HOME), &options));
        let mut bent = Joints::from(HOME);
        bent[3] = -1.8;
        assert!(problem.admissible(&bent, &options));
        let mut end = bent;
        end[1] = 2.1; // joint_2's range is ±2.24 rad
        assert!(!problem.admissible(&end, &options));
        // The shoulder folded (either way, whichever puts the tool lower).
        let folded = |j2: f64| {
            let mut q = bent;
            q[1] = j2;
            q[3] = 0.0;
            q
        };
        let z = |q: &Joints| model.fk(q).translation.z;
        let down = [folded(1.7), folded(-1.7)]
            .into_iter()
            .min_by(|a, b| z(a).total_cmp(&z(b)))
            .expect("two");
        assert!(z(&down) < 0.0, "{}", z(&down));
        assert!(!problem.admissible(&down, &options));
    }
}
