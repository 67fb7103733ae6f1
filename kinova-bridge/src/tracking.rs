//! Set-point generation for one hand (paper: "Tracking The Motions"): every
//! new hand target starts a **quintic** segment from the current set point
//! (position, velocity, acceleration) to the target at rest, timed so that
//! the speed and acceleration limits hold; the set point is clamped to the
//! arm's reachable set. Pure: time is an argument.

use nalgebra::{Isometry3, Vector3, Vector4};
use world_state::{table_pose, yaw_of, Workspace};

/// Motion limits of one arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest hand speed, m/s.
    pub max_speed: f64,
    /// Largest hand acceleration, m/s².
    pub max_accel: f64,
    /// Largest yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Where the hand may go (the arm's reachable set).
    pub workspace: Workspace,
}

/// One quintic polynomial per axis (x, y, z, yaw) from a state to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quintic {
    coeffs: [[f64; 6]; 4],
    duration: f64,
}

/// A set point: pose, velocity and acceleration in (x, y, z, yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetPoint {
    /// Position and yaw.
    pub q: Vector4<f64>,
    /// First derivative.
    pub dq: Vector4<f64>,
    /// Second derivative.
    pub ddq: Vector4<f64>,
}

impl SetPoint {
    /// At rest at `pose`.
    #[must_use]
    pub fn at_rest(pose: &Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        Self {
            q: Vector4::new(t.x, t.y, t.z, yaw_of(pose)),
            dq: Vector4::zeros(),
            ddq: Vector4::zeros(),
        }
    }

    /// Whether every component is finite.
    #[must_use]
    pub fn is_finite(&self) -> bool {
        self.q
            .iter()
            .chain(&self.dq)
            .chain(&self.ddq)
            .all(|v| v.is_finite())
    }

    /// This set point with its velocity and acceleration brought inside
    /// `limits`: translational speed and acceleration scaled down to their
    /// limits (direction kept), yaw rate clipped. Positions are untouched.
    #[must_use]
    pub fn within_limits(&self, limits: &Limits) -> Self {
        let mut out = *self;
        cap_translation(&mut out.dq, limits.max_speed);
        out.dq[3] = self.dq[3].clamp(-limits.max_yaw_rate, limits.max_yaw_rate);
        cap_translation(&mut out.ddq, limits.max_accel);
        out
    }

    /// The pose of this set point.
    #[must_use]
    pub fn pose(&self) -> Isometry3<f64> {
        table_pose(self.q[0], self.q[1], self.q[2], self.q[3])
    }
}

/// Scale the translational part (x, y, z) of `v` down to norm `limit`,
/// keeping its direction; yaw untouched.
pub(crate) fn cap_translation(v: &mut Vector4<f64>, limit: f64) {
    let norm = v.xyz().norm();
    if norm > limit {
        let s = limit / norm;
        for axis in 0..3 {
            v[axis] *= s;
        }
    }
}

impl Quintic {
    /// From `start` to rest at `goal` (x, y, z, yaw; yaw already unwrapped
    /// to the nearest turn) in `duration` seconds.
    #[must_use]
    pub fn new(start: &SetPoint, goal: &Vector4<f64>, duration: f64) -> Self {
        let t = duration.max(1e-6);
        let mut coeffs = [[0.0; 6]; 4];
        for (axis, c) in coeffs.iter_mut().enumerate() {
            let (x0, v0, a0, x1) = (start.q[axis], start.dq[axis], start.ddq[axis], goal[axis]);
            let h = x1 - x0;
            // Standard quintic boundary solution with v1 = a1 = 0.
            c[0] = x0;
            c[1] = v0;
            c[2] = a0 / 2.0;
            c[3] = (20.0 * h - (12.0 * v0) * t - (3.0 * a0) * t * t) / (2.0 * t.powi(3));
            c[4] = (-30.0 * h + (16.0 * v0) * t + (3.0 * a0) * t * t) / (2.0 * t.powi(4));
            c[5] = (12.0 * h - (6.0 * v0) * t - a0 * t * t) / (2.0 * t.powi(5));
        }
        Self {
            coeffs,
            duration: t,
        }
    }

