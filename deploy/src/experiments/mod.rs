//! Experiments in one process: one simulated assembly (`bgbg run`), the
//! paper's experiments (`bgbg bench`) and its evaluation from run
//! directories (`bgbg report`).
//!
//! [`assembly`] runs the agents' planner for every arm against the simulated
//! table; [`run_files`] are the files every run leaves behind,
//! [`placement_error`] the final errors and the paper's Table I over them,
//! [`figures`] the paper's plots.

use std::path::Path;

use anyhow::Result;
use clap::Args;
use world_state::Scenario;

pub mod assembly;
pub mod bench;
pub mod figures;
pub mod placement_error;
pub mod report;
pub mod run;
pub mod run_files;

/// Simulator physics beyond the scenario file's (`docs/scenarios.md`,
/// `[sim]`): switches that only turn a setting on.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct PhysicsArgs {
    /// Quasi-static gravity (`sim.gravity`): released parts settle onto what
    /// is under them. Refused for a scenario whose goals float.
    #[arg(long)]
    pub gravity: bool,
    /// The gripper body is a collider (`sim.hand_collider`).
    #[arg(long)]
    pub hand_collider: bool,
}

/// The scenario file at `path`.
fn load(path: &Path) -> Result<Scenario> {
    Scenario::load(path).map_err(anyhow::Error::new)
}

/// The scenario file at `path` with the physics switches of the command line.
fn load_with(path: &Path, physics: PhysicsArgs) -> Result<Scenario> {
    load(path)?
        .with_table_physics(physics.gravity, physics.hand_collider)
        .map_err(anyhow::Error::new)
}
