//! The shared picture of a bgbg cell (paper: "Problem Formulation" and
//! "Bimanual Assembly"): components with their goals, the goal loss, arms
//! with their workspace sets, and scenario files. No planner logic lives here.

pub mod feature;
pub mod goals;
pub mod grasp;
pub mod model;
pub mod scenario;
pub mod service;
pub mod support;
pub mod workspace;

pub use feature::{
    feature_distance_sq, feature_pose, goal_loss, goal_loss_gradient, horizontal_distance_sq,
    pose_feature, table_pose, table_pose_sin_cos, wrap_angle, yaw_of, yaw_sin_cos, Feature,
    FEATURE_DIM,
};
pub use grasp::{GraspAxis, FINGER_MARGIN};
pub use model::{
    pose_is_finite, ArmId, ArmMount, ArmSpec, ComponentId, ComponentKind, ComponentSpec,
    ComponentState,
};
pub use scenario::{
    CameraSpec, DetectionNoise, Disturbance, HeadSweep, PanTiltHead, Perception, PlannerParams,
    Randomise, RuntimeParams, Scenario, ScenarioError, SimParams, TagSpec,
};
pub use support::{footprints_overlap, goal_supports, rests_on, uprights_overlap};
pub use workspace::{Constraints, Reach, Slacks, Workspace, WorkspaceError, MAX_CONSTRAINTS};

/// Normalised total goal loss: `Σ_n g_n / max_total`, the quantity of the
/// paper's convergence figure ("normalised so that the maximum goal loss is
/// 1.0"). Returns 0 when `max_total` is not positive.
#[must_use]
pub fn normalised_loss(total: f64, max_total: f64) -> f64 {
    if max_total > 0.0 {
        total / max_total
    } else {
        0.0
    }
}
