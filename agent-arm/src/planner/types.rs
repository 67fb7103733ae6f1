//! The tick's types: what one [`Planner::tick`](super::Planner::tick) reads
//! ([`TickInput`]: the hand, the components, the peers' sub-goals, the arm's
//! own published one, its [`WorkMemory`]) and what it returns
//! ([`TickOutput`]: the sub-goal it publishes and the hand target it
//! commands).

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use world_state::{goal_loss, pose_feature, ArmId, ComponentId, ComponentState, Feature};

use super::{Gripper, Phase, WorkMemory};

/// A component as the planner sees it: pose and goal in both forms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ComponentView {
    /// Which component.
    pub id: ComponentId,
    /// Current pose `c_n`.
    pub pose: Isometry3<f64>,
    /// `c̃_n`.
    pub feature: Feature,
    /// `c̃*_n`.
    pub goal_feature: Feature,
    /// The arm that carries it, if any.
    pub held_by: Option<ArmId>,
}

impl ComponentView {
    /// Build a view from a component's live state.
    #[must_use]
    pub fn new(state: &ComponentState) -> Self {
        Self {
            id: state.id,
            pose: state.pose,
            feature: pose_feature(&state.pose),
            goal_feature: pose_feature(&state.goal),
            held_by: state.held_by,
        }
    }

    /// Goal loss `g(c̃_n)` (equation `eq:goal`).
    #[must_use]
    pub fn goal_loss(&self) -> f64 {
        goal_loss(&self.feature, &self.goal_feature)
    }
}

/// The measured state of this planner's hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandView {
    /// Measured hand pose `h_i`.
    pub pose: Isometry3<f64>,
    /// Whether the gripper is closed.
    pub gripper_closed: bool,
}

/// Another arm's latest published sub-goal: the only thing an arm knows of
/// its peers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeerSubGoal {
    /// The peer.
    pub arm: ArmId,
    /// The component it works on, if any.
    pub component: Option<ComponentId>,
    /// Its energy `f^(n*)` for that component.
    pub energy: f64,
    /// Whether it holds that component.
    pub holding: bool,
}

/// The sub-goal this hand publishes for its peers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SubGoal {
    /// The selected component `n*`, if any.
    pub component: Option<ComponentId>,
    /// Its energy `f^(n*)`; `0` when idle.
    pub energy: f64,
    /// Whether the hand holds it.
    pub holding: bool,
    /// What the hand does.
    pub phase: Phase,
}

/// The hand target handed to the arm's controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandCommand {
    /// Next hand pose `h_{t+1}`.
    pub target: Isometry3<f64>,
    /// Gripper command.
    pub gripper: Gripper,
}

/// Result of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Published sub-goal.
    pub sub_goal: SubGoal,
    /// Hand target.
    pub command: HandCommand,
}

/// Everything one tick reads.
#[derive(Debug, Clone, Copy)]
pub struct TickInput<'a> {
    /// This hand.
    pub hand: &'a HandView,
    /// All components of the cell.
    pub components: &'a [ComponentView],
    /// The other arms' latest sub-goals (stale ones already dropped).
    pub peers: &'a [PeerSubGoal],
    /// This arm's own latest sub-goal as it was published (what the peers
    /// currently see of it); `None` after a (re)start.
    pub published: Option<&'a PeerSubGoal>,
    /// What this hand remembers of its own work (empty after a (re)start).
    pub memory: &'a WorkMemory,
}
