//! A deterministic synthetic cell for benchmarks and allocation tests: `n`
//! components scattered over a table, one hand, one peer sub-goal, in one of
//! the situations a planner tick meets ([`Situation`]).
//!
//! The cell is a [`Scenario`], so
//! [`Planner::for_scenario`](crate::Planner::for_scenario) knows the parts'
//! shapes and goals and every rule of the selection has work to do: beams
//! (grasped along their length when their centre is out of reach) and pins,
//! every fourth part a pin whose goal rests on the end of a beam's goal (goal
//! supports); loose parts lying across the goals of others (occupied goals);
//! and the arm's own commitment (its published sub-goal) and work memory (a
//! part it has let go of once).
//!
//! ```
//! use agent_arm::fixture::{Fixture, Situation};
//! use agent_arm::{Phase, Planner};
//!
//! let f = Fixture::with(8, Situation::Carry);
//! let planner = Planner::for_scenario(&f.arm, &f.scenario);
//! assert_eq!(planner.tick(&f.input()).sub_goal.phase, Phase::Carry);
//! ```

use std::fmt::Write as _;

use world_state::{
    table_pose, ArmId, ArmSpec, ComponentId, ComponentState, Scenario, ScenarioError,
};

use crate::planner::{ComponentView, HandView, PeerSubGoal, Phase, SubGoal, TickInput, WorkMemory};

/// What the hand is doing when the tick runs: each takes a different path
/// through `Planner::tick`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Situation {
    /// Gripper open, nothing held: sub-goal selection over all components
    /// and a step toward the pre-grasp (phases approach / descend).
    Approach,
    /// Holding component 1, whose goal lies inside the set: a carry step
    /// down its goal loss (phase carry).
    Carry,
    /// Holding component 1 at its goal: the gripper opens (phase release).
    Release,
    /// Holding component 1, whose goal lies outside this arm's set: a carry
    /// toward the set's edge, the goal projected onto it (phase carry, the
    /// giving side of a handover).
    Handover,
}

impl Situation {
    /// Every situation, in a fixed order.
    pub const ALL: [Self; 4] = [Self::Approach, Self::Carry, Self::Release, Self::Handover];

    /// Short name for benchmark ids and messages.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Approach => "approach",
            Self::Carry => "carry",
            Self::Release => "release",
            Self::Handover => "handover",
        }
    }
}

/// A synthetic cell with `n` components.
#[derive(Debug, Clone)]
pub struct Fixture {
    /// The cell as a scenario: its components' shapes and goals, its arm.
    pub scenario: Scenario,
    /// The arm planned for (the scenario's only arm).
    pub arm: ArmSpec,
    /// Its hand.
    pub hand: HandView,
    /// The components.
    pub components: Vec<ComponentView>,
    /// One peer working on component 0.
    pub peers: Vec<PeerSubGoal>,
    /// The arm's own last published sub-goal: component 2 while
    /// approaching, the held component 1 otherwise.
    pub published: Option<PeerSubGoal>,
    /// The arm's work memory: it has let go of component 2 once.
    pub memory: WorkMemory,
}

/// Goal of the held component 1: inside the whole-table set, outside the
/// handover arm's (`x ≤ 0.1`).
const HELD_GOAL: [f64; 3] = [0.7, 0.2, 0.021];
/// Beam length, m (along its x axis); beams, cubes and pins are 4.2 cm thick.
const BEAM: f64 = 0.2;
const THICK: f64 = 0.042;

impl Fixture {
    /// The approach situation; the same `n` always gives the same cell.
    #[must_use]
    pub fn new(n: u16) -> Self {
        Self::with(n, Situation::Approach)
    }

    /// The cell in `situation`; the same arguments always give the same cell.
    /// `n` is at least 4 (component 0 is the peer's, 1 the held one, 2 the
    /// one the arm has let go of, 3 a pin on the goal of beam 2).
    ///
    /// # Panics
    /// Never for `n ≤ 256`: the generated scenario is valid by
    /// construction (a unit test parses every size the benchmarks use).
    #[must_use]
    pub fn with(n: u16, situation: Situation) -> Self {
        let n = n.max(4);
        let scenario = match Self::scenario(n, situation) {
            Ok(s) => s,
            Err(e) => panic!("the fixture's own scenario is invalid: {e}"),
        };
        let arm = scenario.arms[0].clone();
        let goal = |i: u16| scenario.components[usize::from(i)].goal;
        let mut components: Vec<ComponentView> = (0..n)
            .map(|i| {
                let t = f64::from(i);
                // A low-discrepancy scatter: golden-angle spiral.
                let r = 1.2 * ((t + 0.5) / f64::from(n)).sqrt();
                let a = t * 2.399_963;
                let pose = if i % 5 == 4 && i + 1 < n {
                    // Lying across the goal of the next part: that goal is
                    // occupied until this one goes.
                    goal(i + 1) * table_pose(0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2)
                } else {
                    table_pose(r * a.cos(), r * a.sin(), 0.021, a)
                };
                ComponentView::new(&ComponentState {
                    id: ComponentId(i),
                    pose,
                    goal: goal(i),
                    held_by: None,
                })
            })
            .collect();
        let mut hand = HandView {
            pose: table_pose(0.3, -0.2, 0.25, 0.1),
            gripper_closed: false,
        };
        let held = match situation {
            Situation::Approach => None,
            // Lifted and half-way to its goal.
            Situation::Carry => Some(table_pose(-0.4, 0.3, 0.12, 0.4)),
            Situation::Release => Some(goal(1)),
            Situation::Handover => Some(table_pose(-0.6, 0.2, 0.12, 0.0)),
        };
        if let Some(pose) = held {
            components[1] = ComponentView::new(&ComponentState {
                id: ComponentId(1),
                pose,
                goal: goal(1),
                held_by: Some(arm.id),
            });
            // Grasped at the component's frame, as the simulator does.
            hand = HandView {
                pose,
                gripper_closed: true,
            };
        }
        let published = Some(match held {
            None => PeerSubGoal {
                arm: arm.id,
                component: Some(ComponentId(2)),
                energy: 1.0,
                holding: false,
            },
            Some(_) => PeerSubGoal {
                arm: arm.id,
                component: Some(ComponentId(1)),
                energy: components[1].goal_loss(),
                holding: true,
            },
        });
        // Component 2 slipped out of the gripper once: carried, then not.
        let mut memory = WorkMemory::default();
        let slipped = SubGoal {
            component: Some(ComponentId(2)),
            energy: 1.0,
            holding: true,
            phase: Phase::Carry,
        };
        memory.record(&hand, &slipped, scenario.planner.stall_ticks);
        let after = SubGoal {
            component: None,
            energy: 0.0,
            holding: false,
            phase: Phase::Idle,
        };
        memory.record(&hand, &after, scenario.planner.stall_ticks);
        Self {
            scenario,
            arm,
            hand,
            components,
            peers: vec![PeerSubGoal {
                arm: ArmId(1),
                component: Some(ComponentId(0)),
                energy: 0.5,
                holding: false,
            }],
            published,
            memory,
        }
    }

