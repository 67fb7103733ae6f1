//! The second-order filter of a component pose ("The poses from consistent
//! April tags are merged using a second-order filter to reduce noise and
//! jitter"): an α-β filter on position and yaw (state: value and rate).
//!
//! Lag: for a part moving at constant velocity the α-β filter's steady-state
//! error is zero; under constant acceleration `a` it is `a T² (1 − α) / β`
//! (T the update period). With the defaults (α = 0.5, β = 0.2) and a 30 Hz
//! camera that is 2.8 mm per m/s² of acceleration. Noise on a static part
//! is attenuated (tested with alternating ±1 mm measurement noise).
//!
//! Irregular frames: α and β are the gains for the nominal frame period
//! `T`. A frame `dt` after the last one uses `α(dt) = 1 − (1 − α)^(dt/T)`
//! (the nominal smoothing applied for `dt/T` periods) and
//! `β(dt) = β · min(dt/T, 1)²` (the rate gain of a continuous observer,
//! `∝ dt²`). With fixed gains a frame close behind another (a camera loop
//! catching up after a stall, a burst of delayed frames) kicked the rate by
//! `residual · β / dt` and the filter rang or diverged: on a loaded machine
//! perceived parts jittered in yaw and an arm chased them forever.

//!
//! The camera's real rate: the caller gives the gains the nominal period of
//! the camera a measurement came from, as measured from its stamps
//! (`crate::perception`), so a camera at 2 Hz and one at 30 Hz smooth alike
//! per frame.
//!
//! Weighted measurements: a measurement of weight `w ∈ (0, 1]` (its pose's
//! quality, `crate::perception`) counts as `w` of one:
//! `α_w = 1 − (1 − α(dt))^w` and `β_w = w β(dt)`, so a poor fit moves the
//! filter less.
//!
//! The outlier gate ([`Gate`]): a measurement farther than the gate, in
//! position or yaw, both from the prediction (over at most one nominal
//! period) and from the last filtered pose, is rejected and leaves the
//! state as it was; after [`Gate::reinit_after`] rejections in a row the
//! filter starts again at the measurement (the part really moved: pushed,
//! or carried without world-state knowing).

use nalgebra::{Isometry3, Vector3};
use world_state::{table_pose, wrap_angle, yaw_of};

/// The outlier gate of [`AlphaBeta::update_gated`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Largest position residual accepted, m.
    pub max_position: f64,
    /// Largest yaw residual accepted, rad.
    pub max_yaw: f64,
    /// Rejections in a row after which the filter re-initialises at the
    /// measurement (≥ 1).
    pub reinit_after: u32,
}

impl Default for Gate {
    /// 5 cm and 20°, re-initialised after 3: a resting part's estimates
    /// scatter by millimetres and tenths of a degree (`docs/perception.md`),
    /// a wrong one (a flipped or mis-fitted pose) by centimetres.
    fn default() -> Self {
        Self {
            max_position: 0.05,
            max_yaw: 20f64.to_radians(),
            reinit_after: 3,
        }
    }
}

/// What a gated update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Update {
    /// Fused.
    Accepted,
    /// Not newer than the state: ignored.
    Ignored,
    /// Outside the gate: the state is unchanged.
    Rejected,
    /// Outside the gate once too often in a row: the filter starts again at
    /// the measurement.
    Reinitialised,
}

/// Filter gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Position gain α ∈ (0, 1].
    pub alpha: f64,
    /// Rate gain β ∈ (0, 2).
    pub beta: f64,
    /// Nominal frame period `T` the gains are meant for, s.
    pub period_s: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            alpha: 0.5,
            beta: 0.2,
            period_s: 1.0 / 30.0,
        }
    }
}

impl Gains {
    /// The gains `(α(dt), β(dt))` for a frame `dt` seconds after the last
    /// (see the module documentation).
    #[must_use]
    pub fn at(&self, dt: f64) -> (f64, f64) {
        let periods = (dt / self.period_s).max(0.0);
        let alpha = 1.0 - (1.0 - self.alpha).powf(periods);
        let beta = self.beta * periods.min(1.0).powi(2);
        (alpha, beta)
    }
}