    /// Duration, s.
    #[must_use]
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// The set point at time `t` after the segment start (held at the end).
    #[must_use]
    pub fn sample(&self, t: f64) -> SetPoint {
        let t = t.clamp(0.0, self.duration);
        let mut sp = SetPoint {
            q: Vector4::zeros(),
            dq: Vector4::zeros(),
            ddq: Vector4::zeros(),
        };
        for (axis, c) in self.coeffs.iter().enumerate() {
            sp.q[axis] = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
            sp.dq[axis] =
                c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])));
            sp.ddq[axis] = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
        }
        sp
    }

    /// Peak translational speed and acceleration and peak yaw rate, from
    /// dense sampling (64 points).
    #[must_use]
    pub fn peaks(&self) -> (f64, f64, f64) {
        let (mut v, mut a, mut w) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..=64 {
            let sp = self.sample(self.duration * f64::from(k) / 64.0);
            v = v.max(Vector3::new(sp.dq[0], sp.dq[1], sp.dq[2]).norm());
            a = a.max(Vector3::new(sp.ddq[0], sp.ddq[1], sp.ddq[2]).norm());
            w = w.max(sp.dq[3].abs());
        }
        (v, a, w)
    }

    /// Whether the sampled peaks respect `limits` (with a 0.1 % slack).
    #[must_use]
    pub fn within(&self, limits: &Limits) -> bool {
        let (v, a, w) = self.peaks();
        let ok = |peak: f64, limit: f64| peak <= limit * (1.0 + LIMIT_TOLERANCE);
        ok(v, limits.max_speed) && ok(a, limits.max_accel) && ok(w, limits.max_yaw_rate)
    }
}

/// Plan the quintic from `start` to `target`, no shorter than `min_duration`
/// and long enough that the limits hold (the duration grows by 25 % until
/// they do).
///
/// The start state is first brought inside the limits (speed, yaw rate and
/// acceleration; see [`SetPoint::within_limits`]). Without that, a start a
/// hair above a limit (a sampled peak can miss the true one by a fraction
/// of a per cent) makes every duration fail the check, the duration grows
/// to thousands of seconds, and the segment *coasts* at its start velocity
/// whatever the target: the hand runs to the edge of its workspace. Should
/// no duration satisfy the limits all the same, the segment brakes to rest
/// where the acceleration limit allows instead of following the target.
#[must_use]
pub fn plan(
    start: &SetPoint,
    target: &Isometry3<f64>,
    min_duration: f64,
    limits: &Limits,
) -> Quintic {
    let start = start.within_limits(limits);
    let t = target.translation.vector;
    let mut yaw = yaw_of(target);
    // Unwrap the yaw to the nearest turn of the current set point.
    let turns = ((start.q[3] - yaw) / std::f64::consts::TAU).round();
    yaw += turns * std::f64::consts::TAU;
    let goal = Vector4::new(t.x, t.y, t.z, yaw);
    let d = (goal.xyz() - start.q.xyz()).norm();
    // Rest-to-rest bounds (peak v = 1.875 d/T, peak a = 5.7735 d/T²) as the
    // first guess.
    let mut duration = min_duration
        .max(1.875 * d / limits.max_speed)
        .max((5.7735 * d / limits.max_accel).sqrt())
        .max(1.875 * (goal[3] - start.q[3]).abs() / limits.max_yaw_rate);
    for _ in 0..PLAN_ATTEMPTS {
        let q = Quintic::new(&start, &goal, duration);
        if q.within(limits) {
            return q;
        }
        duration *= 1.25;
    }
    brake(&start, limits, min_duration)
}

