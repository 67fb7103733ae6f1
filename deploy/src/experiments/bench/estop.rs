//! `bgbg bench estop`: how fast the e-stop stops a running cell. Each run
//! launches a cell (`bgbg launch`, the chosen arm backend), lets its arms move
//! for a while, engages the e-stop as `bgbg estop` does, and reads from every
//! bridge's status (`estop_times`, wall clock of one host) when it saw the
//! e-stop, when it sent its stop (`ros2`) and its last command that still
//! moved the arm, each counted from the e-stop's own stamp. Figures, not a
//! pass/fail test (`docs/kinova.md`).

use std::path::PathBuf;
use std::process::{ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use bus::Role;

use crate::cell::estop::EStopArgs;
use crate::cell::launch::ArmBackendChoice;
use crate::cell::{statuses, tool_session, CellArgs};

/// Options of `bgbg bench estop`.
#[derive(Debug, Clone, clap::Args)]
pub struct EstopBenchArgs {
    /// Scenario file (TOML).
    #[arg(long, default_value = "scenarios/torso.toml")]
    pub scenario: PathBuf,
    /// How the bridges drive the arms (`ros2` needs `--python`, as `bgbg
    /// launch`).
    #[arg(long, value_enum, default_value = "sim")]
    pub arm_backend: ArmBackendChoice,
    /// Number of runs (seeds S..S+N-1).
    #[arg(long, default_value_t = 5)]
    pub runs: u64,
    /// First seed S.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Engage the e-stop this long (wall clock, s) after every bridge is
    /// driving its arm.
    #[arg(long, default_value_t = 3.0)]
    pub after_s: f64,
    /// `--arm-backend ros2`: the Python of the stand-ins.
    #[arg(long)]
    pub python: Option<PathBuf>,
}

/// One bridge's figures of one run, ms after the e-stop's stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Figures {
    seen_ms: f64,
    stop_sent_ms: Option<f64>,
    last_moving_ms: f64,
}

fn ms_after(later: Option<u64>, stamp: u64) -> Option<f64> {
    #[allow(clippy::cast_precision_loss)]
    later.map(|t| (t as f64 - stamp as f64) / 1000.0)
}

/// The figures in one bridge status, if it has seen the e-stop.
fn figures(status: &serde_json::Value) -> Option<Figures> {
    let t = &status["estop_times"];
    let stamp = t["engaged_us"].as_u64()?;
    Some(Figures {
        seen_ms: ms_after(t["seen_us"].as_u64(), stamp)?,
        stop_sent_ms: ms_after(t["stop_sent_us"].as_u64(), stamp),
        last_moving_ms: ms_after(t["last_moving_us"].as_u64(), stamp)?,
    })
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("a free loopback port")?
        .port())
}

