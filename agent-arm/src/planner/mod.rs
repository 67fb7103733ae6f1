//! One planner tick of one hand: build the energy of every component, select
//! the sub-goal `n*` (equation `eq:cost`), and take the barrier-constrained
//! gradient step on the hand pose (equation `eq:gradient_update`).
//!
//! Pure: plain data in, plain data out; no I/O, no clock, no allocation.
//!
//! Where to look:
//! * [`types`]: what a tick reads and returns ([`TickInput`], [`TickOutput`]);
//! * [`memory`]: the hand's memory of its own work ([`WorkMemory`]: repeat
//!   counts, the end of the release hysteresis, stalls);
//! * [`peers`]: the peer rules (the conflict rule [`peer_has_priority`], the
//!   arm's own claim, the giving side of a handover, [`takeover_workspace`]);
//! * `select`: the sub-goal selection (eq:cost), the grasp commitment and the
//!   hystereses;
//! * `motion`: the hand update in each phase (eq:gradient_update) inside the
//!   workspace set (eq:ineq_const);
//! * this module: the [`Planner`] and its tick.

/// The phase and gripper types are the bus messages' own (one definition each).
pub use bus::{Gripper, Phase};
use nalgebra::{Isometry3, Vector3};
use world_state::{
    pose_feature, pose_is_finite, ArmId, ArmSpec, ComponentId, GraspAxis, PlannerParams, Scenario,
    Workspace,
};

pub mod memory;
mod motion;
pub mod peers;
mod select;
#[cfg(test)]
mod test_support;
pub mod types;

pub use memory::{WorkMemory, STALL_MOTION};
pub use peers::{peer_has_priority, takeover_workspace};
pub use types::{
    ComponentView, HandCommand, HandView, PeerSubGoal, SubGoal, TickInput, TickOutput,
};

/// The BGBG planner of one hand.
#[derive(Debug, Clone, PartialEq)]
pub struct Planner {
    arm: ArmId,
    params: PlannerParams,
    workspace: Workspace,
    home: Isometry3<f64>,
    supports: Vec<Vec<ComponentId>>,
    /// Goal pose and half extents of every part, by id.
    shapes: Vec<(Isometry3<f64>, Vector3<f64>)>,
    /// Where along itself each part can be grasped, by id.
    grasps: Vec<GraspAxis>,
    /// `sim.contact_slop`: the overlap touching parts may have, m.
    slop: f64,
    /// `(sin, cos)` of `params.max_rotation` (`motion::clamped_turn`).
    max_turn: (f64, f64),
}

impl Planner {
    /// A planner for `arm` with its assigned workspace `H_i`, knowing no
    /// goal supports (every part may be placed in any order).
    #[must_use]
    pub fn new(arm: &ArmSpec, params: PlannerParams) -> Self {
        Self {
            arm: arm.id,
            params,
            workspace: arm.workspace,
            home: arm.home,
            supports: Vec::new(),
            shapes: Vec::new(),
            grasps: Vec::new(),
            slop: 0.0,
            max_turn: params
                .max_rotation
                .clamp(0.0, std::f64::consts::PI)
                .sin_cos(),
        }
    }

    /// The planner of `arm` in `scenario`: its parameters, which goals rest
    /// on which ([`world_state::goal_supports`] within `sim.contact_slop`),
    /// so a part whose goal rests on others waits until they are placed, and
    /// the parts' shapes, so a part whose goal a loose part lies on waits for
    /// it to go, and a part whose centre is out of reach is grasped along
    /// its length (`docs/method.md`).
    #[must_use]
    pub fn for_scenario(arm: &ArmSpec, scenario: &Scenario) -> Self {
        Self {
            supports: world_state::goal_supports(&scenario.components, scenario.sim.contact_slop),
            shapes: scenario
                .components
                .iter()
                .map(|c| (c.goal, c.half_extents()))
                .collect(),
            grasps: scenario
                .components
                .iter()
                .map(|c| GraspAxis::of(&c.half_extents()))
                .collect(),
            slop: scenario.sim.contact_slop,
            ..Self::new(arm, scenario.planner)
        }
    }

    /// This planner's arm.
    #[must_use]
    pub fn arm(&self) -> ArmId {
        self.arm
    }

    /// The parameters in use.
    #[must_use]
    pub fn params(&self) -> &PlannerParams {
        &self.params
    }

    /// The workspace set the hand is constrained to.
    #[must_use]
    pub fn workspace(&self) -> &Workspace {
        &self.workspace
    }

    /// Replace the workspace set (an arm grows into what it can physically
    /// reach when its peers are gone, and shrinks back when they return).
    pub fn set_workspace(&mut self, workspace: Workspace) {
        self.workspace = workspace;
    }

    /// One planner tick.
    #[must_use]
    pub fn tick(&self, input: &TickInput<'_>) -> TickOutput {
        let hand = input.hand;
        if !pose_is_finite(&hand.pose) {
            // Never derive a target from a non-finite measurement: park.
            return self.idle(self.home);
        }
        let held = input
            .components
            .iter()
            .find(|c| hand.gripper_closed && c.held_by == Some(self.arm));
        let slack = self.workspace.min_slack(&hand.pose.translation.vector);
        if slack.is_nan() || slack <= 0.0 {
            return self.restore(hand, held, input.memory);
        }
        let hand_f = pose_feature(&hand.pose);

        if let Some(held) = held {
            return self.carry(hand, held, input.memory);
        }

        match self.select(&hand_f, input) {
            Some((component, f, grasp)) => self.approach(hand, &hand_f, component, &grasp, f),
            None => {
                let home = pose_feature(&self.home);
                self.idle(self.step_toward(hand, &hand_f, &home))
            }
        }
    }

    fn idle(&self, target: Isometry3<f64>) -> TickOutput {
        TickOutput {
            sub_goal: SubGoal {
                component: None,
                energy: 0.0,
                holding: false,
                phase: Phase::Idle,
            },
            command: HandCommand {
                target,
                gripper: Gripper::Open,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::*;
    use super::*;
    use world_state::table_pose;

    #[test]
    fn non_finite_inputs_never_produce_non_finite_targets() {
        let p = planner();
        let bad = HandView {
            pose: table_pose(f64::NAN, 0.0, 0.2, 0.0),
            gripper_closed: false,
        };
        let c = view(
            0,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &bad, &[c], &[]);
        assert!(world_state::pose_is_finite(&out.command.target));
        let nan_comp = view(
            1,
            table_pose(f64::NAN, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &hand(0.0, 0.0, 0.2), &[nan_comp], &[]);
        assert_eq!(out.sub_goal.component, None);
        assert!(world_state::pose_is_finite(&out.command.target));
    }
}
