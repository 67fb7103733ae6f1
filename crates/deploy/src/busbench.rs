//! `bgbg bench bus`: replanning latency across processes, beside zenoh's own
//! one-way latency measured in the same run.
//!
//! The benchmark runs its own small cell on loopback: one `world-state`-like
//! publisher (this process) and the real `agent-arm` processes of the
//! scenario. Each published snapshot carries a fresh sequence number; every
//! agent stamps the sub-goal it publishes with the snapshot sequence it
//! planned on and its own wall-clock time. **Replanning latency** = the
//! sub-goal's stamp minus the snapshot's stamp (one bus hop plus the planner
//! tick, measured across processes with the host's one clock); also
//! reported, the round trip to this process (two hops). Baseline: zenoh's
//! one-way latency from a ping-pong between two sessions over the same hub
//! (half the round trip), measured in the same run.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use bus::{
    decode, encode, BusConfig, HandStateMsg, Keys, SnapshotComponent, SubGoalMsg, WirePose,
    WorldSnapshot,
};
use tokio::process::Command;
use world_state::Scenario;

use crate::bench::Spread;

/// Options of `bgbg bench bus`.
#[derive(Debug, Clone, clap::Args)]
pub struct BusBenchArgs {
    /// Scenario (arms and components).
    #[arg(long, default_value = "scenarios/square.toml")]
    pub scenario: PathBuf,
    /// Snapshots to time.
    #[arg(long, default_value_t = 300)]
    pub samples: u32,
    /// Hub endpoint for the benchmark's own cell.
    #[arg(long, default_value = "tcp/127.0.0.1:7457")]
    pub hub: String,
}

/// Agents tick at `tick_hz × AGENT_SPEED`; snapshots are spaced wider than
/// that period so no plan waits for its rate limit.
const AGENT_SPEED: f64 = 10.0;

fn snapshot(scenario: &Scenario, seq: u64) -> WorldSnapshot {
    WorldSnapshot {
        seq,
        stamp_us: bus::now_us(),
        components: scenario
            .components
            .iter()
            .map(|c| SnapshotComponent {
                id: c.id.0,
                pose: WirePose::from_isometry(&c.goal),
                goal: WirePose::from_isometry(&c.goal),
                goal_loss: 0.0,
                placed: true,
                held_by: None,
                stale: false,
            })
            .collect(),
    }
}

