//! The `bgbg` program's library: in-process simulated runs with the agents'
//! planner, the paper's convergence and timing benchmarks, and their reports.

/// `println!` for the program's output: when stdout is closed (`bgbg spy |
/// head`, a pager that quit) the program ends quietly with success instead
/// of panicking. Child processes of `bgbg launch` exit with their launcher.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout().lock(), $($arg)*).is_err() {
            std::process::exit(0);
        }
    }};
}

pub mod bench;
pub mod busbench;
pub mod cli;
pub mod episode;
pub mod estop;
pub mod estop_bench;
pub mod evaluation;
pub mod fault_reset;
pub mod goals;
pub mod launch;
pub mod record;
pub mod replay;
pub mod report;
pub mod spy;
#[cfg(feature = "view")]
pub mod view;

pub use episode::{
    run_episode, ArmStep, Episode, EpisodeError, RunOptions, StepRecord, CONVERGENCE_THRESHOLD,
};
