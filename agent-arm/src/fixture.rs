//! A deterministic synthetic cell for benchmarks and allocation tests: `n`
//! components scattered over a table, two hands, one peer sub-goal.

use world_state::{table_pose, ArmId, ArmSpec, ComponentId, ComponentState, Workspace};

use crate::planner::{ComponentView, HandView, PeerSubGoal};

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
    /// Build it; the same `n` always gives the same cell.
    #[must_use]
    pub fn new(n: u16) -> Self {
        let ws = Workspace::boxed(
            nalgebra::Vector3::new(-1.5, -1.5, 0.0),
            nalgebra::Vector3::new(1.5, 1.5, 0.6),
        );
        let arm = ArmSpec {
            id: ArmId(0),
            name: "left".into(),
            home: table_pose(0.0, 0.0, 0.3, 0.0),
            workspace: ws,
            reachable: ws,
        };
        let components = (0..n)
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
        Self {
            arm,
            hand: HandView {
                pose: table_pose(0.3, -0.2, 0.25, 0.1),
                gripper_closed: false,
            },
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
