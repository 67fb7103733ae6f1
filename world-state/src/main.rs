//! `world-state`: see `world-state --help` and `docs/deploy.md`.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    bus::cli::init_logging();
    match world_state::service::run(world_state::service::Args::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("world-state: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
