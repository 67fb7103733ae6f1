//! A deterministic synthetic cell for benchmarks and allocation tests: `n`
//! components scattered over a table, one hand, one peer sub-goal, in one of
//! the situations a planner tick meets ([`Situation`]).

use world_state::{table_pose, ArmId, ArmSpec, ComponentId, ComponentState, Workspace};

use crate::planner::{ComponentView, HandView, PeerSubGoal};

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
    /// The arm planned for.
    pub arm: ArmSpec,
    /// Its hand.
    pub hand: HandView,
    /// The components.
    pub components: Vec<ComponentView>,
    /// One peer working on component 0.
    pub peers: Vec<PeerSubGoal>,
}

impl Fixture {
    /// The approach situation; the same `n` always gives the same cell.
    #[must_use]
    pub fn new(n: u16) -> Self {
        Self::with(n, Situation::Approach)
    }

    /// The cell in `situation`; the same arguments always give the same cell.
    /// `n` is at least 2 (component 0 is the peer's, 1 the held one).
    #[must_use]
    pub fn with(n: u16, situation: Situation) -> Self {
        let n = n.max(2);
        // The handover arm reaches only x ≤ 0.1; the others the whole table.
        let max_x = if situation == Situation::Handover {
            0.1
        } else {
            1.5
        };
        let ws = Workspace::boxed(
            nalgebra::Vector3::new(-1.5, -1.5, 0.0),
            nalgebra::Vector3::new(max_x, 1.5, 0.6),
        );
        let arm = ArmSpec {
            id: ArmId(0),
            name: "left".into(),
            home: table_pose(0.0, 0.0, 0.3, 0.0),
            workspace: ws,
            reachable: ws,
            mount: None,
        };
        let mut components: Vec<ComponentView> = (0..n)
            .map(|i| {
                let t = f64::from(i);
                // A low-discrepancy scatter: golden-angle spiral.
                let r = 1.2 * ((t + 0.5) / f64::from(n)).sqrt();
                let a = t * 2.399_963;
                ComponentView::new(&ComponentState {
                    id: ComponentId(i),
                    pose: table_pose(r * a.cos(), r * a.sin(), 0.021, a),
                    goal: table_pose(0.05 * t.sin(), 0.05 * t.cos(), 0.021, 0.0),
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
            Situation::Carry => Some((
                table_pose(-0.4, 0.3, 0.12, 0.4),
                table_pose(0.2, -0.1, 0.021, 0.0),
            )),
            Situation::Release => {
                let goal = table_pose(0.2, -0.1, 0.021, 0.0);
                Some((goal, goal))
            }
            Situation::Handover => Some((
                table_pose(-0.6, 0.2, 0.12, 0.0),
                table_pose(0.7, 0.2, 0.021, 0.0),
            )),
        };
        if let Some((pose, goal)) = held {
            components[1] = ComponentView::new(&ComponentState {
                id: ComponentId(1),
                pose,
                goal,
                held_by: Some(arm.id),
            });
            // Grasped at the component's frame, as the simulator does.
            hand = HandView {
                pose,
                gripper_closed: true,
            };
        }
        Self {
            arm,
            hand,
            components,
            peers: vec![PeerSubGoal {
                arm: ArmId(1),
                component: Some(ComponentId(0)),
                energy: 0.5,
                holding: false,
            }],
        }
    }
}
