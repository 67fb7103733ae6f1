//! The hand's memory of its own work ([`WorkMemory`]): how often it let go
//! of each part (the repeat cost `repeat_cost^k`), whether its last tick let
//! go of one (the end of the release hysteresis), and how long a carry or a
//! descent has not moved (the stall rule). Only this hand's own outputs go
//! in: nothing is shared with the peers (`docs/method.md`, *parts that are in
//! each other's way*).

use world_state::{feature_distance_sq, pose_feature, ComponentId, Feature};

use super::{HandView, Phase, SubGoal};

/// Releases beyond this many cost no more (`repeat_cost^k` stays finite).
const MAX_REPEATS: u32 = 32;

/// A hand's memory of its own work: how many times it has let go of each
/// component. The selection ranks a part at `repeat_cost^k` times its
/// energy after `k` releases (`PlannerParams::repeat_cost`,
/// `docs/method.md`). Only this hand's own outputs go in: nothing is shared.
/// It also notices a carry or a descent that does not move: the ticks in a
/// row on which the hand carrying a part, or descending onto one, was
/// measured within [`STALL_MOTION`] of where it was the tick before.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorkMemory {
    releases: Vec<u32>,
    releasing: Option<ComponentId>,
    moving: Option<(ComponentId, Phase, Feature)>,
    still: u32,
}

/// A carrying hand measured closer than this to its pose of the tick before
/// (feature distance: metres, and about radians of yaw) did not move on that
/// tick.
pub const STALL_MOTION: f64 = 0.0005;

impl WorkMemory {
    /// How many times this hand has let go of `component`: released it, or
    /// lost it from the gripper while carrying it.
    #[must_use]
    pub fn releases(&self, component: ComponentId) -> u32 {
        self.releases
            .get(usize::from(component.0))
            .copied()
            .unwrap_or(0)
    }

    /// The repeat count `k` of `component` (its [`Self::releases`], at
    /// most [`MAX_REPEATS`]) and the repeat cost `repeat_cost^k` a sub-goal
    /// on it is ranked and published at.
    pub(crate) fn repeat_cost(&self, component: ComponentId, repeat_cost: f64) -> (u32, f64) {
        let k = self.releases(component).min(MAX_REPEATS);
        (k, repeat_factor(repeat_cost, k))
    }

    /// Whether this hand's last tick let go of `component` (its release).
    #[must_use]
    pub fn just_released(&self, component: ComponentId) -> bool {
        self.releasing == Some(component)
    }

    /// Ticks in a row the hand carrying `component`, or descending onto
    /// it, has not moved.
    #[must_use]
    pub fn stalled(&self, component: ComponentId) -> u32 {
        match self.moving {
            Some((c, _, _)) if c == component => self.still,
            _ => 0,
        }
    }

    /// Take in one tick of this hand: its measured state and the sub-goal
    /// it published. A release counts once however many ticks the gripper
    /// takes to open; a part lost from the gripper mid-carry counts too; and
    /// a descent onto a part that has not moved for `stall_ticks` ticks (the
    /// gripper's body sits on a neighbour) counts as a failed attempt, once.
    pub fn record(&mut self, hand: &HandView, sub_goal: &SubGoal, stall_ticks: u32) {
        let releasing = match (sub_goal.phase, sub_goal.component) {
            (Phase::Release, Some(c)) => Some(c),
            _ => None,
        };
        // Still in the gripper: carried, or held while the hand moves back
        // into its set (a recover tick keeps its part).
        let carrying = match (sub_goal.phase, sub_goal.component) {
            (Phase::Carry, Some(c)) => Some(c),
            (Phase::Recover, Some(c)) if sub_goal.holding => Some(c),
            _ => None,
        };
        let released = releasing.filter(|c| self.releasing != Some(*c));
        let lost = self
            .moving
            .filter(|(_, phase, _)| *phase == Phase::Carry)
            .map(|(c, _, _)| c)
            .filter(|c| carrying != Some(*c) && releasing != Some(*c));
        for c in released.into_iter().chain(lost) {
            self.count_release(c);
        }
        self.releasing = releasing;
        let at = pose_feature(&hand.pose);
        match (sub_goal.phase, sub_goal.component) {
            (phase @ (Phase::Carry | Phase::Descend), Some(c)) => {
                let still = self.moving.is_some_and(|(was, was_phase, from)| {
                    was == c
                        && was_phase == phase
                        && feature_distance_sq(&at, &from) < STALL_MOTION * STALL_MOTION
                });
                self.still = if still {
                    self.still.saturating_add(1)
                } else {
                    0
                };
                self.moving = Some((c, phase, at));
                if phase == Phase::Descend && self.still == stall_ticks {
                    self.count_release(c);
                }
            }
            _ => {
                self.moving = None;
                self.still = 0;
            }
        }
    }