/// Durations tried by [`plan`] (the last is 1.25^39 ≈ 6000 × the first).
const PLAN_ATTEMPTS: usize = 40;

/// Relative slack of the limit checks on sampled peaks.
const LIMIT_TOLERANCE: f64 = 1e-3;

/// A segment from `start` to rest along its current velocity (yaw too):
/// the quintic with `q1 = q0 + v0 T / 2`, whose speed falls monotonically
/// (`v(t) = v0 (1 − 3τ² + 2τ³)` from rest acceleration, peak deceleration
/// `1.5 v0 / T`), with `T = 2 v0 / a_max` so it brakes at 0.75 × the
/// acceleration limit and never turns back (yaw in the time translation
/// would take from the same fraction of its top speed). Where
/// the hand stops when it must not follow a target (watchdog, or no plan
/// within the limits).
#[must_use]
pub fn brake(start: &SetPoint, limits: &Limits, min_duration: f64) -> Quintic {
    let start = start.within_limits(limits);
    let speed = start.dq.xyz().norm();
    // Yaw has no acceleration limit of its own: stop it in the time the
    // translation takes to stop from the same fraction of its top speed.
    let yaw_fraction = start.dq[3].abs() / limits.max_yaw_rate;
    let duration = (2.0 * speed / limits.max_accel)
        .max(2.0 * yaw_fraction * limits.max_speed / limits.max_accel)
        .max(min_duration);
    Quintic::new(&start, &(start.q + start.dq * (duration / 2.0)), duration)
}

