//! A stand-in for one arm's ros2_kortex with mock hardware, for the tests of
//! the bridge's `ros2` backend. It speaks rmw_zenoh's wire format on the
//! same keys a real driver would: it decodes and checks every
//! `JointTrajectory` it receives (attachment, CDR, joint names, sizes,
//! finite values, a positive `time_from_start`), lets the joint state follow
//! the last command as `mock_components/GenericSystem` does, and publishes
//! `sensor_msgs/JointState` at `--rate-hz` with attachments (the arm's joints
//! and the gripper's knuckle). It serves the gripper's action as
//! `robotiq_gripper_controller` does (`send_goal` and `get_result` as
//! rmw_zenoh services: attachment checked and echoed, the goal decoded and
//! checked, the knuckle moved to it in `--gripper-stroke-s`, a newer goal
//! aborting the one in flight, the result answered when the goal ends).
//! Faults: it can stop publishing joint states after `--joint-states-for-s`
//! and refuse every gripper goal (`--refuse-gripper-goals`). It writes what
//! it saw to `--report` (JSON) when it ends after `--duration-s`; without
//! one it runs until stopped (`bgbg launch --arm-backend ros2`).

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use kinova_bridge::gen3::{ArmModel, DOF};
use kinova_bridge::ros2::attachment::now_ns;
use kinova_bridge::ros2::gripper::{self, GripperAction, GripperOutcome};
use kinova_bridge::ros2::keys::{
    action_part, qualified, service_key, topic_key, RosType, JOINT_STATE, JOINT_TRAJECTORY,
};
use kinova_bridge::ros2::msgs::{goal_status, Time, Uuid};
use kinova_bridge::ros2::{decode, encode, Attachment, JointState, JointTrajectory};
use zenoh::query::Query;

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
    /// Start the mock joints where the bridge starts this arm (at its home,
    /// `--arm` in this scenario) rather than all at 0, as an arm the
    /// operator has homed before the cell starts; a torso-mounted arm
    /// straight out at 0 would reach into the table.
    #[arg(long, requires = "arm")]
    scenario: Option<PathBuf>,
    /// The arm of `--scenario`.
    #[arg(long)]
    arm: Option<String>,
    /// The gripper controller's action.
    #[arg(long, value_enum, default_value = "parallel")]
    gripper_action: GripperAction,
    /// Refuse every gripper goal (a fault).
    #[arg(long)]
    refuse_gripper_goals: bool,
    /// Time for the knuckle to go from open to closed, s.
    #[arg(long, default_value_t = 0.5)]
    gripper_stroke_s: f64,
}

/// The gripper controller's side of the action.
struct GripperServer {
    action: GripperAction,
    joint: String,
    gid: [u8; 16],
    refuse: bool,
    position: f64,
    speed: f64,
    active: Option<(Uuid, f64)>,
    ended: HashMap<Uuid, GripperOutcome>,
    waiting: Vec<(Query, Uuid, i64)>,
    goals: u64,
    refused: u64,
    bad: u64,
    asked: Vec<f64>,
    reasons: Vec<String>,
}

/// A request's payload and the sequence number its attachment carries.
fn request_of(query: &Query) -> Result<(Vec<u8>, i64), String> {
    let attachment = query.attachment().ok_or("request without an attachment")?;
    let attachment = Attachment::from_bytes(&attachment.to_bytes()).map_err(|e| e.to_string())?;
    let payload = query.payload().ok_or("request without a payload")?;
    Ok((payload.to_bytes().to_vec(), attachment.sequence))
}

