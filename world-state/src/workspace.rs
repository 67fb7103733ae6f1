//! Workspace sets `H_i` (section "Bimanual Assembly"): the geometric set each
//! hand must stay inside, written as inequality constraints `f_h(h) ≤ 0`
//! (equation `eq:ineq_const`). Here every constraint is given by its *slack*
//! `s_k(p) = −f_h,k(p)`, positive strictly inside the set.
//!
//! A set is an axis-aligned box, optionally intersected with a reach ball
//! around the arm's base. Both are convex, so the log barrier over them is
//! convex and the projection used for "how far can I move this component"
//! is well defined.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Most constraints a workspace has: six box faces and one reach ball.
pub const MAX_CONSTRAINTS: usize = 7;

/// The slacks of every constraint at one point (see [`Workspace::slacks`]).
#[derive(Debug, Clone, Copy)]
pub struct Slacks {
    values: [f64; MAX_CONSTRAINTS],
    len: usize,
}

impl Slacks {
    /// The slacks as a slice.
    #[must_use]
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }

    /// Iterate over the slacks.
    pub fn iter(&self) -> std::slice::Iter<'_, f64> {
        self.as_slice().iter()
    }
}

/// Every constraint of a set at one point ([`Workspace::constraints`]):
/// the slacks `s_k(p)` of [`Slacks`] with their gradients `∇s_k`, `±e_axis`
/// for the box faces and the unit vector toward the base for the reach
/// ball.
#[derive(Debug, Clone, Copy)]
pub struct Constraints {
    slacks: Slacks,
    reach_gradient: Vector3<f64>,
}

impl Constraints {
    /// The slacks, in the order of [`Workspace::for_each_constraint`].
    #[must_use]
    pub fn slacks(&self) -> &Slacks {
        &self.slacks
    }

    /// The slacks of the box faces, `[x − min_x, max_x − x, y − min_y, …]`.
    #[must_use]
    pub fn box_slacks(&self) -> [f64; 6] {
        let v = &self.slacks.values;
        [v[0], v[1], v[2], v[3], v[4], v[5]]
    }

    /// The reach ball's slack and gradient, if the set has one.
    #[must_use]
    pub fn reach(&self) -> Option<(f64, Vector3<f64>)> {
        (self.slacks.len == MAX_CONSTRAINTS).then(|| (self.slacks.values[6], self.reach_gradient))
    }

    /// Calls `f(slack, ∇slack)` for every constraint, in order.
    pub fn for_each(&self, mut f: impl FnMut(f64, Vector3<f64>)) {
        for (k, s) in self.box_slacks().into_iter().enumerate() {
            let mut e = Vector3::zeros();
            e[k / 2] = if k % 2 == 0 { 1.0 } else { -1.0 };
            f(s, e);
        }
        if let Some((s, gradient)) = self.reach() {
            f(s, gradient);
        }
    }
}

/// A reach ball: points within `radius` of `base`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reach {
    /// Centre of the ball (the arm's shoulder), m.
    pub base: Vector3<f64>,
    /// Radius, m.
    pub radius: f64,
}

/// A convex workspace set for one hand's position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    /// Lower corner of the box, m.
    pub min: Vector3<f64>,
    /// Upper corner of the box, m.
    pub max: Vector3<f64>,
    /// Optional reach ball intersected with the box.
    pub reach: Option<Reach>,
}

/// Why a workspace is not a usable set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorkspaceError {
    /// A bound is NaN or infinite.
    #[error("bounds must be finite numbers")]
    NotFinite,
    /// `min` is not strictly below `max` on some axis.
    #[error("min must be strictly below max on every axis (axis {axis})")]
    EmptyBox {
        /// The offending axis, 0 = x.
        axis: usize,
    },
    /// The reach radius is not positive.
    #[error("reach radius must be positive")]
    BadRadius,
    /// The reach ball does not meet the box interior.
    #[error("the reach ball does not intersect the box")]
    Disjoint,
}

impl Workspace {
    /// An axis-aligned box without a reach ball.
    #[must_use]
    pub fn boxed(min: Vector3<f64>, max: Vector3<f64>) -> Self {
        Self {
            min,
            max,
            reach: None,
        }
    }

    /// Check that this is a non-empty set with finite bounds.
    ///
    /// # Errors
    /// A [`WorkspaceError`] naming what is wrong.
    pub fn validate(&self) -> Result<(), WorkspaceError> {
        let finite = self
            .min
            .iter()
            .chain(self.max.iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(WorkspaceError::NotFinite);
        }
        for axis in 0..3 {
            if self.min[axis] >= self.max[axis] {
                return Err(WorkspaceError::EmptyBox { axis });
            }
        }
        if let Some(reach) = &self.reach {
            if !reach.base.iter().all(|v| v.is_finite()) || !reach.radius.is_finite() {
                return Err(WorkspaceError::NotFinite);
            }
            if reach.radius <= 0.0 {
                return Err(WorkspaceError::BadRadius);
            }
            let nearest = reach.base.sup(&self.min).inf(&self.max);
            if (nearest - reach.base).norm() >= reach.radius {
                return Err(WorkspaceError::Disjoint);
            }
        }
        Ok(())
    }

    /// Calls `f(slack, ∇slack)` for every constraint of the set at `p`.
    /// Slacks are distances in metres, positive inside.
    pub fn for_each_constraint(&self, p: &Vector3<f64>, f: impl FnMut(f64, Vector3<f64>)) {
        self.constraints(p).for_each(f);
    }

    /// Every constraint of the set at `p`, slacks and gradients, computed
    /// once: the interior-point step reads them three times (the barrier
    /// gradient, the fraction to the boundary, the floor test).
    #[must_use]
    pub fn constraints(&self, p: &Vector3<f64>) -> Constraints {
        let (slacks, reach_gradient) = self.evaluate::<true>(p);
        Constraints {
            slacks,
            reach_gradient,
        }
    }