    fn count_release(&mut self, c: ComponentId) {
        let i = usize::from(c.0);
        if self.releases.len() <= i {
            self.releases.resize(i + 1, 0);
        }
        self.releases[i] = self.releases[i].saturating_add(1);
    }
}

/// The repeat cost `ρ^r` of a part let go of `r` times; `r = 0`, nearly
/// every part every tick, without a call to `powf`.
fn repeat_factor(repeat_cost: f64, repeats: u32) -> f64 {
    if repeats == 0 {
        1.0
    } else {
        repeat_cost.powf(f64::from(repeats))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::test_support::*;
    use crate::planner::{ComponentView, Gripper, PeerSubGoal, TickInput};
    use world_state::{table_pose, ArmId};

    #[test]
    fn a_carry_that_has_not_moved_for_stall_ticks_lets_go() {
        let p = planner();
        let part = view(
            0,
            table_pose(0.3, 0.0, 0.06, 0.0),
            table_pose(0.3, 0.0, 0.021, 0.0),
            Some(ArmId(0)),
        );
        let holding = HandView {
            pose: table_pose(0.3, 0.0, 0.06, 0.0),
            gripper_closed: true,
        };
        let mut memory = WorkMemory::default();
        let carry = |memory: &WorkMemory| {
            p.tick(&TickInput {
                hand: &holding,
                components: &[part],
                peers: &[],
                published: None,
                memory,
            })
        };
        let stall_ticks = p.params().stall_ticks;
        for k in 0..=stall_ticks {
            let out = carry(&memory);
            assert_eq!(out.sub_goal.phase, Phase::Carry, "tick {k}");
            assert_eq!(out.command.gripper, Gripper::Closed);
            memory.record(&holding, &out.sub_goal, stall_ticks);
        }
        assert_eq!(memory.stalled(ComponentId(0)), stall_ticks);
        let out = carry(&memory);
        assert_eq!(out.sub_goal.phase, Phase::Release);
        assert_eq!(out.command.gripper, Gripper::Open);
        // Released and still touching it, with it as my published sub-goal:
        // no grasp again at once (the grasp commitment would otherwise
        // close on it the next tick, forever).
        let mut after = memory.clone();
        after.record(&holding, &out.sub_goal, stall_ticks);
        assert!(after.just_released(ComponentId(0)));
        let let_go = view(
            0,
            table_pose(0.3, 0.0, 0.06, 0.0),
            table_pose(0.3, 0.0, 0.021, 0.0),
            None,
        );
        // Another part 2 cm off its goal: cheaper than the one let go of
        // (which now costs repeat_cost times its energy).
        let other = view(
            1,
            table_pose(-0.3, 0.0, 0.021, 0.0),
            table_pose(-0.3, 0.02, 0.021, 0.0),
            None,
        );
        let open_hand = HandView {
            gripper_closed: false,
            ..holding
        };
        let mine = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(0)),
            energy: let_go.goal_loss(),
            holding: true,
        };
        let next = p.tick(&TickInput {
            hand: &open_hand,
            components: &[let_go, other],
            peers: &[],
            published: Some(&mine),
            memory: &after,
        });
        assert_eq!(next.sub_goal.component, Some(ComponentId(1)));
        // A hand that moved (or turned) starts the count again.
        let moved = HandView {
            pose: table_pose(0.3, 0.0, 0.059, 0.0),
            ..holding
        };
        memory.record(&moved, &carry(&WorkMemory::default()).sub_goal, stall_ticks);
        assert_eq!(memory.stalled(ComponentId(0)), 0);
        let turned = HandView {
            pose: table_pose(0.3, 0.0, 0.059, 0.01),
            ..holding
        };
        memory.record(
            &turned,
            &carry(&WorkMemory::default()).sub_goal,
            stall_ticks,
        );
        assert_eq!(memory.stalled(ComponentId(0)), 0);
    }

    #[test]
    fn a_part_kept_in_the_gripper_while_the_hand_recovers_is_not_let_go_of() {
        // Carrying part 2, the hand finds itself outside its (shrunk) set:
        // it moves back in with the part still in its gripper (phase
        // recover, holding it), then carries on. Nothing was let go of.
        let mut memory = WorkMemory::default();
        let h0 = hand(0.0, 0.0, 0.2);
        let carry = SubGoal {
            component: Some(ComponentId(2)),
            energy: 0.3,
            holding: true,
            phase: Phase::Carry,
        };
        let recover = SubGoal {
            phase: Phase::Recover,
            ..carry
        };
        for sub in [carry, recover, recover, carry] {
            memory.record(&h0, &sub, 5);
        }
        assert_eq!(memory.releases(ComponentId(2)), 0);
        // A hand that recovers without it did lose it.
        memory.record(
            &h0,
            &SubGoal {
                component: None,
                energy: 0.0,
                holding: false,
                phase: Phase::Recover,
            },
            5,
        );
        assert_eq!(memory.releases(ComponentId(2)), 1);
    }

    #[test]
    fn a_release_counts_once_and_a_part_let_go_of_often_gives_way() {
        let mut memory = WorkMemory::default();
        let h0 = hand(0.0, 0.0, 0.2);
        let release = |c: u16| SubGoal {
            component: Some(ComponentId(c)),
            energy: 0.0,
            holding: true,
            phase: Phase::Release,
        };
        let carry = SubGoal {
            phase: Phase::Carry,
            ..release(3)
        };
        // Three ticks while the gripper opens: one release.
        for sub in [carry, release(3), release(3), release(3)] {
            memory.record(&h0, &sub, 5);
        }
        assert_eq!(memory.releases(ComponentId(3)), 1);
        memory.record(&h0, &carry, 5);
        memory.record(&h0, &release(3), 5);
        assert_eq!(memory.releases(ComponentId(3)), 2);
        // Lost mid-carry (it slipped out of the gripper): let go of too.
        memory.record(&h0, &carry, 5);
        memory.record(
            &h0,
            &SubGoal {
                phase: Phase::Approach,
                holding: false,
                ..carry
            },
            5,
        );
        assert_eq!(memory.releases(ComponentId(3)), 3);
        assert_eq!(memory.releases(ComponentId(0)), 0);
        assert_eq!(memory.releases(ComponentId(900)), 0);

        // A placed part nudged 1.5 cm off beats a part 4 cm off while
        // neither was let go of before; once the hand has let go of the
        // nudged one three times (repeat_cost 4: 64 times its energy) the other
        // goes first. Still eligible: alone, it is taken.
        let p = planner();
        let nudged = view(
            3,
            table_pose(0.015, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            None,
        );
        let off = view(
            1,
            table_pose(0.3, 0.1, 0.021, 0.0),
            table_pose(0.3, 0.14, 0.021, 0.0),
            None,
        );
        let h = hand(0.1, 0.0, 0.2);
        let pick = |comps: &[ComponentView], memory: &WorkMemory| {
            p.tick(&TickInput {
                hand: &h,
                components: comps,
                peers: &[],
                published: None,
                memory,
            })
            .sub_goal
            .component
        };
        assert_eq!(
            pick(&[nudged, off], &WorkMemory::default()),
            Some(ComponentId(3))
        );
        assert_eq!(pick(&[nudged, off], &memory), Some(ComponentId(1)));
        assert_eq!(pick(&[nudged], &memory), Some(ComponentId(3)));
    }
}