    /// The tick input of this cell as it stands.
    #[must_use]
    pub fn input(&self) -> TickInput<'_> {
        TickInput {
            hand: &self.hand,
            components: &self.components,
            peers: &self.peers,
            published: self.published.as_ref(),
            memory: &self.memory,
        }
    }

    /// The cell's scenario: goals on a grid (beams along x, 25 cm apart in
    /// x, 10 cm in y), every fourth part a pin whose goal rests on the end
    /// of the beam before it, component 1's goal at [`HELD_GOAL`]. The
    /// handover arm's set ends at `x = 0.1`, the others' span the table.
    fn scenario(n: u16, situation: Situation) -> Result<Scenario, ScenarioError> {
        let mut text = String::from("[scenario]\nname = \"fixture\"\nsteps = 100\n");
        let mut beam_goal = [0.0; 3];
        for i in 0..n {
            let t = usize::from(i);
            let grid = [
                -1.1 + 0.25 * (t % 10) as f64,
                -1.3 + 0.1 * (t / 10) as f64,
                0.021,
            ];
            let (kind, size, goal) = if i == 1 {
                ("pin", [THICK; 3], HELD_GOAL)
            } else if i % 4 == 3 {
                // On the far end of the previous part's goal, a beam.
                let on_end = [
                    beam_goal[0] + BEAM / 2.0 - THICK / 2.0,
                    beam_goal[1],
                    beam_goal[2] + THICK,
                ];
                ("pin", [THICK; 3], on_end)
            } else if i % 2 == 0 {
                beam_goal = grid;
                ("beam", [BEAM, THICK, THICK], grid)
            } else {
                ("pin", [THICK; 3], grid)
            };
            let _ = write!(
                text,
                "[[component]]\nname = \"c{i}\"\nkind = \"{kind}\"\nsize = {size:?}\n\
                 goal = [{}, {}, {}, 0.0]\n",
                goal[0], goal[1], goal[2]
            );
        }
        let max_x = if situation == Situation::Handover {
            0.1
        } else {
            1.5
        };
        let _ = write!(
            text,
            "[[arm]]\nname = \"left\"\nhome = [0.0, 0.0, 0.3, 0.0]\n[arm.workspace]\n\
             min = [-1.5, -1.5, 0.0]\nmax = [{max_x:?}, 1.5, 0.6]\n"
        );
        Scenario::parse(&text, "<fixture>")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::{goal_supports, uprights_overlap};

    #[test]
    fn the_cell_has_goal_supports_occupied_goals_and_a_commitment() {
        for n in [4u16, 8, 32, 128, 256] {
            for situation in Situation::ALL {
                let f = Fixture::with(n, situation);
                assert_eq!(f.components.len(), usize::from(n));
                let supports = goal_supports(&f.scenario.components, f.scenario.sim.contact_slop);
                // Pin 3 rests on beam 2's goal, and only on it.
                assert_eq!(supports[3], vec![ComponentId(2)]);
                assert!(supports.iter().filter(|s| !s.is_empty()).count() >= usize::from(n / 4));
                let occupied = f.scenario.components.iter().any(|goal| {
                    f.components.iter().any(|m| {
                        m.id != goal.id
                            && m.held_by.is_none()
                            && uprights_overlap(
                                &goal.goal,
                                &goal.half_extents(),
                                &m.pose,
                                &f.scenario.components[usize::from(m.id.0)].half_extents(),
                                f.scenario.sim.contact_slop,
                            )
                    })
                });
                assert!(occupied || n < 6, "{n} {situation:?}: no goal occupied");
                assert_eq!(f.memory.releases(ComponentId(2)), 1);
                assert!(f.published.is_some());
            }
        }
    }
}
