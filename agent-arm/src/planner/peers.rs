//! The peer rules: what an arm knows of the others is their published
//! sub-goals ([`PeerSubGoal`]). The decentralised
//! conflict rule ([`peer_has_priority`]) compares published energies; the
//! arm's own claim on a part is its published energy once it published it
//! (`Planner::claim`); the giving side of a handover is a rule (the
//! re-pick hysteresis `Planner::improvable` and the release within
//! `√ε_g` of what the set allows); an arm whose peers are gone takes over
//! their sets ([`takeover_workspace`]). `docs/method.md`, *Handovers emerge
//! from the sets* and *Decentralised conflicts*.

use world_state::{ArmId, ArmSpec, ComponentId, Feature, Workspace};

use super::select::needs_work;
use super::{PeerSubGoal, Planner};
use crate::energy::achievable_goal_loss;

/// The workspace set of an arm some of whose peers have stopped (killed,
/// hung, cut off): its assigned set `H_i` grown to cover the assigned sets
/// of the `gone` arms, as far as it can physically reach, so the survivors
/// take over the work of the dead. The set stays convex, as the barrier
/// needs: the bounding box of the assigned boxes, cut to the reachable box,
/// with the reachable set's reach ball. Several survivors may grow over the
/// same region; the conflict rule shares it. With no peer gone it is `H_i`;
/// an arm with no peer left at all works in its whole reachable set (the
/// caller's choice, `docs/method.md`). Falls back to the reachable set if
/// the grown box does not meet the reach ball.
#[must_use]
pub fn takeover_workspace(arm: &ArmSpec, gone: &[&ArmSpec]) -> Workspace {
    if gone.is_empty() {
        return arm.workspace;
    }
    let (mut lo, mut hi) = (arm.workspace.min, arm.workspace.max);
    for peer in gone {
        lo = lo.inf(&peer.workspace.min);
        hi = hi.sup(&peer.workspace.max);
    }
    let grown = Workspace {
        min: lo.sup(&arm.reachable.min),
        max: hi.inf(&arm.reachable.max),
        reach: arm.reachable.reach,
    };
    if grown.validate().is_ok() {
        grown
    } else {
        arm.reachable
    }
}

/// The decentralised conflict rule, from published values alone: a peer
/// keeps component `n` over me when it holds `n`, or when it targets `n`
/// with a lower energy than my claim, or an equal energy and a lower arm id.
/// My claim is my own published energy for `n` when I published `n` (so two
/// incumbents compare the same pair of published numbers and agree), else
/// my current energy (a newcomer must beat the incumbent's published value).
#[must_use]
pub fn peer_has_priority(
    peer: &PeerSubGoal,
    component: ComponentId,
    my_energy: f64,
    me: ArmId,
) -> bool {
    if peer.component != Some(component) {
        return false;
    }
    if peer.holding {
        return true;
    }
    if !peer.energy.is_finite() {
        return false;
    }
    peer.energy < my_energy || (peer.energy == my_energy && peer.arm < me)
}

impl Planner {
    /// My claim on `c`, what the peers see of me: my published energy if I
    /// already published `c` (so two incumbents compare the same pair of
    /// published numbers), else `current`, my energy now (a newcomer must
    /// beat the incumbent's published value).
    pub(super) fn claim(
        &self,
        c: ComponentId,
        current: f64,
        published: Option<&PeerSubGoal>,
    ) -> f64 {
        match published {
            Some(mine) if mine.component == Some(c) && mine.energy.is_finite() => mine.energy,
            _ => current,
        }
    }

    /// Whether a peer has priority over my `claim` on `c`
    /// ([`peer_has_priority`]).
    pub(super) fn outranked(&self, c: ComponentId, claim: f64, peers: &[PeerSubGoal]) -> bool {
        peers
            .iter()
            .any(|peer| peer.arm != self.arm && peer_has_priority(peer, c, claim, self.arm))
    }

    /// Whether this hand can still improve a free component with goal loss
    /// `g`. With the goal inside `H_i`: whenever it is above `threshold`
    /// (`ε_g`, or the release threshold for a part I work on). With the
    /// goal outside: only when the component is more than
    /// `handover_tolerance` (m) farther from its goal than this hand can bring
    /// it, so a part left at the boundary for the other arm is not picked
    /// up again for a marginal gain (that would fight the other arm).
    pub(super) fn improvable(&self, g: f64, goal: &Feature, threshold: f64) -> bool {
        let p = &self.params;
        let achievable = achievable_goal_loss(&self.workspace, goal, p.workspace_margin);
        if achievable <= 0.0 {
            return g > threshold;
        }
        g.sqrt() - achievable.sqrt() > p.handover_tolerance
    }