async fn bridge_statuses(
    session: &zenoh::Session,
    keys: &bus::Keys,
) -> Result<Vec<serde_json::Value>> {
    let prefix = keys.status(Role::Bridge, "");
    Ok(statuses(session, keys, Duration::from_secs(1))
        .await?
        .into_iter()
        .filter(|(k, _)| k.starts_with(&prefix))
        .filter_map(|(_, text)| serde_json::from_str(&text).ok())
        .collect())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Run the benchmark and print its figures.
///
/// # Errors
/// A cell that does not start, or an e-stop no bridge saw.
pub async fn estop_bench(args: &EstopBenchArgs) -> Result<ExitCode> {
    let exe = std::env::current_exe().context("locating bgbg")?;
    let scenario = world_state::Scenario::load(&args.scenario)?;
    let mut all: Vec<(u64, String, Figures)> = Vec::new();
    for seed in args.seed..args.seed + args.runs {
        let port = free_port()?;
        let dir = std::env::temp_dir().join(format!("bgbg-estop-bench-{port}"));
        let cell = CellArgs {
            prefix: format!("estop-bench-{port}"),
            hub: format!("tcp/127.0.0.1:{port}"),
        };
        let backend = match args.arm_backend {
            ArmBackendChoice::Sim => "sim",
            ArmBackendChoice::Ros2 => "ros2",
        };
        let mut launch = tokio::process::Command::new(&exe);
        launch
            .args(["launch", "--scenario"])
            .arg(&args.scenario)
            .args(["--seed", &seed.to_string(), "--arm-backend", backend])
            .args([
                "--hub",
                &cell.hub,
                "--prefix",
                &cell.prefix,
                "--timeout",
                "90",
            ])
            .arg("--run-dir")
            .arg(&dir)
            .arg("--linger")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .kill_on_drop(true);
        if let Some(p) = &args.python {
            launch.arg("--python").arg(p);
        }
        let mut child = launch.spawn().context("starting bgbg launch")?;
        tokio::time::sleep(Duration::from_secs(1)).await;
        let keys = cell.keys()?;
        let session = tool_session(&cell.hub).await?;
        // Every bridge driving its arm.
        let started = Instant::now();
        loop {
            let bridges = bridge_statuses(&session, &keys).await?;
            let driving =
                bridges.len() == scenario.arms.len() && bridges.iter().all(|b| b["ready"] == true);
            if driving {
                break;
            }
            if started.elapsed() > Duration::from_secs(30) {
                bail!("seed {seed}: the bridges were not all driving after 30 s");
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        tokio::time::sleep(Duration::from_secs_f64(args.after_s.max(0.0))).await;
        let estop = EStopArgs {
            reset: false,
            by: Some("bgbg bench estop".into()),
            cell: cell.clone(),
        };
        crate::cell::estop::estop(&estop).await?;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        for b in bridge_statuses(&session, &keys).await? {
            let name = b["name"].as_str().unwrap_or("?").to_owned();
            match figures(&b) {
                Some(f) => all.push((seed, name, f)),
                None => bail!("seed {seed}: bridge {name} never saw the e-stop: {b}"),
            }
        }
        // SIGTERM: the launcher stops its cell (a SIGKILL would leave the
        // stand-ins behind it running).
        if let Some(pid) = child.id() {
            let _ = std::process::Command::new("kill")
                .arg("-TERM")
                .arg(pid.to_string())
                .status();
        }
        if tokio::time::timeout(Duration::from_secs(10), child.wait())
            .await
            .is_err()
        {
            let _ = child.start_kill();
            let _ = child.wait().await;
        }
        session.close().await.ok();
        let _ = std::fs::remove_dir_all(&dir);
    }
    out!(
        "{:>5} {:>8} {:>10} {:>12} {:>16}",
        "seed",
        "bridge",
        "seen ms",
        "stop sent ms",
        "last moving ms"
    );
    for (seed, name, f) in &all {
        out!(
            "{seed:>5} {name:>8} {:>10.1} {:>12} {:>16.1}",
            f.seen_ms,
            f.stop_sent_ms
                .map_or_else(|| "-".into(), |v| format!("{v:.1}")),
            f.last_moving_ms
        );
    }
    let seen: Vec<f64> = all.iter().map(|(_, _, f)| f.seen_ms).collect();
    let moving: Vec<f64> = all.iter().map(|(_, _, f)| f.last_moving_ms).collect();
    let worst = moving.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    out!(
        "{} bridges over {} runs ({backend}): e-stop seen after {:.1} ms median; last moving \
         command {:.1} ms median, {worst:.1} ms at worst, after the e-stop's stamp",
        all.len(),
        args.runs,
        median(seen),
        median(moving),
        backend = match args.arm_backend {
            ArmBackendChoice::Sim => "sim",
            ArmBackendChoice::Ros2 => "ros2",
        }
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_count_from_the_estops_own_stamp() {
        let s = serde_json::json!({"estop_times": {
            "engaged_us": 1_000_000u64, "seen_us": 1_002_500u64,
            "stop_sent_us": 1_003_000u64, "last_moving_us": 999_000u64,
        }});
        let f = figures(&s).expect("seen");
        assert!((f.seen_ms - 2.5).abs() < 1e-9);
        assert_eq!(f.stop_sent_ms, Some(3.0));
        assert!((f.last_moving_ms + 1.0).abs() < 1e-9);
        let unseen = serde_json::json!({"estop_times": {"engaged_us": null}});
        assert_eq!(figures(&unseen), None);
        assert!((median(vec![3.0, 1.0, 2.0]) - 2.0).abs() < 1e-12);
    }
}
