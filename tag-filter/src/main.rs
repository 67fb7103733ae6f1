//! `tag-filter`: see `tag-filter --help` and `docs/deploy.md`.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    bus::cli::init_logging();
    match tag_filter::service::run(tag_filter::service::Args::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tag-filter: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