    /// The release rule of a carry, the giving side of a handover: with the
    /// goal inside `H_i` (`achievable` zero), placed to the release
    /// threshold (tighter than `ε_g`, so noise cannot unplace it at once);
    /// with the goal outside, placed, or within `√ε_g` (in distance) of the
    /// best this set allows (`achievable`, [`achievable_goal_loss`]).
    pub(super) fn done_carrying(&self, g: f64, achievable: f64) -> bool {
        let p = &self.params;
        if achievable <= 0.0 {
            !needs_work(g, p.release_threshold)
        } else {
            !needs_work(g, p.goal_threshold)
                || g.sqrt() <= achievable.sqrt() + p.goal_threshold.sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::test_support::*;
    use crate::planner::{ComponentView, Gripper, HandView, Phase, TickInput, WorkMemory};
    use nalgebra::Vector3;
    use world_state::{table_pose, PlannerParams};

    #[test]
    fn survivors_grow_over_the_assigned_sets_of_the_gone_as_far_as_they_reach() {
        // Three slices of a table along x; every arm reaches all of it.
        let reach = Workspace::boxed(Vector3::new(-1.3, -0.9, 0.0), Vector3::new(1.3, 0.9, 0.5));
        let slice = |id: u16, x0: f64, x1: f64| ArmSpec {
            reachable: reach,
            ..arm(id, [x0, -0.9, 0.0], [x1, 0.9, 0.5])
        };
        let (west, middle, east) = (
            slice(0, -1.3, -0.25),
            slice(1, -0.55, 0.55),
            slice(2, 0.25, 1.3),
        );
        assert_eq!(takeover_workspace(&west, &[]), west.workspace);
        let grown = takeover_workspace(&west, &[&middle]);
        assert_eq!(grown.min, Vector3::new(-1.3, -0.9, 0.0));
        assert_eq!(grown.max, Vector3::new(0.55, 0.9, 0.5));
        let grown = takeover_workspace(&east, &[&middle]);
        assert_eq!(grown.min, Vector3::new(-0.55, -0.9, 0.0));
        // Cut to what the arm reaches.
        let short = ArmSpec {
            reachable: Workspace::boxed(Vector3::new(-1.3, -0.9, 0.0), Vector3::new(0.1, 0.9, 0.5)),
            ..west.clone()
        };
        assert_eq!(takeover_workspace(&short, &[&middle, &east]).max.x, 0.1);
    }

    #[test]
    fn a_part_grasped_off_centre_goes_as_far_as_the_hand_may_and_is_let_go_there() {
        // The set ends at x = 0.5; the beam's goal (centre x = 0.45) lies
        // inside it, but held 0.1 m ahead of its centre the hand would be
        // at 0.55 with the beam placed. It is let go once the hand is at the
        // boundary shrunk by the margin: centre at 0.5 − 0.02 − 0.1.
        let mut s = scenario(&[("beam", [0.3, 0.042, 0.042], [0.45, 0.0, 0.021, 0.0])]);
        s.arms[0].workspace =
            Workspace::boxed(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(0.5, 1.0, 0.6));
        let p = Planner::for_scenario(&s.arms[0], &s);
        let start = table_pose(0.0, 0.0, 0.021, 0.0);
        let held = ComponentView {
            held_by: Some(ArmId(0)),
            ..spec_view(&s, 0, start)
        };
        let h = HandView {
            pose: table_pose(0.1, 0.0, 0.021, 0.0),
            gripper_closed: true,
        };
        let (_, at, comps) = drive(&p, h, vec![held], Phase::Release);
        // Within √ε_g of the 0.07 m that is the best the hand allows, as
        // any handover ([`Planner::carry`]), and never beyond that.
        let centre = comps[0].pose.translation.vector;
        let to_goal = (centre - Vector3::new(0.45, 0.0, 0.021)).norm();
        assert!(
            to_goal <= 0.07 + s.planner.goal_threshold.sqrt() + 1e-3,
            "{centre:?}"
        );
        assert!(centre.x <= 0.38 + 1e-3, "{centre:?}");
        assert!(at.pose.translation.vector.x <= 0.5);
    }

    #[test]
    fn never_picks_a_component_another_arm_holds() {
        let p = planner();
        let c = view(
            0,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            Some(ArmId(1)),
        );
        let out = tick(&p, &hand(0.2, 0.0, 0.021), &[c], &[]);
        assert_eq!(out.sub_goal.component, None);
        assert_eq!(out.command.gripper, Gripper::Open);
    }

    #[test]
    fn conflict_rule_is_decided_by_published_values() {
        let p = planner();
        let a = view(
            0,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            None,
        );
        let b = view(
            1,
            table_pose(-0.6, 0.6, 0.021, 0.0),
            table_pose(-0.2, 0.4, 0.021, 0.0),
            None,
        );
        let h = hand(0.2, 0.0, 0.2);
        let alone = tick(&p, &h, &[a, b], &[]);
        assert_eq!(alone.sub_goal.component, Some(ComponentId(0)));
        let mine = alone.sub_goal.energy;
        let peer = |energy: f64, holding: bool, arm: u16| PeerSubGoal {
            arm: ArmId(arm),
            component: Some(ComponentId(0)),
            energy,
            holding,
        };
        // A peer with a lower energy keeps it; with a higher one it yields.
        assert_eq!(
            tick(&p, &h, &[a, b], &[peer(mine * 0.5, false, 1)])
                .sub_goal
                .component,
            Some(ComponentId(1))
        );
        assert_eq!(
            tick(&p, &h, &[a, b], &[peer(mine * 2.0, false, 1)])
                .sub_goal
                .component,
            Some(ComponentId(0))
        );
        // A holding peer always keeps it.
        assert_eq!(
            tick(&p, &h, &[a, b], &[peer(mine * 2.0, true, 1)])
                .sub_goal
                .component,
            Some(ComponentId(1))
        );
        // Exact tie: the lower arm id wins, on both sides.
        assert!(peer_has_priority(
            &peer(mine, false, 0),
            ComponentId(0),
            mine,
            ArmId(1)
        ));
        assert!(!peer_has_priority(
            &peer(mine, false, 1),
            ComponentId(0),
            mine,
            ArmId(0)
        ));
        // Two incumbents compare their published values: my published claim counts.
        let my_published = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(0)),
            energy: mine * 3.0,
            holding: false,
        };
        let out = p.tick(&TickInput {
            hand: &h,
            components: &[a, b],
            peers: &[peer(mine * 2.0, false, 1)],
            published: Some(&my_published),
            memory: &WorkMemory::default(),
        });
        assert_eq!(out.sub_goal.component, Some(ComponentId(1)));
    }

