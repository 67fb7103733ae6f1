//! `tag-filter`: see `tag-filter --help`, `tag-filter detect --help`,
//! `docs/deploy.md` and `docs/perception.md`.

use clap::Parser;

/// `tag-filter detect`: AprilTags (and their poses) in image files.
#[derive(Debug, Parser)]
#[command(name = "tag-filter detect", version)]
struct DetectCli {
    #[command(flatten)]
    args: tag_filter::detect::DetectArgs,
}

/// `tag-filter bench`: accuracy and cost of detection and pose on
/// rendered scenes at known poses.
#[derive(Debug, Parser)]
#[command(name = "tag-filter bench", version)]
struct BenchCli {
    #[command(flatten)]
    args: tag_filter::bench::BenchArgs,
}

/// `tag-filter camera`: a camera process publishing frames on the bus.
#[derive(Debug, Parser)]
#[command(name = "tag-filter camera", version)]
struct CameraCli {
    #[command(flatten)]
    args: tag_filter::source::CameraArgs,
}

fn main() -> std::process::ExitCode {
    bus::cli::init_logging();
    // `tag-filter detect ...` works on files, `tag-filter bench` on renders, `tag-filter camera`
    // publishes frames; anything else is the bus process (whose command line deployments
    // already use).
    let first = std::env::args_os().nth(1);
    let result = if first.as_deref() == Some("detect".as_ref()) {
        let cli = DetectCli::parse_from(std::env::args_os().skip(1));
        tag_filter::detect::run(&cli.args)
    } else if first.as_deref() == Some("bench".as_ref()) {
        let cli = BenchCli::parse_from(std::env::args_os().skip(1));
        tag_filter::bench::run_all(&cli.args)
    } else if first.as_deref() == Some("camera".as_ref()) {
        let cli = CameraCli::parse_from(std::env::args_os().skip(1));
        tokio::runtime::Runtime::new()
            .map_err(anyhow::Error::from)
            .and_then(|rt| rt.block_on(tag_filter::source::run(&cli.args)))
    } else {
        let args = tag_filter::service::Args::parse();
        tokio::runtime::Runtime::new()
            .map_err(anyhow::Error::from)
            .and_then(|rt| rt.block_on(tag_filter::service::run(args)))
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tag-filter: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
