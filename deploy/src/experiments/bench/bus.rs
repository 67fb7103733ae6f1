//! `bgbg bench bus`: replanning latency across processes, beside zenoh's own
//! one-way latency measured in the same run, on the same topology.
//!
//! The benchmark runs its own small cell on loopback. This process is the
//! hub and plays world-state: it publishes snapshots (and the hand states
//! the agents need to plan). It runs in two phases:
//!
//! 1. **Baseline.** One `bgbg bench pong` process per arm (an echo like
//!    zenoh's own `z_pong`: a subscriber callback that puts the payload
//!    straight back). This process publishes a ping on one key, fanned out to
//!    every pong like a snapshot to every arm, at the same spacing as the
//!    snapshots of phase 2. One-way bus latency = half the round trip. A
//!    back-to-back ping-pong (no spacing, the machine kept hot) is reported
//!    beside it for reference.
//! 2. **Replanning.** The scenario's real `agent-arm` processes replace the
//!    pongs. Every snapshot carries a fresh sequence number and its
//!    publication time; every agent stamps the sub-goal it publishes with
//!    the snapshot sequence it planned on and the time it published.
//!    **Replanning latency** = sub-goal stamp − snapshot stamp: one bus hop,
//!    the wake-up, decoding, the planner tick and encoding, measured across
//!    processes with the host's one clock. The clock-free cross-check is the
//!    round trip from the snapshot to the arm's hand target arriving back
//!    here, beside the baseline's round trip.
//!
//! The planner tick is timed in this process on the same snapshot (same
//! build, same code as the agents).

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};

use agent_arm::planner::{HandView, Planner, TickInput, WorkMemory};
use agent_arm::service::views_from_snapshot;
use anyhow::{bail, Context, Result};
use bus::{
    encode, BusConfig, HandStateMsg, HandTarget, Keys, Node, Queue, Role, SnapshotComponent,
    SubGoalMsg, WirePose, WorldSnapshot,
};
use nalgebra::Isometry3;
use tokio::io::AsyncReadExt;
use tokio::process::{Child, Command};
use world_state::Scenario;
use zenoh::Wait;

use super::Spread;

/// Options of `bgbg bench bus`.
#[derive(Debug, Clone, clap::Args)]
pub struct BusBenchArgs {
    /// Scenario (arms and components).
    #[arg(long, default_value = "scenarios/square.toml")]
    pub scenario: PathBuf,
    /// Snapshots (and pings) to time.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub samples: u32,
    /// Hub endpoint for the benchmark's own cell.
    #[arg(long, default_value = "tcp/127.0.0.1:7457")]
    pub hub: String,
}

/// Options of the hidden `bgbg bench pong`: the baseline's echo process.
#[derive(Debug, Clone, clap::Args)]
pub struct PongArgs {
    /// Hub endpoint to connect to.
    #[arg(long)]
    pub hub: String,
    /// Key prefix of the benchmark's cell.
    #[arg(long)]
    pub prefix: String,
    /// Name of this echo (its reply key is `<prefix>/bench/pong/<name>`).
    #[arg(long)]
    pub name: String,
}

/// Agents tick at `tick_hz × AGENT_SPEED`; snapshots are spaced wider than
/// that period so no plan waits for its rate limit.
const AGENT_SPEED: f64 = 10.0;
/// Untimed rounds before each timed phase (connections, caches, routes).
const WARM_UP: u32 = 20;
/// How long one round waits for every reply.
pub const ROUND_TIMEOUT: Duration = Duration::from_millis(500);
/// Samples a subscriber of the replanning phase holds until read: zenoh's
/// default for a subscriber's channel.
const REPLY_QUEUE: usize = 256;

fn ping_key(prefix: &str) -> String {
    format!("{prefix}/bench/ping")
}