    #[test]
    fn a_part_whose_goal_is_outside_the_set_is_released_at_the_boundary() {
        // Workspace x ≤ 0.15; goal at x = 0.8.
        let p = Planner::new(
            &arm(0, [-1.0, -1.0, 0.0], [0.15, 1.0, 0.6]),
            PlannerParams::default(),
        );
        let goal = table_pose(0.8, 0.0, 0.021, 0.0);
        let far = view(0, table_pose(-0.5, 0.0, 0.021, 0.0), goal, None);
        assert_eq!(
            tick(&p, &hand(-0.5, 0.0, 0.2), &[far], &[])
                .sub_goal
                .component,
            Some(ComponentId(0))
        );
        // Carried to the shrunk boundary x = 0.13: done with it.
        let edge = table_pose(0.13, 0.0, 0.021, 0.0);
        let held = view(0, edge, goal, Some(ArmId(0)));
        let out = tick(
            &p,
            &HandView {
                pose: edge,
                gripper_closed: true,
            },
            &[held],
            &[],
        );
        assert_eq!(out.sub_goal.phase, Phase::Release);
        // Left there, it is not picked up again for a marginal gain...
        let left_there = view(0, table_pose(0.11, 0.0, 0.021, 0.0), goal, None);
        assert_eq!(
            tick(&p, &hand(0.0, 0.0, 0.2), &[left_there], &[])
                .sub_goal
                .component,
            None
        );
        // ...and a hand carrying it never leaves the set.
        let mut h = HandView {
            pose: table_pose(0.0, 0.0, 0.121, 0.0),
            gripper_closed: true,
        };
        for _ in 0..100 {
            let c = view(
                0,
                h.pose * table_pose(0.0, 0.0, -0.1, 0.0),
                goal,
                Some(ArmId(0)),
            );
            let out = tick(&p, &h, &[c], &[]);
            if out.sub_goal.phase == Phase::Release {
                break;
            }
            h.pose = out.command.target;
            assert!(p.workspace().min_slack(&h.pose.translation.vector) > 0.0);
        }
    }
}
