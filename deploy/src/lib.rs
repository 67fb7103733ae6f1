//! The `bgbg` program's library, in four rooms:
//!
//! - [`cell`]: the multi-process cell: its launcher (`bgbg launch`, one OS
//!   process per role and arm, supervised) and the tools of a running cell
//!   (`status`, `spy`, the latched e-stop `estop`, an arm's `fault-reset`,
//!   `goals record`);
//! - [`recording`]: a cell's bus in an MCAP file (`record`), what a file
//!   holds (`inspect`) and its messages published again (`replay`);
//! - [`experiments`]: one simulated assembly in one process (`run`), the
//!   paper's experiments (`bench`) and its evaluation from run directories
//!   (`report`: Table I and the figures);
//! - `view` (the `view` feature): a cell, live or recorded, in Rerun.
//!
//! [`cli`] is the command line that dispatches to them.
//!
//! One simulated assembly in one process, as `bgbg run` does it
//! (deterministic: the same scenario and seed give the same run):
//!
//! ```
//! use std::path::Path;
//!
//! let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/handover.toml");
//! let scenario = world_state::Scenario::load(&path).expect("a shipped scenario");
//! let episode = deploy::run_episode(&scenario, 1, deploy::RunOptions::default())
//!     .expect("a run");
//! assert!(episode.assembled, "the hand-over assembles");
//! let again = deploy::run_episode(&scenario, 1, deploy::RunOptions::default())
//!     .expect("a run");
//! assert_eq!(episode.steps_to_assemble(), again.steps_to_assemble());
//! ```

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

pub mod calibrate;
pub mod cell;
pub mod cli;
pub mod experiments;
pub mod payload;
pub mod recording;
#[cfg(feature = "view")]
pub mod view;

pub use experiments::assembly::{
    run_episode, ArmStep, Episode, EpisodeError, RunOptions, StepRecord, CONVERGENCE_THRESHOLD,
};
/// `bgbg replay`'s plan, at its former path ([`recording::replay`]).
pub use recording::replay;

/// The per-arm counts of a simulated run at their former path (now in
/// [`experiments::assembly`]).
pub mod report {
    pub use crate::experiments::assembly::{arm_summaries, holders, ArmSummary};
}
