//! The hand update of equation `eq:gradient_update` in each phase: the
//! approach (pre-grasp, descent, grasp), the carry (pre-place, rise in
//! place, lowering, release), the barrier-constrained step inside `H_i`
//! (equation `eq:ineq_const`: log barrier and fraction-to-boundary) and the
//! feasibility restoration (`docs/method.md`, *Hand update* and *Workspace
//! sets*).

use nalgebra::{Isometry3, Translation3, Vector3};
use world_state::{
    feature_pose, goal_loss_gradient, horizontal_distance_sq, pose_feature, table_pose_sin_cos,
    yaw_of, yaw_sin_cos, Feature, PlannerParams,
};

use super::{
    ComponentView, Gripper, HandCommand, HandView, Phase, Planner, SubGoal, TickOutput, WorkMemory,
};
use crate::energy::{
    achievable_goal_loss, barrier_gradient_of, contact_log_gradient, fraction_to_boundary_of,
    in_contact, reachable_goal,
};

/// Fraction-to-boundary parameter `τ`: a step may use up to 90 % of the
/// remaining slack of any workspace constraint.
const FRACTION_TO_BOUNDARY: f64 = 0.9;
/// Margin kept inside the set by the feasibility-restoration step.
const RESTORE_MARGIN: f64 = 0.005;
/// A carried part rises in place until it is within this fraction of the
/// pre-place height below it: travelling lower, it scrapes over the parts
/// around it (a plank dragged across the pegs of its neighbours).
const RISE_FRACTION: f64 = 0.2;
/// A carried part more than this below its place (m) rises in place to it
/// before it moves across: it must not slide up through what its goal
/// rests on.
const RISE_TOLERANCE: f64 = 0.005;

impl Planner {
    /// Not holding: ascend the contact surrogate toward the pre-grasp, then
    /// the grasp `grasp` ([`Self::grasp_feature`]); close the gripper on
    /// contact (`P = 1`).
    pub(super) fn approach(
        &self,
        hand: &HandView,
        hand_f: &Feature,
        c: &ComponentView,
        grasp: &Feature,
        f: f64,
    ) -> TickOutput {
        let p = &self.params;
        let mut sub_goal = SubGoal {
            component: Some(c.id),
            energy: f,
            holding: false,
            phase: Phase::Approach,
        };
        if in_contact(hand_f, grasp, p.contact_threshold) {
            sub_goal.phase = Phase::Grasp;
            return TickOutput {
                sub_goal,
                command: HandCommand {
                    target: hand.pose,
                    gripper: Gripper::Closed,
                },
            };
        }
        let aligned = horizontal_distance_sq(hand_f, grasp) < p.pregrasp_switch;
        let attractor = if aligned {
            sub_goal.phase = Phase::Descend;
            *grasp
        } else {
            let mut pre = *grasp;
            pre[2] += p.pregrasp_height;
            pre
        };
        let target = self.step_toward(hand, hand_f, &attractor);
        TickOutput {
            sub_goal,
            command: HandCommand {
                target,
                gripper: Gripper::Open,
            },
        }
    }

