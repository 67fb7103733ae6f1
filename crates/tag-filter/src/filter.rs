//! The second-order filter of a component pose ("The poses from consistent
//! April tags are merged using a second-order filter to reduce noise and
//! jitter"): an α-β filter on position and yaw (state: value and rate).
//!
//! Lag: for a part moving at constant velocity the α-β filter's steady-state
//! error is zero; under constant acceleration `a` it is `a T² (1 − α) / β`
//! (T the update period). With the defaults (α = 0.5, β = 0.2) and a 30 Hz
//! camera that is 2.8 mm per m/s² of acceleration. Noise on a static part
//! is attenuated (tested with alternating ±1 mm measurement noise).

use nalgebra::{Isometry3, Vector3};
use world_state::{table_pose, wrap_angle, yaw_of};

/// Filter gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Position gain α ∈ (0, 1].
    pub alpha: f64,
    /// Rate gain β ∈ (0, 2).
    pub beta: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            alpha: 0.5,
            beta: 0.2,
        }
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
        let predicted = self.p + self.v * dt;
        let residual = pose.translation.vector - predicted;
        self.p = predicted + residual * gains.alpha;
        self.v += residual * (gains.beta / dt);
        let predicted_yaw = self.yaw + self.yaw_rate * dt;
        let r = wrap_angle(yaw_of(pose) - predicted_yaw);
        self.yaw = wrap_angle(predicted_yaw + gains.alpha * r);
        self.yaw_rate += gains.beta * r / dt;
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
    fn out_of_order_measurements_are_ignored() {
        let g = Gains::default();
        let mut f = AlphaBeta::new(&table_pose(0.0, 0.0, 0.0, 0.0), 1.0);
        f.update(&table_pose(1.0, 0.0, 0.0, 0.0), 0.5, &g);
        assert_eq!(f.pose().translation.vector.x, 0.0);
    }
}
