//! `bgbg`, the BGBG program: the cell (its launcher and the tools of a
//! running cell), recording (record, inspect, replay), experiments (run,
//! bench, report) and the view (the `view` feature). `bgbg --help` lists the
//! commands; the library ([`deploy`]) holds them.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = deploy::cli::Cli::parse();
    match deploy::cli::execute(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("bgbg: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
