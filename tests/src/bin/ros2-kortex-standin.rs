//! A stand-in for one arm's ros2_kortex with mock hardware, for the tests of
//! the bridge's `ros2` backend. It speaks rmw_zenoh's wire format on the
//! same keys a real driver would: it decodes and checks every
//! `JointTrajectory` it receives (attachment, CDR, joint names, sizes,
//! finite values, a positive `time_from_start`), lets the joint state follow
//! the last command as `mock_components/GenericSystem` does, and publishes
//! `sensor_msgs/JointState` at `--rate-hz` with attachments. It can stop
//! publishing joint states after `--joint-states-for-s` (a fault), and writes
//! what it saw to `--report` (JSON) when it ends after `--duration-s`;
//! without one it runs until stopped (`bgbg launch --arm-backend ros2`).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use kinova_bridge::gen3::{ArmModel, DOF};
use kinova_bridge::ros2::keys::{qualified, topic_key, JOINT_STATE, JOINT_TRAJECTORY};
use kinova_bridge::ros2::{decode, encode, Attachment, JointState, JointTrajectory};

#[derive(Debug, Parser)]
#[command(name = "ros2-kortex-standin")]
struct Args {
    /// Endpoint to listen on (where the bridge's `--ros-router` points).
    #[arg(long)]
    listen: String,
    /// ROS domain id.
    #[arg(long, default_value_t = 0)]
    domain: u32,
    /// The arm's namespace.
    #[arg(long)]
    namespace: String,
    /// Prefix of the joint names.
    #[arg(long, default_value = "")]
    joint_prefix: String,
    /// Joint state rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Stop publishing joint states after this long, s (a fault).
    #[arg(long)]
    joint_states_for_s: Option<f64>,
    /// End after this long, s (default: run until stopped).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Where to write the report at the end (`--duration-s`).
    #[arg(long)]
    report: Option<PathBuf>,
}

fn check(sample: &zenoh::sample::Sample, names: &[String]) -> Result<Vec<f64>, String> {
    let attachment = sample.attachment().ok_or("no attachment")?;
    Attachment::from_bytes(&attachment.to_bytes()).map_err(|e| e.to_string())?;
    let msg: JointTrajectory = decode(&sample.payload().to_bytes()).map_err(|e| e.to_string())?;
    if msg.joint_names != names {
        return Err(format!("joint names {:?}", msg.joint_names));
    }
    let [point] = msg.points.as_slice() else {
        return Err(format!("{} points, not one", msg.points.len()));
    };
    if point.positions.len() != DOF
        || !(point.velocities.is_empty() || point.velocities.len() == DOF)
    {
        return Err("wrong sizes".into());
    }
    if !point
        .positions
        .iter()
        .chain(&point.velocities)
        .all(|v| v.is_finite())
    {
        return Err("non-finite value".into());
    }
    if point.time_from_start.sec == 0 && point.time_from_start.nanosec == 0 {
        return Err("zero time_from_start".into());
    }
    Ok(point.positions.clone())
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = Args::parse();
    let model = ArmModel::gen3()?;
    let names: Vec<String> = model.joint_names(&args.joint_prefix).to_vec();
    let config = bus::BusConfig::hub(&args.listen)
        .to_zenoh()
        .map_err(anyhow::Error::msg)?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let trajectory_key = topic_key(
        args.domain,
        &qualified(
            &args.namespace,
            "joint_trajectory_controller/joint_trajectory",
        ),
        &JOINT_TRAJECTORY,
    );
    let states_key = topic_key(
        args.domain,
        &qualified(&args.namespace, "joint_states"),
        &JOINT_STATE,
    );
    let trajectories = session
        .declare_subscriber(trajectory_key)
        .with(zenoh::handlers::FifoChannel::new(1024))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let start = Instant::now();
    let stop_states = args.joint_states_for_s.map(Duration::from_secs_f64);
    let mut position = vec![0.0; DOF]; // mock hardware starts with every joint at 0
    let (mut ok, mut bad, mut seq) = (0u64, 0u64, 0i64);
    let mut reasons: Vec<String> = Vec::new();
    let mut after_stop: Vec<f64> = Vec::new();
    let mut interval = tokio::time::interval(Duration::from_secs_f64(1.0 / args.rate_hz));
    let end = args.duration_s.map(Duration::from_secs_f64);
    while end.is_none_or(|end| start.elapsed() < end) {
        interval.tick().await;
        while let Ok(Some(sample)) = trajectories.try_recv() {
            match check(&sample, &names) {
                Ok(q) => {
                    ok += 1;
                    position = q;
                    if let Some(stop) = stop_states.filter(|s| start.elapsed() > *s) {
                        after_stop.push((start.elapsed() - stop).as_secs_f64());
                    }
                }
                Err(reason) => {
                    bad += 1;
                    if reasons.len() < 5 {
                        reasons.push(reason);
                    }
                }
            }
        }
        if stop_states.is_some_and(|s| start.elapsed() > s) {
            continue;
        }
        let msg = JointState {
            name: names.clone(),
            position: position.clone(),
            velocity: vec![0.0; DOF],
            effort: Vec::new(),
            ..JointState::default()
        };
        seq += 1;
        let stamp = i64::try_from(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0),
        )
        .unwrap_or(0);
        let attachment = Attachment {
            sequence: seq,
            stamp_ns: stamp,
            gid: [7; 16],
        };
        session
            .put(&states_key, encode(&msg)?)
            .attachment(attachment.to_bytes().to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let Some(report_path) = &args.report else {
        return Ok(());
    };
    let mut tokens = Vec::new();
    let replies = session
        .liveliness()
        .get(format!("@ros2_lv/{}/**", args.domain))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            tokens.push(sample.key_expr().as_str().to_owned());
        }
    }
    let report = serde_json::json!({
        "ok": ok,
        "bad": bad,
        "bad_reasons": reasons,
        "after_stop_s": after_stop,
        "last_position": position,
        "tokens": tokens,
    });
    std::fs::write(report_path, report.to_string()).context("writing the report")?;
    Ok(())
}