/// α-β state of one component: position, yaw and their rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlphaBeta {
    p: Vector3<f64>,
    v: Vector3<f64>,
    yaw: f64,
    yaw_rate: f64,
    stamp_s: f64,
    /// Gate rejections in a row.
    rejections: u32,
}

impl AlphaBeta {
    /// Start at a first measurement.
    #[must_use]
    pub fn new(pose: &Isometry3<f64>, stamp_s: f64) -> Self {
        Self {
            p: pose.translation.vector,
            v: Vector3::zeros(),
            yaw: yaw_of(pose),
            yaw_rate: 0.0,
            stamp_s,
            rejections: 0,
        }
    }

    /// Fuse a measurement taken at `stamp_s`. Measurements older than the
    /// state are ignored (out-of-order delivery).
    pub fn update(&mut self, pose: &Isometry3<f64>, stamp_s: f64, gains: &Gains) {
        self.update_weighted(pose, stamp_s, gains, 1.0);
    }

    /// [`AlphaBeta::update`] with a measurement of `weight` ∈ (0, 1] (clamped;
    /// the module documentation).
    pub fn update_weighted(
        &mut self,
        pose: &Isometry3<f64>,
        stamp_s: f64,
        gains: &Gains,
        weight: f64,
    ) {
        let dt = stamp_s - self.stamp_s;
        if dt <= 0.0 {
            return;
        }
        let w = if weight.is_nan() {
            1.0
        } else {
            weight.clamp(1e-3, 1.0)
        };
        let (alpha, beta) = gains.at(dt);
        let (alpha, beta) = (1.0 - (1.0 - alpha).powf(w), beta * w);
        let predicted = self.p + self.v * dt;
        let residual = pose.translation.vector - predicted;
        self.p = predicted + residual * alpha;
        self.v += residual * (beta / dt);
        let predicted_yaw = self.yaw + self.yaw_rate * dt;
        let r = wrap_angle(yaw_of(pose) - predicted_yaw);
        self.yaw = wrap_angle(predicted_yaw + alpha * r);
        self.yaw_rate += beta * r / dt;
        self.stamp_s = stamp_s;
    }

    /// Whether `pose` at `stamp_s` is inside `gate`: near the prediction
    /// (over at most one nominal period) or near the last filtered pose.
    #[must_use]
    pub fn admits(&self, pose: &Isometry3<f64>, stamp_s: f64, gains: &Gains, gate: &Gate) -> bool {
        let dt = (stamp_s - self.stamp_s).clamp(0.0, gains.period_s);
        let p = pose.translation.vector;
        let yaw = yaw_of(pose);
        let near = |at: Vector3<f64>, yaw_at: f64| {
            (p - at).norm() <= gate.max_position && wrap_angle(yaw - yaw_at).abs() <= gate.max_yaw
        };
        near(self.p + self.v * dt, self.yaw + self.yaw_rate * dt) || near(self.p, self.yaw)
    }

    /// [`AlphaBeta::update_weighted`] behind the outlier `gate` (the
    /// module documentation); `None` fuses without one.
    pub fn update_gated(
        &mut self,
        pose: &Isometry3<f64>,
        stamp_s: f64,
        gains: &Gains,
        weight: f64,
        gate: Option<&Gate>,
    ) -> Update {
        if stamp_s <= self.stamp_s {
            return Update::Ignored;
        }
        if let Some(gate) = gate {
            if !self.admits(pose, stamp_s, gains, gate) {
                self.rejections += 1;
                if self.rejections >= gate.reinit_after.max(1) {
                    *self = Self::new(pose, stamp_s);
                    return Update::Reinitialised;
                }
                return Update::Rejected;
            }
        }
        self.rejections = 0;
        self.update_weighted(pose, stamp_s, gains, weight);
        Update::Accepted
    }

    /// Gate rejections in a row so far.
    #[must_use]
    pub fn rejections(&self) -> u32 {
        self.rejections
    }