    /// Holding: the component follows `−t_s ∇_c ‖c̃ − ã‖²` (the `P ∇_c g`
    /// term of the per-hand gradient with `P = 1`), carried rigidly by the
    /// hand. The attractor `ã` is the goal as far as `H_i` lets this hand
    /// bring it, lifted by the pre-place height until the component is
    /// aligned above it (the mirror of the pre-grasp; a part still low rises
    /// in place first, without turning), so carried parts pass over the
    /// others instead of bulldozing them. Once aligned over a goal
    /// inside the set, `ã = c̃*` and the step is exactly `−t_s ∇_c g`.
    /// Release when placed, or when this set allows no further improvement.
    pub(super) fn carry(
        &self,
        hand: &HandView,
        c: &ComponentView,
        memory: &WorkMemory,
    ) -> TickOutput {
        let p = &self.params;
        let g = c.goal_loss();
        // Rigid grasp: the hand keeps its pose relative to the component,
        // and it is the hand that `H_i` bounds. With the part at its goal the
        // hand is at `hand_goal`; what this set lets the hand reach of that
        // bounds the part (the same as the part's own goal for a grasp at
        // its centre; a part grasped along its length may get less far).
        let grasp = c.pose.inverse() * hand.pose;
        let shift = self.grasp_shift(&grasp);
        let hand_goal = shifted(&c.goal_feature, &shift);
        let achievable = achievable_goal_loss(&self.workspace, &hand_goal, p.workspace_margin);
        let mut sub_goal = SubGoal {
            component: Some(c.id),
            // In contact: `f = g`, with the repeat cost as every sub-goal.
            energy: self.sub_goal_energy(c.id, g, 0.0, true, memory),
            holding: true,
            phase: Phase::Carry,
        };
        // Done with it: placed, or as good as this set allows (a handover,
        // `Self::done_carrying`).
        let done = self.done_carrying(g, achievable);
        // Blocked: the hand has not moved for `stall_ticks` ticks (the part
        // pressed onto one lying under its goal, or wedged): let it go there
        // rather than push forever; the part then ranks at `repeat_cost`
        // times its energy and the one in the way gets its turn.
        let done = done || memory.stalled(c.id) >= p.stall_ticks;
        if done {
            sub_goal.phase = Phase::Release;
            return TickOutput {
                sub_goal,
                command: HandCommand {
                    target: hand.pose,
                    gripper: Gripper::Open,
                },
            };
        }
        let hand_attractor = reachable_goal(&self.workspace, &hand_goal, p.workspace_margin);
        let mut attractor = shifted(&hand_attractor, &-shift);
        let rise_to = if aligned_to_place(&c.feature, &attractor, p) {
            // Aligned: straight onto the place, unless the part is below it
            // (a pin taken from the table beside the beam its goal rests
            // on): then up first, or it cuts through that beam's end and
            // shoves the beam off its goal (four-squares seed 555, gravity).
            attractor[2] - RISE_TOLERANCE
        } else {
            // Not aligned over the goal: travel at the pre-place height, and
            // while still low, rise in place first so the part leaves its
            // neighbours vertically.
            attractor[2] += p.preplace_height;
            attractor[2] - RISE_FRACTION * p.preplace_height
        };
        if c.feature[2] < rise_to {
            // Nor does it turn down there: a long beam turning at table
            // height sweeps its neighbours off their goals.
            attractor[0] = c.feature[0];
            attractor[1] = c.feature[1];
            attractor[3] = c.feature[3];
            attractor[4] = c.feature[4];
        }
        let next_c_f = c.feature - p.step_size * goal_loss_gradient(&c.feature, &attractor);
        let next_c = feature_pose(&next_c_f, &c.pose);
        let desired = next_c * grasp;
        let target = self.constrained_step(hand, &desired);
        TickOutput {
            sub_goal,
            command: HandCommand {
                target,
                gripper: Gripper::Closed,
            },
        }
    }

    /// The hand update of equation `eq:gradient_update` toward an attractor
    /// `a` in features: `h̃ + t_s σ² ∇_h log P̃ = h̃ − 2 t_s (h̃ − a)`. The
    /// `σ²` preconditioner makes `t_s` alone set the rate, as in the
    /// authors' code. Then the barrier-constrained step.
    pub(super) fn step_toward(
        &self,
        hand: &HandView,
        hand_f: &Feature,
        attractor: &Feature,
    ) -> Isometry3<f64> {
        let p = &self.params;
        let ascent = contact_log_gradient(hand_f, attractor, p.contact_scale) * p.contact_scale;
        let desired = feature_pose(&(hand_f + p.step_size * ascent), &hand.pose);
        self.constrained_step(hand, &desired)
    }

    /// Interior-point step: add the log-barrier descent direction
    /// `−t_s ∇B` to the desired translation, clip to the trust region, then
    /// apply the fraction-to-boundary rule so the hand stays inside `H_i`.
    pub(super) fn constrained_step(
        &self,
        hand: &HandView,
        desired: &Isometry3<f64>,
    ) -> Isometry3<f64> {
        let p = &self.params;
        let from = hand.pose.translation.vector;
        let at_hand = self.workspace.constraints(&from);
        let mut delta = desired.translation.vector
            - from
            - p.step_size * barrier_gradient_of(&at_hand, p.barrier_weight);
        let len = delta.norm();
        if len > p.max_translation {
            delta *= p.max_translation / len;
        }
        let alpha = fraction_to_boundary_of(
            &self.workspace,
            &at_hand,
            &from,
            &delta,
            FRACTION_TO_BOUNDARY,
        );
        let to = from + delta * alpha;
        let (sin, cos) = clamped_turn(&hand.pose, desired, self.max_turn);
        table_pose_sin_cos(to.x, to.y, to.z, sin, cos)
    }

