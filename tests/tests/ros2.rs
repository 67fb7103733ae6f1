//! The bridge's `ros2` backend against a stand-in for ros2_kortex that shares
//! none of its code: `tests/standins/ros2_kortex_standin.py`, an independent
//! Python implementation of ROS 2 over zenoh (eclipse-zenoh for the bus,
//! rosbags for CDR and type hashes) that applies the joint trajectory
//! controller's own acceptance rules, interpolates over `time_from_start`,
//! publishes wrapped joint states at 1 kHz, serves the gripper's action and
//! the fault controller, and faults on command.
//!
//! Needs a Python with `eclipse-zenoh` and `rosbags` (`BGBG_PYTHON`, which
//! `.ci/run` sets); without one each test prints `SKIPPED` and passes.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bus::{BusConfig, Gripper, HandStateMsg, HandTarget, WirePose};
use kinova_bridge::gen3::{ArmModel, Joints};
use kinova_bridge::joint_motion::JointState;
use kinova_bridge::ros2::keys::{topic_key, Distro, JOINT_TRAJECTORY};
use kinova_bridge::ros2::{encode, Attachment, Duration as RosDuration, JointTrajectory};
use serde_json::{json, Value};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn program(name: &str) -> PathBuf {
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let exe = std::env::current_exe().expect("test executable");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join(name)
}

/// The stand-ins and bridges of these tests share two cores with each other
/// and with the cell tests' processes: one rig at a time.
fn one_rig_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// One ros2_kortex stand-in process.
struct Standin {
    child: Child,
    control: String,
}

