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

use nalgebra::{Isometry3, Vector3};
use world_state::{table_pose, wrap_angle, yaw_of};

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
        }
    }

    /// Fuse a measurement taken at `stamp_s`. Measurements older than the
    /// state are ignored (out-of-order delivery).
    pub fn update(&mut self, pose: &Isometry3<f64>, stamp_s: f64, gains: &Gains) {
        let dt = stamp_s - self.stamp_s;
        if dt <= 0.0 {
            return;
        }
        let (alpha, beta) = gains.at(dt);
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
    fn out_of_order_measurements_are_ignored() {
        let g = Gains::default();
        let mut f = AlphaBeta::new(&table_pose(0.0, 0.0, 0.0, 0.0), 1.0);
        f.update(&table_pose(1.0, 0.0, 0.0, 0.0), 0.5, &g);
        assert_eq!(f.pose().translation.vector.x, 0.0);
    }
}
