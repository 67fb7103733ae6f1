//! The `bgbg` program's library: in-process simulated runs with the agents'
//! planner, the paper's convergence and timing benchmarks, and their reports.

pub mod bench;
pub mod busbench;
pub mod cli;
pub mod episode;
pub mod goals;
pub mod launch;
pub mod report;
pub mod spy;

pub use episode::{
    run_episode, ArmStep, Episode, EpisodeError, RunOptions, StepRecord, CONVERGENCE_THRESHOLD,
};