    /// Feasibility restoration: a hand found outside its set (a workspace
    /// change, or a measurement) moves straight back in before planning.
    /// A part in the gripper stays there and stays claimed: the sub-goal
    /// says so, so no peer takes it meanwhile.
    pub(super) fn restore(
        &self,
        hand: &HandView,
        held: Option<&ComponentView>,
        memory: &WorkMemory,
    ) -> TickOutput {
        let from = hand.pose.translation.vector;
        let inside = self.workspace.project(&from, RESTORE_MARGIN);
        let mut delta = inside - from;
        let len = delta.norm();
        if len > self.params.max_translation {
            delta *= self.params.max_translation / len;
        }
        let to = from + delta;
        TickOutput {
            sub_goal: SubGoal {
                component: held.map(|c| c.id),
                energy: held.map_or(0.0, |c| {
                    self.sub_goal_energy(c.id, c.goal_loss(), 0.0, true, memory)
                }),
                holding: held.is_some(),
                phase: Phase::Recover,
            },
            command: HandCommand {
                target: world_state::table_pose(to.x, to.y, to.z, yaw_of(&hand.pose)),
                gripper: if hand.gripper_closed {
                    Gripper::Closed
                } else {
                    Gripper::Open
                },
            },
        }
    }
}

/// Whether a carried part is aligned over the place it goes to, ready to be
/// lowered: its position within `preplace_switch` (squared, m²) of it in the
/// table plane, its yaw within `pregrasp_switch` (squared feature distance
/// of `(sin ψ, cos ψ)`, about 5.7° at the default). The yaw keeps the looser
/// bound the hand's descent has: a real arm tracks the hand's yaw to a
/// degree or two, and the last degrees turn on the way down.
fn aligned_to_place(part: &Feature, place: &Feature, p: &PlannerParams) -> bool {
    let d = part - place;
    let position = d[0] * d[0] + d[1] * d[1];
    let yaw = horizontal_distance_sq(part, place) - position;
    position < p.preplace_switch && yaw < p.pregrasp_switch
}

/// `(sin, cos)` of the yaw a hand at `from` turns to on its way to `to`:
/// `to`'s, unless that is more than `max_rotation` away (given as its
/// `(sin m, cos m)`, `m ∈ [0, π]`), then `m` from `from`'s toward it, the
/// shorter way round (a half turn counts as positive, as `wrap_angle` has
/// it). The same as clamping `wrap_angle(ψ_to − ψ_from)` to `±m`, in sines
/// and cosines: the turn `(sin Δ, cos Δ)` is the complex quotient of the
/// two headings, and `|Δ| ≤ m` exactly when `cos Δ ≥ cos m`.
fn clamped_turn(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    (m_sin, m_cos): (f64, f64),
) -> (f64, f64) {
    let (s0, c0) = yaw_sin_cos(from);
    let (s1, c1) = yaw_sin_cos(to);
    let (turn_sin, turn_cos) = (s1 * c0 - c1 * s0, c1 * c0 + s1 * s0);
    if turn_cos >= m_cos {
        return (s1, c1);
    }
    let m_sin = if turn_sin >= 0.0 { m_sin } else { -m_sin };
    (s0 * m_cos + c0 * m_sin, c0 * m_cos - s0 * m_sin)
}

