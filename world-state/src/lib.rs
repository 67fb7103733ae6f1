//! The shared picture of a bgbg cell (paper: "Problem Formulation" and
//! "Bimanual Assembly"): components with their goals, the goal loss, arms
//! with their workspace sets, and scenario files. No planner logic lives here.
//!
//! What there is:
//! - [`scenario`]: scenario files (TOML) loaded and checked into a
//!   [`Scenario`]: components ([`ComponentSpec`]) with goal poses `c*`, arms
//!   ([`ArmSpec`]) with their workspace sets `H_i`, the planner's, the
//!   simulator's and the runtime's parameters, cameras and tags, scheduled
//!   disturbances. Errors name the offending field ([`ScenarioError`]).
//! - [`feature`]: the universal-joint feature map `x̃` and the goal loss
//!   `g(c̃, c̃*) = ‖c̃ − c̃*‖²` (equation `eq:goal`) with its gradient.
//! - [`workspace`]: workspace sets as inequality constraints
//!   (equation `eq:ineq_const`), their slacks and projections.
//! - [`grasp`]: where a hand can close on a component (along its grasp axis).
//! - [`support`]: which part rests on which (upright cuboids).
//! - [`model`]: the ids and live states of components and arms.
//! - [`goals`]: recorded goal sets that replace a scenario's goals.
//! - [`service`]: the `world-state` process, which publishes the world
//!   snapshot and assembly progress on the bus; its picture
//!   ([`service::WorldModel`]) is free of I/O.
//!
//! Load a shipped scenario and read its components and goals:
//!
//! ```
//! use world_state::{goal_loss, pose_feature, ComponentKind, Scenario};
//!
//! let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/square.toml");
//! let square = Scenario::load(&path)?;
//! // The paper's square: four beams and four pins, two hands.
//! let beams = square.components.iter().filter(|c| c.kind == ComponentKind::Beam);
//! assert_eq!(beams.count(), 4);
//! assert_eq!(square.components.len(), 8);
//! assert_eq!(square.arms.len(), 2);
//! let beam1 = square.component_by_name("beam1").expect("the square has beam1");
//! assert!((beam1.goal.translation.vector.z - 0.04).abs() < 1e-12);
//! // A component at its goal has no goal loss; one 10 cm away has 0.01 m².
//! let goal = beam1.goal_feature();
//! assert_eq!(goal_loss(&goal, &goal), 0.0);
//! let moved = beam1.goal * nalgebra::Translation3::new(0.1, 0.0, 0.0);
//! assert!((goal_loss(&pose_feature(&moved), &goal) - 0.01).abs() < 1e-12);
//! # Ok::<(), world_state::ScenarioError>(())
//! ```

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
    Randomise, RuntimeParams, Scenario, ScenarioError, SimParams, SurveyedTagSpec, TagSpec,
    ToolTagSpec,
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