fn pong_key(prefix: &str, name: &str) -> String {
    format!("{prefix}/bench/pong/{name}")
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Echo pings until stdin closes (the benchmark holds the other end, so an
/// echo never outlives it). Like zenoh's `z_pong`: the subscriber callback
/// puts the payload straight back, express.
///
/// # Errors
/// A bus failure at start.
pub async fn pong(args: &PongArgs) -> Result<()> {
    let session = zenoh::open(
        BusConfig::member(&args.hub)
            .to_zenoh()
            .map_err(anyhow::Error::msg)?,
    )
    .await
    .map_err(zerr)?;
    let publisher = session
        .declare_publisher(pong_key(&args.prefix, &args.name))
        .express(true)
        .await
        .map_err(zerr)?;
    let _echo = session
        .declare_subscriber(ping_key(&args.prefix))
        .callback(move |sample| {
            let _ = publisher.put(sample.payload().clone()).wait();
        })
        .await
        .map_err(zerr)?;
    let mut stdin = tokio::io::stdin();
    let mut buf = [0u8; 64];
    while stdin.read(&mut buf).await.is_ok_and(|n| n > 0) {}
    Ok(())
}

/// A snapshot of the scenario's first random initial state (seed 0): every
/// component away from its goal, so each tick does a planner's real work.
fn snapshot(scenario: &Scenario, poses: &[Isometry3<f64>], seq: u64) -> WorldSnapshot {
    WorldSnapshot {
        seq,
        stamp_us: bus::now_us(),
        components: scenario
            .components
            .iter()
            .zip(poses)
            .map(|(c, pose)| SnapshotComponent {
                id: c.id.0,
                pose: WirePose::from_isometry(pose),
                goal: WirePose::from_isometry(&c.goal),
                goal_loss: 0.0,
                placed: false,
                held_by: None,
                stale: false,
            })
            .collect(),
    }
}

/// Median time of one planner tick on `snapshot`, µs, for every arm.
fn planner_tick_us(scenario: &Scenario, snapshot: &WorldSnapshot) -> Result<f64> {
    let views = views_from_snapshot(snapshot, scenario.components.len())
        .context("benchmark snapshot unusable")?;
    let mut times = Vec::new();
    for arm in &scenario.arms {
        let planner = Planner::for_scenario(arm, scenario);
        let hand = HandView {
            pose: arm.home,
            gripper_closed: false,
        };
        for _ in 0..2000 {
            let started = Instant::now();
            let out = planner.tick(&TickInput {
                hand: &hand,
                components: &views,
                peers: &[],
                published: None,
                memory: &WorkMemory::default(),
            });
            times.push(started.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(out);
        }
    }
    Spread::of(&times)
        .map(|s| s.median)
        .context("no planner ticks")
}

fn spawn_all<'a>(
    program: &std::path::Path,
    args_of: impl Fn(&str) -> Vec<String>,
    names: impl Iterator<Item = &'a str>,
) -> Result<Vec<Child>> {
    names
        .map(|name| {
            Command::new(program)
                .args(args_of(name))
                .stdin(Stdio::piped())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .kill_on_drop(true)
                .spawn()
                .with_context(|| format!("starting {}", program.display()))
        })
        .collect()
}

/// The baseline: ping every echo (`bgbg bench pong` processes on `prefix`)
/// until all answer (they start and connect at their own pace), then time
/// `rounds` fan-out round trips, `spacing` apart. Returns the round trips,
/// µs, of every echo in every timed round: `echoes × rounds` of them, each
/// within [`ROUND_TIMEOUT`].
///
/// # Errors
/// A bus failure, or no answer of every echo within 20 s.
pub async fn ping_pong(
    hub: &zenoh::Session,
    prefix: &str,
    echoes: usize,
    rounds: u32,
    spacing: Duration,
) -> Result<Vec<f64>> {
    let replies = hub
        .declare_subscriber(format!("{prefix}/bench/pong/*"))
        .await
        .map_err(zerr)?;
    let ping = hub
        .declare_publisher(ping_key(prefix))
        .express(true)
        .await
        .map_err(zerr)?;
    let mut round_trips = Vec::new();
    let mut round = 0u64;
    let mut answered_rounds = 0u32;
    let started = Instant::now();
    while answered_rounds < rounds + WARM_UP {
        if answered_rounds == 0 && started.elapsed() > Duration::from_secs(20) {
            bail!("the echo processes did not answer within 20 s");
        }
        tokio::time::sleep(spacing).await;
        round += 1;
        let sent = Instant::now();
        ping.put(round.to_le_bytes().to_vec()).await.map_err(zerr)?;
        let mut got: HashMap<String, f64> = HashMap::new();
        let deadline = tokio::time::Instant::now() + ROUND_TIMEOUT;
        while got.len() < echoes {
            let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, replies.recv_async()).await
            else {
                break;
            };
            if sample.payload().to_bytes().as_ref() == round.to_le_bytes() {
                got.entry(sample.key_expr().as_str().to_owned())
                    .or_insert_with(|| sent.elapsed().as_secs_f64() * 1e6);
            }
        }
        if got.len() == echoes {
            answered_rounds += 1;
            if answered_rounds > WARM_UP {
                round_trips.extend(got.into_values());
            }
        }
    }
    Ok(round_trips)
}

/// What the replanning phase measured, µs.
struct Replanning {
    latency: Vec<f64>,
    round_trip_to_target: Vec<f64>,
}

async fn replanning(
    hub: &Node,
    scenario: &Scenario,
    poses: &[Isometry3<f64>],
    keys: &Keys,
    samples: u32,
    spacing: Duration,
) -> Result<Replanning> {
    let subgoals = hub
        .subscriber::<SubGoalMsg>(keys.all_subgoals(), Queue::Fifo(REPLY_QUEUE))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let targets = hub
        .subscriber::<HandTarget>(keys.all_targets(), Queue::Fifo(REPLY_QUEUE))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let hub = hub.session();
    // Published as world-state publishes snapshots.
    let qos = bus::qos_for(bus::Stream::WorldState);
    let snap_pub = hub
        .declare_publisher(keys.world_snapshot())
        .encoding(bus::encoding_of::<WorldSnapshot>())
        .express(qos.express)
        .priority(qos.priority)
        .congestion_control(qos.congestion_control)
        .await
        .map_err(zerr)?;
    let mut state_pubs = Vec::new();
    for arm in &scenario.arms {
        state_pubs.push((
            arm.id.0,
            arm.home,
            hub.declare_publisher(keys.arm_state(&arm.name))
                .await
                .map_err(zerr)?,
        ));
    }
    let arms = scenario.arms.len();
    let mut out = Replanning {
        latency: Vec::new(),
        round_trip_to_target: Vec::new(),
    };
    let mut seq = 0u64;
    let mut answered = 0u32;
    let started = Instant::now();
    while answered < samples + WARM_UP {
        if answered == 0 && started.elapsed() > Duration::from_secs(20) {
            bail!("the agents did not answer within 20 s");
        }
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
            p.put(encode(&msg)?).await.map_err(zerr)?;
        }
        seq += 1;
        let snap = snapshot(scenario, poses, seq);
        let sent = Instant::now();
        snap_pub.put(encode(&snap)?).await.map_err(zerr)?;
        // Per arm: the sub-goal's (latency, tick seq); the targets that
        // arrived, by (arm, tick seq), in whatever order the priorities
        // deliver them (targets travel on a higher priority than sub-goals).
        let mut planned: HashMap<u16, (f64, u64)> = HashMap::new();
        let mut targeted: HashMap<(u16, u64), f64> = HashMap::new();
        let complete = |planned: &HashMap<u16, (f64, u64)>, targeted: &HashMap<(u16, u64), f64>| {
            planned.len() == arms
                && planned
                    .iter()
                    .all(|(arm, (_, tick))| targeted.contains_key(&(*arm, *tick)))
        };
        let deadline = tokio::time::Instant::now() + ROUND_TIMEOUT;
        while !complete(&planned, &targeted) {
            tokio::select! {
                m = tokio::time::timeout_at(deadline, subgoals.recv()) => {
                    let Ok(Some(m)) = m else { break };
                    if m.snapshot_seq == seq {
                        #[allow(clippy::cast_precision_loss)]
                        let latency = m.stamp_us.saturating_sub(snap.stamp_us) as f64;
                        planned.entry(m.arm).or_insert((latency, m.seq));
                    }
                }
                t = tokio::time::timeout_at(deadline, targets.recv()) => {
                    let Ok(Some(t)) = t else { break };
                    targeted
                        .entry((t.arm, t.seq))
                        .or_insert_with(|| sent.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
        if complete(&planned, &targeted) {
            answered += 1;
            if answered > WARM_UP {
                for (arm, (latency, tick)) in planned {
                    out.latency.push(latency);
                    out.round_trip_to_target.extend(targeted.get(&(arm, tick)));
                }
            }
        }
    }
    Ok(out)
}

/// What `bgbg bench bus` reports, µs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusFigures {
    /// One-way bus latency: half of each paced ping-pong round trip.
    pub one_way: Spread,
    /// The same, pinged back to back (the machine kept hot).
    pub one_way_back_to_back: Spread,
    /// The paced ping-pong round trips.
    pub round_trip: Spread,
    /// Sub-goal stamp minus the snapshot's stamp it was planned on.
    pub replanning_latency: Spread,
    /// From the snapshot's publication to the arm's hand target arriving
    /// back (the clock-free cross-check, beside [`Self::round_trip`]).
    pub round_trip_to_target: Spread,
    /// The median planner tick on the benchmark's snapshot.
    pub planner_tick_us: f64,
}

impl BusFigures {
    /// The figures of the paced and back-to-back round trips of the
    /// baseline, the replanning phase and the planner tick.
    ///
    /// # Errors
    /// A phase without samples.
    fn of(paced: &[f64], hot: &[f64], measured: &Replanning, planner_tick_us: f64) -> Result<Self> {
        let half = |v: &[f64]| v.iter().map(|r| r / 2.0).collect::<Vec<f64>>();
        Ok(Self {
            one_way: Spread::of(&half(paced)).context("no ping-pong samples")?,
            one_way_back_to_back: Spread::of(&half(hot)).context("no ping-pong samples")?,
            round_trip: Spread::of(paced).context("no ping-pong samples")?,
            replanning_latency: Spread::of(&measured.latency).context("no latency samples")?,
            round_trip_to_target: Spread::of(&measured.round_trip_to_target)
                .context("no latency samples")?,
            planner_tick_us,
        })
    }

    /// The target's bound on the median replanning latency: 1.2 × the
    /// median one-way bus latency plus the planner tick.
    #[must_use]
    pub fn bound_us(&self) -> f64 {
        1.2 * self.one_way.median + self.planner_tick_us
    }

    /// Whether the median replanning latency is within [`Self::bound_us`].
    #[must_use]
    pub fn target_met(&self) -> bool {
        self.replanning_latency.median <= self.bound_us()
    }
}

fn line(name: &str, s: &Spread) {
    out!(
        "{name} median={:.0} p90={:.0} p99={:.0} max={:.0}",
        s.median,
        s.p90,
        s.p99,
        s.max
    );
}

/// Run the benchmark and print the figures.
///
/// # Errors
/// Missing programs or a bus failure.
pub async fn bench_bus(args: &BusBenchArgs) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let poses = sim::sample_initial_poses(&scenario, 0)?;
    let prefix = format!("bench-{}", std::process::id());
    let keys = Keys::new(&prefix)?;
    let hub = Node::open(
        &BusConfig::hub(&args.hub),
        keys.clone(),
        Role::Tool,
        "bench-bus",
    )
    .await
    .map_err(|e| anyhow::anyhow!("listening on {}: {e}", args.hub))?;
    let spacing = Duration::from_secs_f64(1.2 / (scenario.runtime.tick_hz * AGENT_SPEED));
    let exe = std::env::current_exe().context("locating bgbg")?;
    let names = || scenario.arms.iter().map(|a| a.name.as_str());
    let arms = scenario.arms.len();

    // Phase 1: the baseline, one echo process per arm.
    let pongs = spawn_all(
        &exe,
        |name| {
            [
                "bench", "pong", "--hub", &args.hub, "--prefix", &prefix, "--name", name,
            ]
            .map(str::to_owned)
            .to_vec()
        },
        names(),
    )?;
    let paced = ping_pong(hub.session(), &prefix, arms, args.samples, spacing).await?;
    let hot = ping_pong(hub.session(), &prefix, arms, args.samples, Duration::ZERO).await?;
    drop(pongs);

    // Phase 2: the agents under test.
    let agents = spawn_all(
        &exe.with_file_name("agent-arm"),
        |name| {
            let speed = AGENT_SPEED.to_string();
            let scenario_path = args.scenario.display().to_string();
            [
                "--arm",
                name,
                "--scenario",
                &scenario_path,
                "--prefix",
                &prefix,
                "--hub",
                &args.hub,
                "--speed",
                &speed,
                // This benchmark plays the bridges itself and declares no
                // ready token.
                "--require-bridge-ready=false",
            ]
            .map(str::to_owned)
            .to_vec()
        },
        names(),
    )?;
    let measured = replanning(&hub, &scenario, &poses, &keys, args.samples, spacing).await?;
    drop(agents);
    let tick_us = planner_tick_us(&scenario, &snapshot(&scenario, &poses, 0))?;

    let figures = BusFigures::of(&paced, &hot, &measured, tick_us)?;
    out!(
        "samples={} arms={arms} spacing_us={:.0}",
        args.samples,
        spacing.as_secs_f64() * 1e6
    );
    line("one_way_bus_us", &figures.one_way);
    line("one_way_bus_back_to_back_us", &figures.one_way_back_to_back);
    out!("planner_tick_us median={tick_us:.1}");
    line("replanning_latency_us", &figures.replanning_latency);
    line("ping_pong_round_trip_us", &figures.round_trip);
    line("round_trip_to_target_us", &figures.round_trip_to_target);
    out!(
        "target: median replanning latency {:.0} us <= 1.2 x {:.0} + {:.1} = {:.0} us: {}",
        figures.replanning_latency.median,
        figures.one_way.median,
        tick_us,
        figures.bound_us(),
        if figures.target_met() {
            "met"
        } else {
            "NOT met"
        }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figures_halve_the_round_trips_and_judge_the_median_against_the_bound() {
        // Round trips of 100..=300 µs: one way is half of each.
        let paced: Vec<f64> = (0..=200).map(|i| 100.0 + f64::from(i)).collect();
        let hot = [40.0, 60.0, f64::NAN];
        let measured = Replanning {
            latency: vec![150.0, 130.0, 140.0],
            round_trip_to_target: vec![400.0, 500.0],
        };
        let f = BusFigures::of(&paced, &hot, &measured, 20.0).expect("figures");
        assert_eq!(f.round_trip.median, 200.0);
        assert_eq!(f.one_way.median, 100.0);
        assert_eq!(f.one_way.max, 150.0);
        assert!((f.one_way.p90 - 140.0).abs() < 1e-9, "{:?}", f.one_way);
        // A sample that is no number is left out, not a NaN figure.
        assert_eq!(f.one_way_back_to_back.median, 25.0);
        assert_eq!(f.replanning_latency.median, 140.0);
        assert_eq!(f.round_trip_to_target.max, 500.0);
        // 1.2 × 100 + 20 = 140: a median of 140 meets it, 141 does not.
        assert!((f.bound_us() - 140.0).abs() < 1e-9);
        assert!(f.target_met());
        let slower = Replanning {
            latency: vec![141.0],
            ..measured
        };
        assert!(!BusFigures::of(&paced, &hot, &slower, 20.0)
            .expect("figures")
            .target_met());
        // No samples: an error naming them, not a panic.
        let none = Replanning {
            latency: Vec::new(),
            round_trip_to_target: Vec::new(),
        };
        assert!(BusFigures::of(&paced, &hot, &none, 20.0).is_err());
        assert!(BusFigures::of(&[], &hot, &slower, 20.0).is_err());
    }
}
