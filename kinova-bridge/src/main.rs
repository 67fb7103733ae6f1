//! `kinova-bridge`: see `kinova-bridge --help` and `docs/deploy.md`.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    bus::cli::init_logging();
    match kinova_bridge::service::run(kinova_bridge::service::Args::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kinova-bridge: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
