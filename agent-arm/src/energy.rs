//! The per-hand, per-component energy and its pieces (section "Augmenting The
//! Energy Function" and "Bimanual Assembly"). Every function here is pure math
//! over universal-joint features; `docs/method.md` explains each choice.

use nalgebra::Vector3;
use world_state::{feature_distance_sq, Constraints, Feature, Workspace};

/// Hard contact test of equation `eq:contact_dynamics`:
/// `P(h_i, c_n) = 1` iff `‖c̃_n − h̃_i‖²₂ < ε`. It decides grasping.
#[must_use]
pub fn in_contact(hand: &Feature, grasp: &Feature, epsilon: f64) -> bool {
    feature_distance_sq(hand, grasp) < epsilon
}

/// Smooth surrogate of the contact pseudo-probability,
/// `P̃(h, c) = exp(−‖h̃ − c̃‖² / σ²)`. Unnormalised, as the paper allows
/// ("pseudo-probabilities that do not integrate to one").
#[must_use]
pub fn contact_surrogate(hand: &Feature, attractor: &Feature, sigma2: f64) -> f64 {
    (-feature_distance_sq(hand, attractor) / sigma2).exp()
}

/// `∇_h log P̃(h, c)` with the stop-gradient on the component of equation
/// `eq:contact_dynamics`: only the hand receives a gradient,
/// `−2 (h̃ − c̃) / σ²`. Ascending it draws the hand toward the component.
#[must_use]
pub fn contact_log_gradient(hand: &Feature, attractor: &Feature, sigma2: f64) -> Feature {
    -2.0 * (hand - attractor) / sigma2
}

/// Per-hand energy `f^(n)_c` used for the selection of equation `eq:cost`.
///
/// The paper writes `f = P g`. With the 0/1 contact of `eq:contact_dynamics`
/// that is `g` in contact and zero (excluded as "not a non-zero magnitude")
/// otherwise; read literally with a smooth `P` the argmin would favour the
/// components the hand is *farthest* from. We take the energy of the contact
/// event as `−log P̃`, so `f = g · exp(‖h̃ − c̃‖²/σ²) = g / P̃`: it is exactly
/// `g` in contact (`P = 1`), and out of contact it ranks components by how
/// close they are to their goal (the paper's "closest to its desired
/// location") and how close they are to the hand.
#[must_use]
pub fn energy(goal_loss: f64, hand_distance_sq: f64, in_contact: bool, sigma2: f64) -> f64 {
    if in_contact {
        goal_loss
    } else {
        goal_loss * (hand_distance_sq / sigma2).exp()
    }
}

/// Log-barrier value `B(p) = −μ Σ_k log s_k(p)` of the workspace constraints
/// (interior-point absorption of `eq:ineq_const`); `+∞` outside the set.
#[must_use]
pub fn barrier(workspace: &Workspace, p: &Vector3<f64>, mu: f64) -> f64 {
    let mut value = 0.0;
    workspace.for_each_constraint(p, |s, _| {
        value += if s > 0.0 { -mu * s.ln() } else { f64::INFINITY };
    });
    value
}

/// Gradient of [`barrier`]: `∇B(p) = −μ Σ_k ∇s_k / s_k`.
#[must_use]
pub fn barrier_gradient(workspace: &Workspace, p: &Vector3<f64>, mu: f64) -> Vector3<f64> {
    barrier_gradient_of(&workspace.constraints(p), mu)
}

/// [`barrier_gradient`] from the constraints at the point, evaluated once.
/// The box faces' gradients are `±e_axis`, so their terms go straight to
/// their axis.
#[must_use]
pub fn barrier_gradient_of(constraints: &Constraints, mu: f64) -> Vector3<f64> {
    let faces = constraints.box_slacks();
    let mut grad = Vector3::zeros();
    for axis in 0..3 {
        grad[axis] -= mu / faces[2 * axis].max(f64::MIN_POSITIVE);
        grad[axis] += mu / faces[2 * axis + 1].max(f64::MIN_POSITIVE);
    }
    if let Some((s, ds)) = constraints.reach() {
        grad -= ds * (mu / s.max(f64::MIN_POSITIVE));
    }
    grad
}

/// Fraction-to-boundary rule of interior-point methods: the largest
/// `α ∈ (0, 1]` with `s_k(p + αΔ) ≥ (1 − τ) s_k(p)` for every constraint.
/// Linear slacks are handled exactly, the (concave) reach slack by
/// backtracking, so the hand never leaves the set.
#[must_use]
pub fn fraction_to_boundary(
    workspace: &Workspace,
    p: &Vector3<f64>,
    delta: &Vector3<f64>,
    tau: f64,
) -> f64 {
    fraction_to_boundary_of(workspace, &workspace.constraints(p), p, delta, tau)
}