/// Run the benchmark and print the figures.
///
/// # Errors
/// Missing programs or a bus failure.
#[allow(clippy::too_many_lines)]
pub async fn bench_bus(args: &BusBenchArgs) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let prefix = format!("bench-{}", std::process::id());
    let keys = Keys::new(&prefix)?;
    let hub = zenoh::open(
        BusConfig::hub(&args.hub)
            .to_zenoh()
            .map_err(anyhow::Error::msg)?,
    )
    .await
    .map_err(|e| anyhow::anyhow!("listening on {}: {e}", args.hub))?;
    let peer = zenoh::open(
        BusConfig::member(&args.hub)
            .to_zenoh()
            .map_err(anyhow::Error::msg)?,
    )
    .await
    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");

    // Baseline: ping-pong between two sessions through the same hub.
    let ping_key = format!("{prefix}/bench/ping");
    let pong_key = format!("{prefix}/bench/pong");
    let ping_sub = peer.declare_subscriber(&ping_key).await.map_err(z)?;
    let pong_pub = peer
        .declare_publisher(pong_key.clone())
        .express(true)
        .await
        .map_err(z)?;
    let echo = tokio::spawn(async move {
        while let Ok(s) = ping_sub.recv_async().await {
            let _ = pong_pub.put(s.payload().to_bytes().to_vec()).await;
        }
    });
    let pong_sub = hub.declare_subscriber(&pong_key).await.map_err(z)?;
    let ping_pub = hub
        .declare_publisher(ping_key.clone())
        .express(true)
        .await
        .map_err(z)?;
    let mut one_way = Vec::new();
    for i in 0..(args.samples + 20) {
        let sent = Instant::now();
        ping_pub.put(i.to_le_bytes().to_vec()).await.map_err(z)?;
        if let Ok(Ok(_)) = tokio::time::timeout(Duration::from_secs(1), pong_sub.recv_async()).await
        {
            if i >= 20 {
                one_way.push(sent.elapsed().as_secs_f64() * 1e6 / 2.0);
            }
        }
    }
    echo.abort();

    // The agents under test, fed by this process: hand states and snapshots.
    let exe = std::env::current_exe().context("locating bgbg")?;
    let agent = exe.with_file_name("agent-arm");
    let mut children = Vec::new();
    for arm in &scenario.arms {
        children.push(
            Command::new(&agent)
                .args(["--arm", &arm.name, "--scenario"])
                .arg(&args.scenario)
                // Fast ticks: the tick period must not hide the latency.
                .args([
                    "--prefix",
                    &prefix,
                    "--hub",
                    &args.hub,
                    "--speed",
                    &AGENT_SPEED.to_string(),
                ])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .kill_on_drop(true)
                .spawn()
                .with_context(|| format!("starting {}", agent.display()))?,
        );
    }
    let subgoals = hub
        .declare_subscriber(keys.all_subgoals())
        .await
        .map_err(z)?;
    let snap_pub = hub
        .declare_publisher(keys.world_snapshot())
        .express(true)
        .priority(zenoh::qos::Priority::DataHigh)
        .await
        .map_err(z)?;
    let mut state_pubs = Vec::new();
    for arm in &scenario.arms {
        state_pubs.push((
            arm.id.0,
            arm.home,
            hub.declare_publisher(keys.arm_state(&arm.name))
                .await
                .map_err(z)?,
        ));
    }
    let arms = scenario.arms.len();
    let mut latencies = Vec::new();
    let mut round_trips = Vec::new();
    let mut seq = 0u64;
    let mut warm = 0;
    let mut timed = 0;
    let spacing = Duration::from_secs_f64(1.2 / (scenario.runtime.tick_hz * AGENT_SPEED));
    while timed < args.samples {
        tokio::time::sleep(spacing).await;
        for (id, home, p) in &state_pubs {
            let msg = HandStateMsg {
                arm: *id,
                seq,
                stamp_us: bus::now_us(),
                pose: WirePose::from_isometry(home),
                gripper_closed: false,
                halted: false,
            };
            p.put(encode(&msg)?).await.map_err(z)?;
        }
        seq += 1;
        let sent = Instant::now();
        snap_pub
            .put(encode(&snapshot(&scenario, seq))?)
            .await
            .map_err(z)?;
        let sent_us = bus::now_us();
        let mut got: HashMap<u16, (f64, f64)> = HashMap::new();
        let deadline = tokio::time::Instant::now() + Duration::from_millis(500);
        while got.len() < arms {
            let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, subgoals.recv_async()).await
            else {
                break;
            };
            if let Ok(m) = decode::<SubGoalMsg>(&sample.payload().to_bytes()) {
                if m.snapshot_seq == seq {
                    #[allow(clippy::cast_precision_loss)]
                    let one_hop = m.stamp_us.saturating_sub(sent_us) as f64;
                    got.entry(m.arm)
                        .or_insert_with(|| (one_hop, sent.elapsed().as_secs_f64() * 1e6));
                }
            }
        }
        if got.len() == arms {
            if warm < 20 {
                warm += 1;
            } else {
                latencies.extend(got.values().map(|v| v.0));
                round_trips.extend(got.values().map(|v| v.1));
                timed += 1;
            }
        }
    }
    drop(children);
    let p99 = |v: &[f64]| {
        let mut sorted = v.to_vec();
        sorted.sort_by(f64::total_cmp);
        crate::bench::quantile(&sorted, 0.99).unwrap_or(f64::NAN)
    };
    let base = Spread::of(&one_way).context("no ping-pong samples")?;
    let lat = Spread::of(&latencies).context("no latency samples")?;
    let rtt = Spread::of(&round_trips).context("no latency samples")?;
    println!("samples={} arms={arms}", args.samples);
    println!(
        "one_way_bus_us median={:.0} p90={:.0} p99={:.0} max={:.0}",
        base.median,
        base.p90,
        p99(&one_way),
        base.max
    );
    println!(
        "round_trip_to_subgoal_us median={:.0} p90={:.0} p99={:.0} max={:.0}",
        rtt.median,
        rtt.p90,
        p99(&round_trips),
        rtt.max
    );
    println!(
        "replanning_latency_us median={:.0} p90={:.0} p99={:.0} max={:.0}",
        lat.median,
        lat.p90,
        p99(&latencies),
        lat.max
    );
    Ok(())
}