    /// All slacks at `p`, in the order of [`Workspace::for_each_constraint`],
    /// without allocating.
    #[must_use]
    pub fn slacks(&self, p: &Vector3<f64>) -> Slacks {
        self.evaluate::<false>(p).0
    }

    /// The slacks at `p` and, with `GRADIENT`, the reach slack's gradient
    /// (zero without it): the one definition of both.
    #[inline(always)]
    fn evaluate<const GRADIENT: bool>(&self, p: &Vector3<f64>) -> (Slacks, Vector3<f64>) {
        let mut values = [0.0; MAX_CONSTRAINTS];
        for axis in 0..3 {
            values[2 * axis] = p[axis] - self.min[axis];
            values[2 * axis + 1] = self.max[axis] - p[axis];
        }
        let mut gradient = Vector3::zeros();
        let len = match &self.reach {
            Some(reach) => {
                let d = p - reach.base;
                let n = d.norm();
                values[6] = reach.radius - n;
                if GRADIENT && n > 1e-12 {
                    gradient = -d / n;
                }
                7
            }
            None => 6,
        };
        (Slacks { values, len }, gradient)
    }

    /// The smallest slack at `p`: positive strictly inside, negative outside.
    /// (The slacks of [`Workspace::for_each_constraint`] without their
    /// gradients: every planner tick asks it of each part.)
    #[must_use]
    pub fn min_slack(&self, p: &Vector3<f64>) -> f64 {
        self.slacks(p)
            .iter()
            .fold(f64::INFINITY, |least, s| least.min(*s))
    }

    /// Whether `p` lies inside the set shrunk by `margin` metres.
    #[must_use]
    pub fn contains(&self, p: &Vector3<f64>, margin: f64) -> bool {
        self.min_slack(p) >= margin
    }

    /// The point of the set shrunk by `margin` closest to `p` (Euclidean
    /// projection onto a convex set; Dykstra's algorithm for box ∩ ball).
    #[must_use]
    pub fn project(&self, p: &Vector3<f64>, margin: f64) -> Vector3<f64> {
        let lo = self.min.add_scalar(margin);
        let hi = self.max.add_scalar(-margin);
        let clamp = |q: &Vector3<f64>| q.sup(&lo).inf(&hi);
        let Some(reach) = self.reach else {
            return clamp(p);
        };
        let radius = (reach.radius - margin).max(0.0);
        let ball = |q: &Vector3<f64>| {
            let d = q - reach.base;
            let n = d.norm();
            if n <= radius {
                *q
            } else {
                reach.base + d * (radius / n)
            }
        };
        let first = clamp(p);
        if (first - reach.base).norm() <= radius {
            return first;
        }
        // Dykstra's alternating projections converge to the exact projection
        // onto the intersection; 64 rounds are far below a micrometre here.
        let (mut x, mut p_inc, mut q_inc) = (*p, Vector3::zeros(), Vector3::zeros());
        for _ in 0..64 {
            let y = clamp(&(x + p_inc));
            p_inc = x + p_inc - y;
            x = ball(&(y + q_inc));
            q_inc = y + q_inc - x;
        }
        clamp(&x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ws() -> Workspace {
        Workspace {
            min: Vector3::new(-1.0, -1.0, 0.0),
            max: Vector3::new(1.0, 1.0, 0.5),
            reach: Some(Reach {
                base: Vector3::new(0.0, -1.2, 0.0),
                radius: 1.5,
            }),
        }
    }

    #[test]
    fn validation_rejects_empty_and_disjoint_sets() {
        let mut w = ws();
        assert_eq!(w.validate(), Ok(()));
        w.max.x = -2.0;
        assert_eq!(w.validate(), Err(WorkspaceError::EmptyBox { axis: 0 }));
        let mut w = ws();
        w.reach = Some(Reach {
            base: Vector3::new(5.0, 5.0, 5.0),
            radius: 1.0,
        });
        assert_eq!(w.validate(), Err(WorkspaceError::Disjoint));
        let mut w = ws();
        w.min.y = f64::NAN;
        assert_eq!(w.validate(), Err(WorkspaceError::NotFinite));
    }

    #[test]
    fn constraint_gradients_match_finite_differences() {
        let w = ws();
        let p = Vector3::new(0.2, 0.1, 0.3);
        let mut analytic = Vec::new();
        w.for_each_constraint(&p, |s, g| analytic.push((s, g)));
        let h = 1e-6;
        for axis in 0..3 {
            let mut plus = p;
            let mut minus = p;
            plus[axis] += h;
            minus[axis] -= h;
            let (mut sp, mut sm) = (Vec::new(), Vec::new());
            w.for_each_constraint(&plus, |s, _| sp.push(s));
            w.for_each_constraint(&minus, |s, _| sm.push(s));
            for k in 0..analytic.len() {
                let fd = (sp[k] - sm[k]) / (2.0 * h);
                assert!((fd - analytic[k].1[axis]).abs() < 1e-6);
            }
        }
    }

    proptest! {
        #[test]
        fn projection_lands_inside_and_is_idempotent(x in -3.0..3.0f64, y in -3.0..3.0f64, z in -1.0..2.0f64) {
            let w = ws();
            let p = Vector3::new(x, y, z);
            let q = w.project(&p, 0.02);
            prop_assert!(w.min_slack(&q) >= 0.02 - 1e-6, "slack {}", w.min_slack(&q));
            let q2 = w.project(&q, 0.02);
            prop_assert!((q2 - q).norm() < 1e-6);
            if w.contains(&p, 0.02) {
                prop_assert!((q - p).norm() < 1e-12);
            }
        }
    }
}