impl Standin {
    fn start(python: &Path, ros: u16, initial: &Joints, extra: &[&str]) -> Self {
        let control = format!("standin-test-{ros}");
        let q: Vec<String> = initial.iter().map(|v| format!("{v:.6}")).collect();
        let mut child = Command::new(python)
            .arg("-u")
            .arg(tests::ros2_standin_script())
            .args(["--listen", &format!("tcp/127.0.0.1:{ros}")])
            // One argument: a value starting with '-' would read as an option.
            .arg(format!("--initial-joints={}", q.join(",")))
            .args(["--control", &control])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .expect("stand-in starts");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if line.contains("standin ready") {
                    let _ = tx.send(());
                }
            }
        });
        rx.recv_timeout(Duration::from_secs(20))
            .expect("the stand-in says `standin ready` within 20 s");
        Self { child, control }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Standin {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The left arm of the gen3 pair alone on the `ros2` backend: its bus hub, a
/// session on it, a session on the ROS side, the stand-in and the bridge.
struct Rig {
    dir: tempfile::TempDir,
    arm: &'static str,
    arm_id: u16,
    ros: u16,
    hub: String,
    prefix: String,
    rt: tokio::runtime::Runtime,
    session: zenoh::Session,
    ros_session: zenoh::Session,
    home: Joints,
    standin: Option<Standin>,
    bridge: Option<Child>,
    world: Option<Child>,
    seq: u64,
}

impl Rig {
    /// The left arm of the gen3 pair.
    fn new(python: PathBuf, standin_args: &[&str], bridge_args: &[&str]) -> Self {
        // The right arm keeps no mount here, so no unheard-of peer holds the
        // left one (it would: a mounted peer never heard from cannot be
        // judged).
        let pair = std::fs::read_to_string(tests::scenario_path("gen3-pair")).expect("gen3-pair");
        let right_mount =
            "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [0.75, 0.0, 0.3, 180.0]\n";
        assert!(pair.contains(right_mount));
        Self::with(
            python,
            &pair.replace(right_mount, ""),
            ("left", 0),
            standin_args,
            bridge_args,
        )
    }

    /// `arm` (name, id) of the scenario `text` alone on the `ros2` backend.
    fn with(
        python: PathBuf,
        text: &str,
        (arm, arm_id): (&'static str, u16),
        standin_args: &[&str],
        bridge_args: &[&str],
    ) -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        let scenario = dir.path().join("one-arm.toml");
        std::fs::write(&scenario, text).expect("write");
        let (_, left) =
            world_state::Scenario::load_for_arm(&scenario, arm).expect("one-arm scenario");
        let home = kinova_bridge::service::gen3_for(&left, left.mount.as_ref().expect("mount"))
            .expect("home")
            .joints()
            .q;
        let (ros, hub_port) = (free_port(), free_port());
        let hub = format!("tcp/127.0.0.1:{hub_port}");
        let rt = tokio::runtime::Runtime::new().expect("runtime");
        let prefix = format!("ros2test-{hub_port}");
        let session = rt
            .block_on(async {
                let config = BusConfig::hub(&hub).to_zenoh()?;
                zenoh::open(config).await.map_err(|e| e.to_string())
            })
            .expect("hub session");
        let standin = Standin::start(&python, ros, &home, standin_args);
        let ros_session = rt
            .block_on(async {
                let config = BusConfig::member(&format!("tcp/127.0.0.1:{ros}")).to_zenoh()?;
                zenoh::open(config).await.map_err(|e| e.to_string())
            })
            .expect("ROS-side session");
        let mut rig = Self {
            dir,
            arm,
            arm_id,
            ros,
            hub,
            prefix,
            rt,
            session,
            ros_session,
            home,
            standin: Some(standin),
            bridge: None,
            world: None,
            seq: 0,
        };
        rig.start_bridge(bridge_args);
        rig
    }

    fn scenario(&self) -> PathBuf {
        self.dir.path().join("one-arm.toml")
    }

    fn start_bridge(&mut self, extra: &[&str]) {
        let bridge = Command::new(program("kinova-bridge"))
            .args(["--arm", self.arm, "--scenario"])
            .arg(self.scenario())
            .args([
                "--backend",
                "ros2",
                "--ros-router",
                &format!("tcp/127.0.0.1:{}", self.ros),
            ])
            .args(["--hub", &self.hub, "--prefix", &self.prefix])
            .args(extra)
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("bridge starts");
        self.bridge = Some(bridge);
    }

    /// world-state, so the e-stop latch outlives a bridge.
    fn start_world_state(&mut self) {
        let world = Command::new(program("world-state"))
            .arg("--scenario")
            .arg(self.scenario())
            .args(["--hub", &self.hub, "--prefix", &self.prefix])
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("world-state starts");
        self.world = Some(world);
    }

    fn states(
        &self,
    ) -> zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>> {
        self.rt
            .block_on(async {
                self.session
                    .declare_subscriber(format!("{}/arm/{}/state", self.prefix, self.arm))
                    .with(zenoh::handlers::RingChannel::new(1))
                    .await
            })
            .expect("subscribe")
    }

    fn target(&mut self, target: &nalgebra::Isometry3<f64>, gripper: Gripper) {
        self.seq += 1;
        let msg = HandTarget {
            arm: self.arm_id,
            seq: self.seq,
            stamp_us: bus::now_us(),
            pose: WirePose::from_isometry(target),
            gripper,
        };
        let bytes = bus::encode(&msg).expect("encode");
        self.rt
            .block_on(async {
                self.session
                    .put(format!("{}/arm/{}/target", self.prefix, self.arm), bytes)
                    .encoding(bus::encoding_of::<HandTarget>())
                    .await
            })
            .expect("put");
    }

    fn get_json(&self, session: &zenoh::Session, key: &str) -> Option<Value> {
        self.rt.block_on(async {
            let replies = session
                .get(key)
                .timeout(Duration::from_secs(2))
                .await
                .ok()?;
            let reply = replies.recv_async().await.ok()?;
            let bytes = reply.result().ok()?.payload().to_bytes().to_vec();
            serde_json::from_slice(&bytes).ok()
        })
    }

    /// The bridge's JSON status.
    fn status(&self) -> Option<Value> {
        self.get_json(
            &self.session,
            &format!("{}/status/bridge/{}", self.prefix, self.arm),
        )
    }

    /// The stand-in's JSON status.
    fn standin_status(&self) -> Value {
        let control = &self.standin.as_ref().expect("stand-in").control;
        self.get_json(&self.ros_session, &format!("{control}/status"))
            .expect("the stand-in's status")
    }

    /// A command to the stand-in (a fault, an object in the gripper, ...).
    fn standin_command(&self, command: &Value) {
        let control = &self.standin.as_ref().expect("stand-in").control;
        self.rt
            .block_on(async {
                self.ros_session
                    .put(format!("{control}/command"), command.to_string())
                    .await
            })
            .expect("put");
    }

    /// Whether the bridge's ready token is up.
    fn ready_token(&self) -> bool {
        self.rt.block_on(async {
            let Ok(replies) = self
                .session
                .liveliness()
                .get(format!("{}/alive/ready/{}", self.prefix, self.arm))
                .timeout(Duration::from_millis(500))
                .await
            else {
                return false;
            };
            replies.recv_async().await.is_ok()
        })
    }

    /// Every liveliness token of the ROS graph, as the ROS side sees it.
    fn ros_graph(&self) -> Vec<String> {
        self.rt.block_on(async {
            let mut out = Vec::new();
            if let Ok(replies) = self
                .ros_session
                .liveliness()
                .get("@ros2_lv/**")
                .timeout(Duration::from_secs(1))
                .await
            {
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(s) = reply.result() {
                        out.push(s.key_expr().as_str().to_owned());
                    }
                }
            }
            out
        })
    }

    /// Publish a trajectory on the controller's topic from the test itself
    /// (with rmw_zenoh's attachment), as another ROS node would.
    fn publish_trajectory(&self, msg: &JointTrajectory) {
        let key = topic_key(
            0,
            "joint_trajectory_controller/joint_trajectory",
            &JOINT_TRAJECTORY,
            Distro::Jazzy,
        );
        let attachment = Attachment::now(1, [7; 16]);
        self.rt
            .block_on(async {
                self.ros_session
                    .put(key, encode(msg).expect("encode"))
                    .attachment(attachment.to_bytes().to_vec())
                    .await
            })
            .expect("put");
    }

    /// Wait until the bridge's status satisfies `ok`, sending `target`
    /// meanwhile; the last status.
    fn until(
        &mut self,
        within: Duration,
        target: &nalgebra::Isometry3<f64>,
        gripper: Gripper,
        ok: impl Fn(&Value) -> bool,
    ) -> Value {
        let start = Instant::now();
        let mut last = None;
        while start.elapsed() < within {
            self.target(target, gripper);
            if let Some(s) = self.status() {
                if ok(&s) {
                    return s;
                }
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!(
            "not within {within:?}; last status {last:?}\nbridge log:\n{}",
            self.finish()
        );
    }

    /// Run a `bgbg` tool command against the rig's bus.
    fn bgbg(&self, args: &[&str]) -> (bool, String) {
        let out = Command::new(program("bgbg"))
            .args(args)
            .args(["--hub", &self.hub, "--prefix", &self.prefix])
            .stdin(Stdio::null())
            .output()
            .expect("bgbg runs");
        (
            out.status.success(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    }

    /// Stop the bridge; its log.
    fn finish(&mut self) -> String {
        let Some(mut bridge) = self.bridge.take() else {
            return String::new();
        };
        let _ = bridge.kill();
        let out = bridge.wait_with_output().expect("bridge ends");
        String::from_utf8_lossy(&out.stderr).into_owned()
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.finish();
        if let Some(mut w) = self.world.take() {
            let _ = w.kill();
            let _ = w.wait();
        }
    }
}

fn latest(
    states: &zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>,
) -> Option<HandStateMsg> {
    let sample = states.try_recv().ok()??;
    bus::decode::<HandStateMsg>(&sample.payload().to_bytes()).ok()
}

fn count(v: &Value) -> u64 {
    v.as_u64().unwrap_or(0)
}

fn joints_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default()
}

#[test]
fn the_bridge_streams_what_the_controller_accepts_the_arm_follows_and_the_gripper_reports() {
    let Some(python) = tests::python_with(&["zenoh", "rosbags"]) else {
        return;
    };
    let _serial = one_rig_at_a_time();
    let mut rig = Rig::new(python, &[], &[]);
    let target = world_state::table_pose(-0.3, 0.1, 0.2, 0.0);
    let states = rig.states();
    // Wait for the driver: joints fresh and the start-open goal ended.
    rig.until(Duration::from_secs(10), &target, Gripper::Open, |s| {
        count(&s["ros2"]["gripper"]["done"]) >= 1 && s["ready"] == true
    });
    let start = Instant::now();
    let (close_at, open_at) = (1.5, 3.5);
    let (mut closed_seen_at, mut open_again_at) = (None::<f64>, None::<f64>);
    let mut worst_tracking = 0.0f64;
    let mut last_pose = None;
    while start.elapsed() < Duration::from_secs(6) {
        let t = start.elapsed().as_secs_f64();
        let gripper = if (close_at..open_at).contains(&t) {
            Gripper::Closed
        } else {
            Gripper::Open
        };
        rig.target(&target, gripper);
        if let Some(s) = latest(&states) {
            last_pose = Some(s.pose);
            if s.gripper_closed && closed_seen_at.is_none() {
                closed_seen_at = Some(t);
            }
            if !s.gripper_closed
                && t > open_at
                && closed_seen_at.is_some()
                && open_again_at.is_none()
            {
                open_again_at = Some(t);
            }
        }
        if let Some(s) = rig.status() {
            if let Some(e) = s["ros2"]["tracking_error"]["rad"].as_f64() {
                worst_tracking = worst_tracking.max(e);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let r = rig.standin_status();
    let status = rig.status().expect("bridge status");
    let graph = rig.ros_graph();
    let log = rig.finish();
    // Every trajectory was one the controller accepts.
    let tr = &r["trajectories"];
    assert_eq!(count(&tr["refused"]), 0, "{r}\n{log}");
    assert!(count(&tr["accepted"]) > 100, "{r}\n{log}");
    assert_eq!(count(&r["bad_attachment"]), 0, "{r}");
    assert_eq!(count(&r["bad_cdr"]), 0, "{r}");
    assert_eq!(count(&status["ros2"]["not_sent"]), 0, "{status}");
    // The stand-in publishes at 1 kHz; the bridge used the latest of them.
    assert!(count(&r["joint_states"]["published"]) > 3000, "{r}");
    // The hand followed the mock arm to the target.
    let pose = last_pose
        .expect("hand states")
        .to_isometry("hand")
        .expect("pose");
    let err = (pose.translation.vector - target.translation.vector).norm();
    assert!(err < 0.01, "hand {err} m from the target\n{log}");
    println!("worst tracking error while driving: {worst_tracking:.4} rad");
    assert!(worst_tracking < 0.1, "{worst_tracking}");
    // The gripper: open at start, closed, open; the hand reports closed only
    // once the controller said the knuckle got there (its stroke is 0.5 s).
    let g = &r["gripper"];
    assert_eq!(count(&g["refused"]), 0, "{r}");
    assert!(count(&g["succeeded"]) >= 3, "{r}");
    let closed = closed_seen_at.expect("the hand never reported its gripper closed");
    println!(
        "gripper: closed reported {:.2} s after the close command, open again {:.2} s after the open",
        closed - close_at,
        open_again_at.map_or(f64::NAN, |t| t - open_at)
    );
    assert!(
        closed - close_at >= 0.45,
        "closed reported at {closed:.2} s"
    );
    assert!(closed < open_at, "closed reported only at {closed:.2} s");
    assert!(
        open_again_at.is_some_and(|t| t < open_at + 1.5),
        "{open_again_at:?}"
    );
    // The graph: the bridge found the controller, and the ROS side sees the
    // bridge's node, publisher, subscription and clients.
    assert_eq!(
        status["ros2"]["graph"]["trajectory_controller"], true,
        "{status}"
    );
    assert_eq!(status["ros2"]["graph"]["gripper"], true, "{status}");
    assert_eq!(
        status["ros2"]["graph"]["fault_controller"], true,
        "{status}"
    );
    for wanted in [
        "/NN/%/%/bgbg_bridge_left",
        "/MP/%/%/bgbg_bridge_left/%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_",
        "/MS/%/%/bgbg_bridge_left/%joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_",
        "/SC/%/%/bgbg_bridge_left/%robotiq_gripper_controller%gripper_cmd%_action%send_goal/control_msgs::action::dds_::ParallelGripperCommand_SendGoal_/RIHS01_",
        "/SC/%/%/bgbg_bridge_left/%fault_controller%reset_fault/example_interfaces::srv::dds_::Trigger_/RIHS01_",
    ] {
        assert!(graph.iter().any(|t| t.contains(wanted)), "{wanted} not in {graph:#?}");
    }
}

#[test]
fn the_stand_in_refuses_a_moving_last_point_as_the_controller_does() {
    let Some(python) = tests::python_with(&["zenoh", "rosbags"]) else {
        return;
    };
    let _serial = one_rig_at_a_time();
    // No bridge's stream to mix with: the bridge holds on the e-stop.
    let mut rig = Rig::new(python, &[], &[]);
    rig.finish();
    let model = ArmModel::gen3().expect("model");
    let names = model.joint_names("");
    let moving = JointState {
        q: rig.home + Joints::from([0.05; 7]),
        dq: Joints::from([0.1; 7]),
    };
    // Yesterday's bridge: one point, with its velocities.
    let mut one_point =
        kinova_bridge::ros2::stream::window(&model, &names, &moving, 0.02).expect("window");
    one_point.points.truncate(1);
    let before = rig.standin_status();
    rig.publish_trajectory(&one_point);
    std::thread::sleep(Duration::from_millis(300));
    let after = rig.standin_status();
    let refused = |r: &Value| count(&r["trajectories"]["refusals"]["nonzero_last_velocity"]);
    assert_eq!(refused(&after), refused(&before) + 1, "{after}");
    assert!(
        after["trajectories"]["last_refusal"]
            .as_str()
            .is_some_and(|s| s.contains("not zero")),
        "{after}"
    );
    // It did not move the arm.
    let (q0, q1) = (joints_of(&before["joints"]), joints_of(&after["joints"]));
    assert!(
        q0.iter().zip(&q1).all(|(a, b)| (a - b).abs() < 1e-6),
        "{q0:?} -> {q1:?}"
    );
    // Today's window ending at rest is taken, and the arm moves over its
    // time_from_start rather than jumping.
    let mut window =
        kinova_bridge::ros2::stream::window(&model, &names, &moving, 0.5).expect("window");
    window.points[0].time_from_start = RosDuration::from_secs(0.5).expect("duration");
    rig.publish_trajectory(&window);
    std::thread::sleep(Duration::from_millis(150));
    let mid = rig.standin_status();
    assert_eq!(
        count(&mid["trajectories"]["accepted"]),
        count(&after["trajectories"]["accepted"]) + 1,
        "{mid}"
    );
    let q = joints_of(&mid["joints"]);
    let moved = (q[0] - q0[0]).abs();
    assert!(
        moved > 0.002 && moved < 0.045,
        "joint 1 moved {moved} rad in 0.15 s of 0.5"
    );
}

#[test]
fn a_joint_read_wrapped_near_pi_does_not_make_the_arm_turn() {
    let Some(python) = tests::python_with(&["zenoh", "rosbags"]) else {
        return;
    };
    let _serial = one_rig_at_a_time();
    // The torso's right arm at its home has joint 3 (continuous) at 3.1429
    // rad, just past π: the stand-in, like the Gen3's driver, reports it
    // wrapped, as −3.1403. The left arm keeps no mount (no unheard peer).
    let torso = std::fs::read_to_string(tests::scenario_path("torso")).expect("torso");
    let left_mount =
        "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [-0.15, -0.2, 0.6, 0.0, -120.0, 0.0]\n";
    assert!(torso.contains(left_mount));
    let mut rig = Rig::with(
        python,
        &torso.replace(left_mount, ""),
        ("right", 1),
        &[],
        &[],
    );
    assert!(rig.home[2] > std::f64::consts::PI, "{:?}", rig.home);
    let first = rig.standin_status();
    assert!(joints_of(&first["joints"])[2] < -3.0, "{first}");
    // The arm holds at its home with no target, then is sent 3 cm along
    // x and back: joint 3 must never make a full turn, nor head for one.
    let home = world_state::table_pose(0.35, 0.2, 0.2, 0.0);
    let near = world_state::table_pose(0.38, 0.2, 0.2, 0.0);
    rig.until(Duration::from_secs(10), &home, Gripper::Open, |s| {
        s["ready"] == true
    });
    let t0 = Instant::now();
    let mut worst_v = 0.0f64;
    let mut last3 = joints_of(&first["joints"])[2];
    let mut travelled = 0.0f64;
    while t0.elapsed() < Duration::from_secs(4) {
        let to = if t0.elapsed() < Duration::from_secs(2) {
            &near
        } else {
            &home
        };
        rig.target(to, Gripper::Open);
        let r = rig.standin_status();
        let q3 = joints_of(&r["joints"])[2];
        travelled += world_state::wrap_angle(q3 - last3).abs();
        last3 = q3;
        worst_v = worst_v.max(joints_of(&r["velocities"])[2].abs());
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = rig.status().expect("status");
    println!("joint 3 near ±π: travelled {travelled:.4} rad, fastest {worst_v:.4} rad/s");
    assert!(
        travelled < 0.3,
        "joint 3 travelled {travelled} rad\n{status}"
    );
    assert!(worst_v < 0.3, "joint 3 at {worst_v} rad/s\n{status}");
    assert!(status["hold_reason"].is_null(), "{status}");
    assert_eq!(count(&rig.standin_status()["trajectories"]["refused"]), 0);
}

#[test]
fn tracking_fault_and_estop_hold_the_arm_say_why_and_release_only_as_they_should() {
    let Some(python) = tests::python_with(&["zenoh", "rosbags"]) else {
        return;
    };
    let _serial = one_rig_at_a_time();
    let mut rig = Rig::new(python, &["--fault-semantics", "upstream"], &[]);
    rig.start_world_state();
    let here = world_state::table_pose(-0.3, 0.1, 0.2, 0.0);
    let there = world_state::table_pose(-0.45, 0.2, 0.15, 0.0);
    rig.until(Duration::from_secs(10), &here, Gripper::Open, |s| {
        s["ready"] == true && s["hold_reason"].is_null()
    });

    // Tracking: the controller goes inactive (its subscription ignores
    // commands) while the hand is sent away.
    rig.standin_command(&json!({"controller_active": false}));
    let held = rig.until(Duration::from_secs(5), &there, Gripper::Open, |s| {
        s["hold"]["kind"] == "tracking"
    });
    println!("tracking hold: {}", held["hold_reason"]);
    assert!(!rig.ready_token(), "the ready token stayed while held");
    rig.standin_command(&json!({"controller_active": true}));
    let back = rig.until(Duration::from_secs(8), &there, Gripper::Open, |s| {
        s["hold_reason"].is_null() && s["ready"] == true
    });
    assert!(count(&back["ros2"]["tracking_holds"]) >= 1, "{back}");
    assert!(rig.ready_token());

    // Fault, as ros2_kortex has it (`--fault-semantics upstream`): the
    // controller still takes trajectories and its command runs on while the
    // arm stands, and a reset sends the arm to that command. The bridge
    // holds, keeps the command where the arm is, and waits for the
    // operator's reset: no jump after it.
    rig.until(Duration::from_secs(5), &here, Gripper::Open, |s| {
        s["hold_reason"].is_null()
    });
    rig.standin_command(&json!({"fault": true}));
    rig.until(Duration::from_secs(5), &there, Gripper::Open, |s| {
        s["hold"]["kind"] == "fault"
    });
    for _ in 0..40 {
        rig.target(&there, Gripper::Open);
        std::thread::sleep(Duration::from_millis(50));
    }
    let still = rig.status().expect("status");
    assert_eq!(
        still["hold"]["kind"], "fault",
        "no automatic reset: {still}"
    );
    let before = joints_of(&rig.standin_status()["joints"]);
    let (ok, out) = rig.bgbg(&["fault-reset", "left"]);
    assert!(ok, "bgbg fault-reset: {out}");
    std::thread::sleep(Duration::from_millis(200));
    let after = joints_of(&rig.standin_status()["joints"]);
    let jump = before
        .iter()
        .zip(&after)
        .map(|(a, b)| world_state::wrap_angle(a - b).abs())
        .fold(0.0, f64::max);
    println!("fault reset: largest joint jump {jump:.4} rad");
    assert!(jump < 0.02, "the arm jumped {jump} rad on reset");
    rig.until(Duration::from_secs(5), &here, Gripper::Open, |s| {
        s["hold_reason"].is_null()
    });
    let r = rig.standin_status();
    assert_eq!(count(&r["fault"]["resets"]), 1, "{r}");

    // E-stop: every command after it is a stop; a bridge started while it
    // is engaged stays stopped; only the explicit reset releases it.
    let (ok, out) = rig.bgbg(&["estop"]);
    assert!(ok, "bgbg estop: {out}");
    let s = rig.until(Duration::from_secs(2), &there, Gripper::Open, |s| {
        s["hold"]["kind"] == "estop"
    });
    assert_eq!(s["estop"]["engaged"], true, "{s}");
    std::thread::sleep(Duration::from_millis(300));
    let a = rig.standin_status();
    for _ in 0..20 {
        rig.target(&there, Gripper::Closed);
        std::thread::sleep(Duration::from_millis(50));
    }
    let b = rig.standin_status();
    let (ea, eb) = (
        joints_of(&a["commanded_end"]),
        joints_of(&b["commanded_end"]),
    );
    assert!(
        ea.iter().zip(&eb).all(|(x, y)| (x - y).abs() < 1e-3),
        "moved under e-stop: {ea:?} -> {eb:?}"
    );
    assert!(
        joints_of(&b["velocities"]).iter().all(|v| v.abs() < 1e-3),
        "{b}"
    );
    assert_eq!(
        count(&b["gripper"]["goals"]),
        count(&a["gripper"]["goals"]),
        "gripper moved under e-stop"
    );
    let log = rig.finish();
    rig.start_bridge(&[]);
    let restarted = rig.until(Duration::from_secs(10), &there, Gripper::Open, |s| {
        s["hold"]["kind"] == "estop" && s["joints_stale"] == false
    });
    assert!(!rig.ready_token(), "{restarted}\n{log}");
    let (ok, out) = rig.bgbg(&["estop", "--reset"]);
    assert!(ok, "bgbg estop --reset: {out}");
    rig.until(Duration::from_secs(5), &there, Gripper::Open, |s| {
        s["hold_reason"].is_null() && s["ready"] == true
    });
    let end = rig.standin_status();
    assert_eq!(count(&end["trajectories"]["refused"]), 0, "{end}");
}

#[test]
fn a_vanished_driver_holds_the_arm_and_a_driver_back_is_rejoined_from_where_the_arm_is() {
    let Some(python) = tests::python_with(&["zenoh", "rosbags"]) else {
        return;
    };
    let _serial = one_rig_at_a_time();
    let mut rig = Rig::new(python.clone(), &[], &[]);
    let target = world_state::table_pose(-0.35, 0.15, 0.2, 0.0);
    rig.until(Duration::from_secs(10), &target, Gripper::Open, |s| {
        s["ready"] == true && s["hold_reason"].is_null()
    });
    let sent_before = count(&rig.status().expect("status")["ros2"]["sent"]);
    if let Some(mut s) = rig.standin.take() {
        s.kill();
    }
    let gone = rig.until(Duration::from_secs(3), &target, Gripper::Open, |s| {
        s["hold"]["kind"] == "stale_joints"
    });
    assert!(!rig.ready_token());
    std::thread::sleep(Duration::from_secs(1));
    let later = rig.status().expect("status");
    // At most the cycles until staleness was declared streamed after.
    assert!(
        count(&later["ros2"]["sent"]) <= count(&gone["ros2"]["sent"]) + 1,
        "{later}"
    );
    assert!(count(&gone["ros2"]["sent"]) >= sent_before);
    // The driver is back (the arm where it was, at home here).
    rig.standin = Some(Standin::start(&python, rig.ros, &rig.home, &[]));
    rig.until(Duration::from_secs(15), &target, Gripper::Open, |s| {
        s["hold_reason"].is_null() && s["ready"] == true && s["joints_stale"] == false
    });
    let r = rig.standin_status();
    assert_eq!(count(&r["trajectories"]["refused"]), 0, "{r}");
}

#[test]
fn the_stand_in_passes_its_own_checks_as_an_independent_ros2_client_sees_it() {
    let Some(python) = tests::python_with(&["zenoh", "rosbags"]) else {
        return;
    };
    let _serial = one_rig_at_a_time();
    // tests/standins/check_standin.py: a client of its own (eclipse-zenoh and
    // rosbags) checks the stand-in's tokens, keys, hashes and controller
    // rules against values written out from the upstream sources.
    let script = tests::ros2_standin_script().with_file_name("check_standin.py");
    let out = Command::new(python)
        .arg(&script)
        .stdin(Stdio::null())
        .output()
        .expect("check_standin.py runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{text}");
    let last = text
        .lines()
        .rev()
        .find(|l| l.contains("passed"))
        .unwrap_or_default();
    println!("check_standin.py: {last}");
}