/// [`fraction_to_boundary`] with the constraints at `p` evaluated once
/// ([`Workspace::constraints`]).
#[must_use]
pub fn fraction_to_boundary_of(
    workspace: &Workspace,
    at_p: &Constraints,
    p: &Vector3<f64>,
    delta: &Vector3<f64>,
    tau: f64,
) -> f64 {
    let mut alpha: f64 = 1.0;
    let faces = at_p.box_slacks();
    for axis in 0..3 {
        // The lower face's slack falls at rate `Δ_axis`, the upper's at `−Δ_axis`.
        let d = delta[axis];
        if d < 0.0 {
            alpha = alpha.min(tau * faces[2 * axis] / -d);
        }
        if d > 0.0 {
            alpha = alpha.min(tau * faces[2 * axis + 1] / d);
        }
    }
    if let Some((s, ds)) = at_p.reach() {
        let rate = ds.dot(delta);
        if rate < 0.0 {
            alpha = alpha.min(tau * s / -rate);
        }
    }
    let before = at_p.slacks();
    let floor_ok = |a: f64| {
        let after = workspace.slacks(&(p + delta * a));
        before
            .iter()
            .zip(after.iter())
            .all(|(s0, s)| *s >= (1.0 - tau) * s0)
    };
    let mut tries = 0;
    while !floor_ok(alpha) && tries < 60 {
        alpha *= 0.5;
        tries += 1;
    }
    if tries == 60 {
        0.0
    } else {
        alpha
    }
}

/// The goal as far as this hand can bring it: the goal position projected
/// onto the workspace shrunk by `margin`, with the goal's orientation.
#[must_use]
pub fn reachable_goal(workspace: &Workspace, goal: &Feature, margin: f64) -> Feature {
    let goal_p = Vector3::new(goal[0], goal[1], goal[2]);
    if workspace.contains(&goal_p, margin) {
        return *goal;
    }
    let q = workspace.project(&goal_p, margin);
    Feature::new(q.x, q.y, q.z, goal[3], goal[4])
}

/// The smallest goal loss this hand can bring a component to while staying
/// in its workspace: the goal position projected onto the set shrunk by
/// `margin` (orientation is always reachable on a table). A component whose
/// goal lies outside the set can be improved only up to this value; that is
/// where it is released for the other arm ("handovers emerge").
#[must_use]
pub fn achievable_goal_loss(workspace: &Workspace, goal: &Feature, margin: f64) -> f64 {
    let goal_p = Vector3::new(goal[0], goal[1], goal[2]);
    if workspace.contains(&goal_p, margin) {
        return 0.0;
    }
    (workspace.project(&goal_p, margin) - goal_p).norm_squared()
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::{Reach, FEATURE_DIM};

    fn ws() -> Workspace {
        Workspace {
            min: Vector3::new(-1.0, -0.5, 0.0),
            max: Vector3::new(1.0, 1.0, 0.6),
            reach: Some(Reach {
                base: Vector3::new(0.0, 1.2, 0.0),
                radius: 1.6,
            }),
        }
    }

    #[test]
    fn contact_log_gradient_matches_finite_differences() {
        let h = Feature::new(0.3, 0.2, 0.2, 0.6, 0.8);
        let c = Feature::new(-0.1, 0.5, 0.04, 0.0, 1.0);
        let sigma2 = 0.7;
        let analytic = contact_log_gradient(&h, &c, sigma2);
        let step = 1e-6;
        for k in 0..FEATURE_DIM {
            let (mut plus, mut minus) = (h, h);
            plus[k] += step;
            minus[k] -= step;
            let fd = (contact_surrogate(&plus, &c, sigma2).ln()
                - contact_surrogate(&minus, &c, sigma2).ln())
                / (2.0 * step);
            assert!(
                (fd - analytic[k]).abs() < 1e-6,
                "{k}: {fd} vs {}",
                analytic[k]
            );
        }
    }

    #[test]
    fn barrier_gradient_matches_finite_differences() {
        let w = ws();
        let p = Vector3::new(0.4, 0.3, 0.1);
        let mu = 1e-3;
        let analytic = barrier_gradient(&w, &p, mu);
        let step = 1e-7;
        for k in 0..3 {
            let (mut plus, mut minus) = (p, p);
            plus[k] += step;
            minus[k] -= step;
            let fd = (barrier(&w, &plus, mu) - barrier(&w, &minus, mu)) / (2.0 * step);
            assert!(
                (fd - analytic[k]).abs() < 1e-6,
                "{k}: {fd} vs {}",
                analytic[k]
            );
        }
    }

    #[test]
    fn energy_is_goal_loss_in_contact_and_grows_with_distance() {
        assert_eq!(energy(0.5, 0.0, true, 1.0), 0.5);
        assert!(energy(0.5, 0.2, false, 1.0) > energy(0.5, 0.1, false, 1.0));
        assert!(energy(0.2, 0.1, false, 1.0) < energy(0.5, 0.1, false, 1.0));
    }

    #[test]
    fn fraction_to_boundary_keeps_points_inside() {
        let w = ws();
        let p = Vector3::new(0.9, 0.9, 0.3);
        let delta = Vector3::new(1.0, 1.0, 0.0);
        let a = fraction_to_boundary(&w, &p, &delta, 0.9);
        assert!(a > 0.0 && a < 1.0);
        assert!(w.min_slack(&(p + delta * a)) > 0.0);
    }

    #[test]
    fn achievable_loss_is_zero_inside_and_distance_outside() {
        let w = Workspace::boxed(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(1.0, 0.0, 1.0));
        let inside = Feature::new(0.0, -0.5, 0.04, 0.0, 1.0);
        assert_eq!(achievable_goal_loss(&w, &inside, 0.02), 0.0);
        let outside = Feature::new(0.0, 0.5, 0.04, 0.0, 1.0);
        assert!((achievable_goal_loss(&w, &outside, 0.02) - 0.52f64.powi(2)).abs() < 1e-12);
    }
}