/// Clamp a set point into the workspace (the set point, not only the
/// target: an interpolated path may bulge). Velocity along a clamped axis is
/// zeroed.
#[must_use]
pub fn clamp_to_workspace(sp: &SetPoint, workspace: &Workspace) -> SetPoint {
    let p = Vector3::new(sp.q[0], sp.q[1], sp.q[2]);
    if workspace.contains(&p, 0.0) {
        return *sp;
    }
    let inside = workspace.project(&p, 0.0);
    let mut out = *sp;
    for axis in 0..3 {
        if inside[axis] != p[axis] {
            out.q[axis] = inside[axis];
            out.dq[axis] = 0.0;
            out.ddq[axis] = 0.0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_speed: 0.5,
            max_accel: 2.0,
            max_yaw_rate: 1.5,
            workspace: Workspace::boxed(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(1.0, 1.0, 0.8)),
        }
    }

    #[test]
    fn quintic_meets_its_boundary_conditions() {
        let start = SetPoint {
            q: Vector4::new(0.0, 0.1, 0.2, 0.3),
            dq: Vector4::new(0.1, -0.2, 0.0, 0.5),
            ddq: Vector4::new(0.5, 0.0, -0.3, 0.0),
        };
        let goal = Vector4::new(0.4, -0.3, 0.25, 1.0);
        let q = Quintic::new(&start, &goal, 1.3);
        let s0 = q.sample(0.0);
        let s1 = q.sample(1.3);
        assert!(
            (s0.q - start.q).norm() < 1e-12
                && (s0.dq - start.dq).norm() < 1e-12
                && (s0.ddq - start.ddq).norm() < 1e-12
        );
        assert!((s1.q - goal).norm() < 1e-9 && s1.dq.norm() < 1e-9 && s1.ddq.norm() < 1e-9);
    }

    #[test]
    fn planned_segments_respect_the_limits() {
        let l = limits();
        let start = SetPoint {
            q: Vector4::new(-0.8, -0.8, 0.1, 0.0),
            dq: Vector4::new(0.4, 0.0, 0.0, 0.0),
            ddq: Vector4::zeros(),
        };
        let q = plan(&start, &table_pose(0.9, 0.7, 0.5, 3.0), 0.05, &l);
        let (v, a, w) = q.peaks();
        assert!(
            v <= l.max_speed * 1.001 && a <= l.max_accel * 1.001 && w <= l.max_yaw_rate * 1.001,
            "{v} {a} {w}"
        );
        let end = q.sample(q.duration()).pose();
        assert!((end.translation.vector - Vector3::new(0.9, 0.7, 0.5)).norm() < 1e-9);
    }

    #[test]
    fn a_start_a_hair_above_a_limit_does_not_coast_past_its_target() {
        // Regression: a start 0.02 % over the speed limit made every
        // duration fail, and the plan was a 2858 s segment coasting at full
        // speed away from its target, into the workspace corner.
        let l = limits();
        for over in [1.0002, 1.001, 1.05] {
            let start = SetPoint {
                q: Vector4::new(0.0, 0.0, 0.3, 0.0),
                dq: Vector4::new(0.5 * over, 0.0, 0.0, 1.5 * over),
                ddq: Vector4::new(0.0, 0.0, 0.0, 0.0),
            };
            let q = plan(&start, &table_pose(-0.05, 0.0, 0.3, 0.0), 0.1, &l);
            assert!(q.duration() < 3.0, "over {over}: {} s", q.duration());
            assert!(q.within(&l), "over {over}: {:?}", q.peaks());
            let end = q.sample(q.duration());
            assert!((end.q[0] + 0.05).abs() < 1e-9 && end.dq.norm() < 1e-9);
        }
    }

    #[test]
    fn braking_never_turns_back_and_respects_the_limits() {
        let l = limits();
        let start = SetPoint {
            q: Vector4::new(0.0, 0.2, 0.3, 1.0),
            dq: Vector4::new(0.3, -0.4, 0.0, 1.5),
            ddq: Vector4::new(-1.0, 0.5, 0.0, 0.0),
        };
        let stop = brake(&start, &l, 0.05);
        assert!(stop.within(&l), "{:?}", stop.peaks());
        let mut last = stop.sample(0.0).q;
        for k in 1..=100 {
            let here = stop.sample(stop.duration() * f64::from(k) / 100.0);
            // Past the first instants (the start acceleration), every axis
            // moves along its start velocity or stops.
            if k > 20 {
                for axis in [0, 3] {
                    assert!(
                        (here.q[axis] - last[axis]) >= -1e-12,
                        "axis {axis} turned back"
                    );
                }
                assert!((here.q[1] - last[1]) <= 1e-12, "y turned back");
            }
            last = here.q;
        }
        assert!(stop.sample(stop.duration()).dq.norm() < 1e-9);
        // Spinning in place at the top yaw rate: stopped as gently as from
        // the top speed (0.5 s here), not within one short segment.
        let spin = SetPoint {
            q: Vector4::new(0.0, 0.2, 0.3, 1.0),
            dq: Vector4::new(0.0, 0.0, 0.0, 1.5),
            ddq: Vector4::zeros(),
        };
        assert!(brake(&spin, &l, 0.05).duration() >= 0.5 - 1e-9);
    }

    #[test]
    fn yaw_takes_the_short_way_round() {
        let start = SetPoint::at_rest(&table_pose(0.0, 0.0, 0.2, 3.0));
        let q = plan(&start, &table_pose(0.0, 0.0, 0.2, -3.0), 0.1, &limits());
        let end = q.sample(q.duration());
        assert!(
            (end.q[3] - start.q[3]).abs() < 0.3,
            "turned {}",
            end.q[3] - start.q[3]
        );
    }

    #[test]
    fn set_points_are_clamped_into_the_workspace() {
        let sp = SetPoint {
            q: Vector4::new(1.5, 0.0, 0.2, 0.0),
            dq: Vector4::new(1.0, 0.5, 0.0, 0.0),
            ddq: Vector4::zeros(),
        };
        let c = clamp_to_workspace(&sp, &limits().workspace);
        assert!((c.q[0] - 1.0).abs() < 1e-12);
        assert_eq!(c.dq[0], 0.0);
    }
}