    /// The filtered pose (at the last update).
    #[must_use]
    pub fn pose(&self) -> Isometry3<f64> {
        table_pose(self.p.x, self.p.y, self.p.z, self.yaw)
    }

    /// Stamp of the last update, s.
    #[must_use]
    pub fn stamp_s(&self) -> f64 {
        self.stamp_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_static_part_converges_and_noise_shrinks() {
        let truth = table_pose(0.2, 0.1, 0.02, 0.3);
        let mut f = AlphaBeta::new(&truth, 0.0);
        let g = Gains::default();
        // Deterministic ±1 mm alternating noise.
        let mut worst: f64 = 0.0;
        for k in 1..300 {
            let n = if k % 2 == 0 { 0.001 } else { -0.001 };
            f.update(
                &table_pose(0.2 + n, 0.1, 0.02, 0.3),
                f64::from(k) / 30.0,
                &g,
            );
            if k > 100 {
                worst = worst.max((f.pose().translation.vector - truth.translation.vector).norm());
            }
        }
        assert!(worst < 0.001, "filtered error {worst}");
    }

    #[test]
    fn a_part_moving_at_constant_speed_is_tracked_without_lag() {
        let g = Gains::default();
        let mut f = AlphaBeta::new(&table_pose(0.0, 0.0, 0.02, 0.0), 0.0);
        let speed = 0.2; // m/s
        for k in 1..=120 {
            let t = f64::from(k) / 30.0;
            f.update(&table_pose(speed * t, 0.0, 0.02, 0.0), t, &g);
        }
        let lag = speed * 4.0 - f.pose().translation.vector.x;
        assert!(lag.abs() < 1e-4, "lag {lag}");
    }

    #[test]
    fn irregular_frames_neither_ring_nor_lag() {
        // A part moving at 0.3 m/s and turning at 1 rad/s, seen with ±1 mm
        // and ±5 mrad noise through irregular frames: mostly 1/30 s apart,
        // some a hundredth of that behind the previous one (a catching-up
        // camera loop), some after a gap of three periods.
        let g = Gains::default();
        let truth = |t: f64| (0.3 * t, 1.0 * t);
        let mut f = AlphaBeta::new(&table_pose(0.0, 0.0, 0.02, 0.0), 0.0);
        let (mut t, mut worst_p, mut worst_yaw) = (0.0, 0.0f64, 0.0f64);
        for k in 1..=600u32 {
            t += match k % 7 {
                3 => g.period_s / 100.0,
                5 => 3.0 * g.period_s,
                _ => g.period_s,
            };
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let (x, yaw) = truth(t);
            f.update(
                &table_pose(x + 0.001 * sign, 0.0, 0.02, yaw + 0.005 * sign),
                t,
                &g,
            );
            if k > 60 {
                let p = f.pose();
                worst_p = worst_p.max((p.translation.vector.x - x).abs());
                worst_yaw = worst_yaw.max(wrap_angle(yaw_of(&p) - yaw).abs());
            }
        }
        assert!(
            worst_p < 0.003 && worst_yaw < 0.015,
            "{worst_p} m, {worst_yaw} rad"
        );
    }

    #[test]
    fn the_gains_at_the_nominal_period_are_the_configured_ones() {
        let g = Gains::default();
        let (a, b) = g.at(g.period_s);
        assert!((a - g.alpha).abs() < 1e-12 && (b - g.beta).abs() < 1e-12);
        let (a, b) = g.at(g.period_s / 10.0);
        assert!(a < g.alpha && b < g.beta / 50.0);
        let (a, b) = g.at(10.0 * g.period_s);
        assert!(a > 0.99 && (b - g.beta).abs() < 1e-12);
    }

    #[test]
    fn the_gate_rejects_a_10_cm_jump_and_re_initialises_after_k_in_a_row() {
        let g = Gains::default();
        let gate = Gate::default();
        let at = table_pose(0.2, 0.1, 0.02, 0.3);
        let mut f = AlphaBeta::new(&at, 0.0);
        let t = |k: u32| f64::from(k) * g.period_s;
        for k in 1..=10 {
            assert_eq!(
                f.update_gated(&at, t(k), &g, 1.0, Some(&gate)),
                Update::Accepted
            );
        }
        // One wrong estimate 10 cm off: rejected, the state as it was.
        let jumped = table_pose(0.3, 0.1, 0.02, 0.3);
        let before = f;
        assert_eq!(
            f.update_gated(&jumped, t(11), &g, 1.0, Some(&gate)),
            Update::Rejected
        );
        assert_eq!(f.pose(), before.pose());
        assert_eq!(f.rejections(), 1);
        // The next one is where the part is: accepted, the count cleared.
        assert_eq!(
            f.update_gated(&at, t(12), &g, 1.0, Some(&gate)),
            Update::Accepted
        );
        assert_eq!(f.rejections(), 0);
        // Pushed 10 cm for good: rejected K − 1 times, then started again
        // there.
        for k in 13..13 + gate.reinit_after - 1 {
            assert_eq!(
                f.update_gated(&jumped, t(k), &g, 1.0, Some(&gate)),
                Update::Rejected
            );
            assert!((f.pose().translation.vector.x - 0.2).abs() < 1e-9);
        }
        assert_eq!(
            f.update_gated(&jumped, t(12 + gate.reinit_after), &g, 1.0, Some(&gate)),
            Update::Reinitialised
        );
        assert!((f.pose().translation.vector.x - 0.3).abs() < 1e-12);
        assert_eq!(f.rejections(), 0);
        // A yaw jump beyond 20° is gated as well; without a gate it is fused.
        let turned = table_pose(0.3, 0.1, 0.02, 0.3 + 0.5);
        let mut g2 = f;
        let k = 13 + gate.reinit_after;
        assert_eq!(
            g2.update_gated(&turned, t(k), &g, 1.0, Some(&gate)),
            Update::Rejected
        );
        assert_eq!(
            f.update_gated(&turned, t(k), &g, 1.0, None),
            Update::Accepted
        );
        assert_eq!(
            f.update_gated(&turned, t(k), &g, 1.0, None),
            Update::Ignored
        );
    }

    #[test]
    fn a_down_weighted_measurement_moves_the_filter_less() {
        let g = Gains::default();
        let start = table_pose(0.0, 0.0, 0.02, 0.0);
        let moved = table_pose(0.01, 0.0, 0.02, 0.0);
        let step = |w: f64| {
            let mut f = AlphaBeta::new(&start, 0.0);
            f.update_weighted(&moved, g.period_s, &g, w);
            f.pose().translation.vector.x
        };
        assert!((step(1.0) - 0.005).abs() < 1e-12, "α = 0.5 at full weight");
        // Weight ½: 1 − √½ of the way.
        assert!((step(0.5) - 0.01 * (1.0 - 0.5f64.sqrt())).abs() < 1e-12);
        assert!(step(0.1) < step(0.5) && step(0.1) > 0.0);
        assert!((step(f64::NAN) - step(1.0)).abs() < 1e-15);
    }

    #[test]
    fn the_gains_follow_the_cameras_own_period() {
        // A 2 Hz camera's frame half a second after the last gets the
        // nominal α with gains for its period, and almost all of the
        // residual (eight and a half 30 Hz periods) with the 30 Hz ones.
        let slow = Gains {
            period_s: 0.5,
            ..Gains::default()
        };
        let (a, _) = slow.at(0.5);
        assert!((a - 0.5).abs() < 1e-12);
        let (a, _) = Gains::default().at(0.5);
        assert!(a > 0.99);
    }

    #[test]
    fn out_of_order_measurements_are_ignored() {
        let g = Gains::default();
        let mut f = AlphaBeta::new(&table_pose(0.0, 0.0, 0.0, 0.0), 1.0);
        f.update(&table_pose(1.0, 0.0, 0.0, 0.0), 0.5, &g);
        assert_eq!(f.pose().translation.vector.x, 0.0);
    }
}
