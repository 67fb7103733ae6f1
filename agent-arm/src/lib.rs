//! The BGBG planner of one arm (paper: "Augmenting The Energy Function" and
//! "Bimanual Assembly"). Each arm runs its own [`Planner`]; every tick it reads
//! the component state, its own hand and the other arms' published sub-goals,
//! and returns the sub-goal it publishes and the hand target it commands.
//!
//! The library is pure computation: no I/O, no async, no clock, and no
//! allocation per tick.

pub mod energy;
pub mod fixture;
pub mod planner;
pub mod service;

pub use planner::{
    peer_has_priority, takeover_workspace, ComponentView, Gripper, HandCommand, HandView,
    PeerSubGoal, Phase, Planner, SubGoal, TickInput, TickOutput, WorkMemory,
};
pub use world_state::{wrap_angle, PlannerParams};
