//! `sim-world`: see `sim-world --help` and `docs/deploy.md`.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    bus::cli::init_logging();
    match sim::world::run(sim::world::Args::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim-world: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
