//! `agent-arm`: see `agent-arm --help` and `docs/deploy.md`.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    bus::cli::init_logging();
    match agent_arm::service::run(agent_arm::service::Args::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agent-arm: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