/// The pose `f` (features) moved by `shift` in its own frame.
pub(super) fn shifted(f: &Feature, shift: &Vector3<f64>) -> Feature {
    if shift == &Vector3::zeros() {
        return *f;
    }
    pose_feature(&(feature_pose(f, &Isometry3::identity()) * Translation3::from(*shift)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::energy::barrier_gradient;
    use crate::planner::test_support::*;
    use proptest::prelude::*;
    use world_state::ComponentId;
    use world_state::{table_pose, ArmId, ArmSpec, Workspace};

    #[test]
    fn a_part_held_below_its_place_rises_in_place_before_it_moves_across() {
        // A pin taken from the table 2.9 cm beside its goal on a beam's end
        // (aligned in the table plane, 4.2 cm below it): it goes straight up
        // to the goal's height, then across, then it is at its goal.
        let s = scenario(&[("pin", [0.042, 0.042, 0.042], [-0.484, 0.177, 0.063, 0.0])]);
        let p = Planner::for_scenario(&s.arms[0], &s);
        let start = table_pose(-0.455, 0.177, 0.021, 0.0);
        let held = ComponentView {
            held_by: Some(ArmId(0)),
            ..spec_view(&s, 0, start)
        };
        let mut h = HandView {
            pose: start,
            gripper_closed: true,
        };
        let mut c = held;
        let mut path = Vec::new();
        for _ in 0..60 {
            let out = tick(&p, &h, &[c], &[]);
            if out.sub_goal.phase == Phase::Release {
                break;
            }
            h.pose = out.command.target;
            c.pose = h.pose;
            c.feature = pose_feature(&c.pose);
            path.push(c.pose.translation.vector);
        }
        for q in &path {
            if q.z < 0.063 - RISE_TOLERANCE {
                assert!((q.x - -0.455).abs() < 1e-4, "moved across while low: {q:?}");
            }
        }
        let end = path.last().copied().unwrap_or_default();
        assert!(
            (end - Vector3::new(-0.484, 0.177, 0.063)).norm() < 0.006,
            "{end:?}"
        );
    }

    #[test]
    fn contact_closes_the_gripper_and_carry_descends_the_goal_loss() {
        let p = planner();
        let start = table_pose(0.3, 0.2, 0.021, 0.4);
        // Aligned over the goal (12 mm off), 4 mm below it (within
        // RISE_TOLERANCE; 14 mm below, it rises in place first, below).
        let goal = table_pose(0.312, 0.2, 0.025, 0.4);
        let c = view(0, start, goal, None);
        let h = HandView {
            pose: start,
            gripper_closed: false,
        };
        let out = tick(&p, &h, &[c], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Grasp);
        assert_eq!(out.command.gripper, Gripper::Closed);
        // Held and aligned over the goal: one step is −t_s (∇_c g + ∇B).
        let held = view(0, start, goal, Some(ArmId(0)));
        let h = HandView {
            pose: start,
            gripper_closed: true,
        };
        let out = tick(&p, &h, &[held], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Carry);
        assert!(out.sub_goal.holding);
        let moved = out.command.target.translation.vector - start.translation.vector;
        let from = start.translation.vector;
        let expected = -0.2 * 2.0 * (from - goal.translation.vector)
            - 0.2 * barrier_gradient(p.workspace(), &from, p.params().barrier_weight);
        assert!(
            (moved - expected).norm() < 1e-9,
            "{moved:?} vs {expected:?}"
        );
        // Aligned but 14 mm below its goal: straight up first.
        let high_goal = table_pose(0.306, 0.2, 0.035, 0.4);
        let below = view(0, start, high_goal, Some(ArmId(0)));
        let out = tick(&p, &h, &[below], &[]);
        let moved = out.command.target.translation.vector - start.translation.vector;
        assert!(moved.z > 0.002 && moved.xy().norm() < 1e-5, "{moved:?}");
        // 5 cm off (beyond preplace_switch): it rises in place first, it does
        // not slide along the table.
        let far_goal = table_pose(0.35, 0.2, 0.021, 0.4);
        let off = view(0, start, far_goal, Some(ArmId(0)));
        let out = tick(&p, &h, &[off], &[]);
        let moved = out.command.target.translation.vector - start.translation.vector;
        assert!(moved.z > 0.01 && moved.xy().norm() < 1e-5, "{moved:?}");
        // At the goal: release.
        let at_goal = view(0, goal, goal, Some(ArmId(0)));
        let out = tick(
            &p,
            &HandView {
                pose: goal,
                gripper_closed: true,
            },
            &[at_goal],
            &[],
        );
        assert_eq!(out.sub_goal.phase, Phase::Release);
        assert_eq!(out.command.gripper, Gripper::Open);
    }

    #[test]
    fn approach_goes_through_the_pregrasp_then_descends() {
        let p = planner();
        let c = view(
            0,
            table_pose(0.5, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            None,
        );
        let far = tick(&p, &hand(-0.5, 0.0, 0.021), &[c], &[]);
        assert_eq!(far.sub_goal.phase, Phase::Approach);
        assert!(
            far.command.target.translation.vector.z > 0.021,
            "rises toward the pre-grasp"
        );
        let above = tick(&p, &hand(0.5, 0.0, 0.181), &[c], &[]);
        assert_eq!(above.sub_goal.phase, Phase::Descend);
        assert!(above.command.target.translation.vector.z < 0.181);
    }

    #[test]
    fn a_hand_outside_its_set_moves_back_in() {
        let p = planner();
        let out = tick(&p, &hand(1.5, 0.0, 0.2), &[], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Recover);
        assert!(out.command.target.translation.vector.x < 1.5);
        assert!(!out.sub_goal.holding);
        assert_eq!(out.command.gripper, Gripper::Open);
    }

    #[test]
    fn a_hand_carrying_a_part_outside_its_set_moves_back_in_and_keeps_its_claim() {
        let p = planner();
        let carrying = HandView {
            pose: table_pose(1.5, 0.0, 0.1, 0.0),
            gripper_closed: true,
        };
        let held = view(
            3,
            table_pose(1.5, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            Some(ArmId(0)),
        );
        let out = tick(&p, &carrying, &[held], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Recover);
        assert!(out.sub_goal.holding);
        assert_eq!(out.sub_goal.component, Some(ComponentId(3)));
        assert!(out.sub_goal.energy > 0.0);
        assert_eq!(out.command.gripper, Gripper::Closed);
        assert!(out.command.target.translation.vector.x < 1.5);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// The log barrier with the fraction-to-boundary rule keeps a hand
        /// inside its set whatever it is drawn toward.
        #[test]
        fn barrier_keeps_random_hands_inside_their_sets(
            lo in prop::array::uniform3(-1.0..-0.05f64),
            size in prop::array::uniform3(0.2..1.5f64),
            start in prop::array::uniform3(0.05..0.95f64),
            targets in prop::collection::vec((prop::array::uniform3(-3.0..3.0f64), -3.0..3.0f64, any::<bool>()), 1..6),
            reach in prop::option::of(0.3..2.0f64),
        ) {
            let min = Vector3::from(lo);
            let max = min + Vector3::from(size);
            let mut ws = Workspace::boxed(min, max);
            let centre = (min + max) / 2.0;
            if let Some(r) = reach {
                ws.reach = Some(world_state::Reach { base: centre, radius: r });
            }
            let spec = ArmSpec { id: ArmId(0), name: "a".into(), home: table_pose(centre.x, centre.y, centre.z, 0.0), workspace: ws, reachable: ws, mount: None };
            let p = Planner::new(&spec, PlannerParams::default());
            let s = Vector3::from(start);
            let mut pos = min + (max - min).component_mul(&s);
            if !ws.contains(&pos, 1e-6) {
                pos = ws.project(&pos, 0.01);
            }
            let mut h = HandView { pose: table_pose(pos.x, pos.y, pos.z, 0.0), gripper_closed: false };
            for (k, (t, yaw, held)) in targets.iter().enumerate() {
                let goal = table_pose(t[0], t[1], t[2].abs(), *yaw);
                for _ in 0..40 {
                    let comp = if *held {
                        h.gripper_closed = true;
                        view(0, h.pose, goal, Some(ArmId(0)))
                    } else {
                        h.gripper_closed = false;
                        view(u16::try_from(k).unwrap_or(0), table_pose(t[0], t[1], t[2].abs(), *yaw), table_pose(0.0, 0.0, 0.02, 0.0), None)
                    };
                    let out = tick(&p, &h, &[comp], &[]);
                    let next = out.command.target.translation.vector;
                    prop_assert!(ws.min_slack(&next) > 0.0, "left the set: slack {}", ws.min_slack(&next));
                    h.pose = out.command.target;
                }
            }
        }
    }
}