impl GripperServer {
    async fn reply(&self, query: &Query, sequence: i64, payload: Vec<u8>) -> Result<()> {
        let attachment = Attachment::now(sequence, self.gid);
        query
            .reply(query.key_expr().clone(), payload)
            .attachment(attachment.to_bytes().to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
    }

    fn note_bad(&mut self, why: String) {
        self.bad += 1;
        if self.reasons.len() < 5 {
            self.reasons.push(why);
        }
    }

    async fn on_send_goal(&mut self, query: Query) -> Result<()> {
        let (payload, sequence) = match request_of(&query) {
            Ok(r) => r,
            Err(why) => {
                self.note_bad(why);
                return Ok(());
            }
        };
        let goal = self
            .action
            .received_goal(&payload)
            .map_err(|e| e.to_string())
            .and_then(|g| {
                let named_ok =
                    self.action == GripperAction::GripperCommand || g.joint == self.joint;
                if !named_ok {
                    Err(format!("goal names joint {:?}", g.joint))
                } else if !(gripper::OPEN..=gripper::CLOSED).contains(&g.position) {
                    Err(format!("goal position {}", g.position))
                } else {
                    Ok(g)
                }
            });
        let accepted = match &goal {
            Ok(_) => !self.refuse,
            Err(why) => {
                self.note_bad(why.clone());
                false
            }
        };
        if let (true, Ok(goal)) = (accepted, goal) {
            self.goals += 1;
            self.asked.push(goal.position);
            if let Some((old, _)) = self.active.take() {
                self.ended
                    .insert(old, self.outcome(goal_status::ABORTED, false));
            }
            self.active = Some((goal.goal_id, goal.position));
        } else {
            self.refused += 1;
        }
        let stamp = Time::from_nanos(u64::try_from(now_ns()).unwrap_or(0)).unwrap_or_default();
        self.reply(&query, sequence, gripper::goal_response(accepted, stamp)?)
            .await
    }

    fn on_get_result(&mut self, query: Query) {
        match request_of(&query).and_then(|(payload, sequence)| {
            gripper::result_goal_id(&payload)
                .map(|id| (id, sequence))
                .map_err(|e| e.to_string())
        }) {
            Ok((id, sequence)) => self.waiting.push((query, id, sequence)),
            Err(why) => self.note_bad(why),
        }
    }

    fn outcome(&self, status: i8, reached_goal: bool) -> GripperOutcome {
        GripperOutcome {
            status,
            position: self.position,
            stalled: false,
            reached_goal,
        }
    }

    /// Move the knuckle for `dt` s; end the goal when it is there; answer
    /// the results of goals that ended (an unknown goal at once).
    async fn step(&mut self, dt: f64) -> Result<()> {
        if let Some((id, target)) = self.active {
            let step = self.speed * dt;
            self.position += (target - self.position).clamp(-step, step);
            if (target - self.position).abs() < 1e-9 {
                self.active = None;
                self.ended
                    .insert(id, self.outcome(goal_status::SUCCEEDED, true));
            }
        }
        let mut still = Vec::new();
        for (query, id, sequence) in std::mem::take(&mut self.waiting) {
            let outcome = match self.ended.get(&id) {
                Some(o) => *o,
                None if self.active.is_some_and(|(a, _)| a == id) => {
                    still.push((query, id, sequence));
                    continue;
                }
                None => self.outcome(goal_status::UNKNOWN, false),
            };
            let payload = self.action.result_response(&self.joint, &outcome)?;
            self.reply(&query, sequence, payload).await?;
        }
        self.waiting = still;
        Ok(())
    }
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
    let action = |part: &str, ty: RosType| {
        service_key(
            args.domain,
            &action_part(&args.namespace, gripper::ACTION, part),
            &ty,
        )
    };
    let send_goals = session
        .declare_queryable(action("send_goal", args.gripper_action.send_goal_type()))
        .complete(true)
        .with(zenoh::handlers::FifoChannel::new(64))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let get_results = session
        .declare_queryable(action("get_result", args.gripper_action.get_result_type()))
        .complete(true)
        .with(zenoh::handlers::FifoChannel::new(64))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut server = GripperServer {
        action: args.gripper_action,
        joint: format!("{}{}", args.joint_prefix, gripper::GRIPPER_JOINT),
        gid: [9; 16],
        refuse: args.refuse_gripper_goals,
        position: gripper::OPEN,
        speed: (gripper::CLOSED - gripper::OPEN) / args.gripper_stroke_s.max(1e-3),
        active: None,
        ended: HashMap::new(),
        waiting: Vec::new(),
        goals: 0,
        refused: 0,
        bad: 0,
        asked: Vec::new(),
        reasons: Vec::new(),
    };
    let start = Instant::now();
    let stop_states = args.joint_states_for_s.map(Duration::from_secs_f64);
    // Mock hardware starts with every joint at 0, unless told the arm's home.
    let mut position = match (&args.scenario, &args.arm) {
        (Some(path), Some(arm)) => {
            let (_, spec) = world_state::Scenario::load_for_arm(path, arm)?;
            let mount = spec
                .mount
                .as_ref()
                .with_context(|| format!("arm `{arm}` has no [arm.mount]"))?;
            kinova_bridge::service::gen3_for(&spec, mount)?
                .joints()
                .q
                .iter()
                .copied()
                .collect()
        }
        _ => vec![0.0; DOF],
    };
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
        while let Ok(Some(query)) = send_goals.try_recv() {
            server.on_send_goal(query).await?;
        }
        while let Ok(Some(query)) = get_results.try_recv() {
            server.on_get_result(query);
        }
        server.step(1.0 / args.rate_hz).await?;
        if stop_states.is_some_and(|s| start.elapsed() > s) {
            continue;
        }
        let msg = JointState {
            name: names
                .iter()
                .cloned()
                .chain([server.joint.clone()])
                .collect(),
            position: position.iter().copied().chain([server.position]).collect(),
            velocity: vec![0.0; DOF + 1],
            effort: Vec::new(),
            ..JointState::default()
        };
        seq += 1;
        let attachment = Attachment::now(seq, [7; 16]);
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
        "gripper": {
            "goals": server.goals,
            "refused": server.refused,
            "bad": server.bad,
            "bad_reasons": server.reasons,
            "asked": server.asked,
            "position": server.position,
        },
        "tokens": tokens,
    });
    std::fs::write(report_path, report.to_string()).context("writing the report")?;
    Ok(())
}
