//! The bridge's `ros2` backend against a stand-in for ros2_kortex with mock
//! hardware (`ros2-kortex-standin`, a separate process on its own zenoh
//! port): the samples it streams and the gripper goals it sends are what an
//! rmw_zenoh subscriber and action server accept (the stand-in decodes and
//! checks each one), the hand and the gripper follow, and when the joint
//! states stop, the gripper controller refuses or the driver goes away the
//! bridge holds, says so, and recovers when the driver is back.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bus::{BusConfig, Gripper, HandStateMsg, HandTarget, WirePose};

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

/// One ros2_kortex stand-in for the arm `left` on `ros`.
fn standin(ros: u16, extra: &[&str], report: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_ros2-kortex-standin"))
        .args([
            "--listen",
            &format!("tcp/127.0.0.1:{ros}"),
            "--namespace",
            "left",
        ])
        .args(extra)
        .arg("--report")
        .arg(report)
        .stdin(Stdio::null())
        .spawn()
        .expect("stand-in starts")
}

fn read_report(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report")).expect("json")
}

/// The left arm of the gen3 pair alone on the `ros2` backend, its bus hub
/// and a session on it.
struct Rig {
    dir: tempfile::TempDir,
    ros: u16,
    prefix: String,
    rt: tokio::runtime::Runtime,
    session: zenoh::Session,
    bridge: Option<Child>,
    seq: u64,
}

impl Rig {
    fn new() -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        // The right arm keeps no mount here, so no unheard-of peer holds the
        // left one (it would: a mounted peer never heard from cannot be
        // judged).
        let pair = std::fs::read_to_string(tests::scenario_path("gen3-pair")).expect("gen3-pair");
        let right_mount =
            "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [0.75, 0.0, 0.3, 180.0]\n";
        assert!(pair.contains(right_mount));
        let scenario = dir.path().join("left-only.toml");
        std::fs::write(&scenario, pair.replace(right_mount, "")).expect("write");
        let (ros, hub) = (free_port(), free_port());
        let rt = tokio::runtime::Runtime::new().expect("runtime");
        let prefix = format!("ros2test-{hub}");
        let session = rt
            .block_on(async {
                let config = BusConfig::hub(&format!("tcp/127.0.0.1:{hub}")).to_zenoh()?;
                zenoh::open(config).await.map_err(|e| e.to_string())
            })
            .expect("hub session");
        let bridge = Command::new(program("kinova-bridge"))
            .args(["--arm", "left", "--scenario"])
            .arg(&scenario)
            .args([
                "--backend",
                "ros2",
                "--ros-router",
                &format!("tcp/127.0.0.1:{ros}"),
            ])
            .args([
                "--hub",
                &format!("tcp/127.0.0.1:{hub}"),
                "--prefix",
                &prefix,
            ])
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("bridge starts");
        Self {
            dir,
            ros,
            prefix,
            rt,
            session,
            bridge: Some(bridge),
            seq: 0,
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn states(
        &self,
    ) -> zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>> {
        self.rt
            .block_on(async {
                self.session
                    .declare_subscriber(format!("{}/arm/left/state", self.prefix))
                    .with(zenoh::handlers::RingChannel::new(1))
                    .await
            })
            .expect("subscribe")
    }

    fn target(&mut self, target: &nalgebra::Isometry3<f64>, gripper: Gripper) {
        self.seq += 1;
        let msg = HandTarget {
            arm: 0,
            seq: self.seq,
            stamp_us: bus::now_us(),
            pose: WirePose::from_isometry(target),
            gripper,
        };
        let bytes = bus::encode(&msg).expect("encode");
        self.rt
            .block_on(async {
                self.session
                    .put(format!("{}/arm/left/target", self.prefix), bytes)
                    .encoding(bus::encoding_of::<HandTarget>())
                    .await
            })
            .expect("put");
    }

    fn status(&self) -> Option<serde_json::Value> {
        self.rt.block_on(async {
            let replies = self
                .session
                .get(format!("{}/status/bridge/left", self.prefix))
                .await
                .ok()?;
            let reply = replies.recv_async().await.ok()?;
            let bytes = reply.result().ok()?.payload().to_bytes().to_vec();
            serde_json::from_slice(&bytes).ok()
        })
    }

    /// Send the hand to `target` with the gripper open until the bridge
    /// says its first gripper goal ended; how long that took, in seconds.
    fn gripper_ready(&mut self, target: &nalgebra::Isometry3<f64>, within: Duration) -> f64 {
        let start = Instant::now();
        while start.elapsed() < within {
            self.target(target, Gripper::Open);
            let done = self
                .status()
                .and_then(|s| s["ros2"]["gripper"]["done"].as_u64());
            if done.is_some_and(|n| n >= 1) {
                return start.elapsed().as_secs_f64();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let log = self.finish();
        panic!("no gripper goal ended within {within:?}; bridge log:\n{log}");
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
    }
}

fn latest(
    states: &zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>,
) -> Option<HandStateMsg> {
    let sample = states.try_recv().ok()??;
    bus::decode::<HandStateMsg>(&sample.payload().to_bytes()).ok()
}

#[test]
fn the_ros2_backend_streams_valid_trajectories_drives_the_gripper_follows_and_holds_when_joint_states_stop(
) {
    let mut rig = Rig::new();
    let report = rig.path("report.json");
    let mut standin = standin(
        rig.ros,
        &["--joint-states-for-s", "7", "--duration-s", "12"],
        &report,
    );
    let target = world_state::table_pose(-0.3, 0.1, 0.2, 0.0);
    let states = rig.states();
    // The timeline starts once the start-open goal has ended: a bridge that
    // came up before the driver's action server finds nobody to answer its
    // first goal and sends it again a second later (counted as failed).
    let ready = rig.gripper_ready(&target, Duration::from_secs(3));
    let start = Instant::now();
    let (mut last_pose, mut stale_seen) = (None, false);
    // The gripper is commanded closed from 1 s to 3 s.
    let (close_at, open_at) = (1.0, 3.0);
    let (mut closed_seen_at, mut open_again_at) = (None::<f64>, None::<f64>);
    while start.elapsed() < Duration::from_secs(8) {
        let t = start.elapsed().as_secs_f64();
        let gripper = if (close_at..open_at).contains(&t) {
            Gripper::Closed
        } else {
            Gripper::Open
        };
        rig.target(&target, gripper);
        if let Some(s) = latest(&states) {
            // Joint states flow until 7 s: the hand has until 6.5 s to get
            // there (how fast it gets there depends on the machine's load,
            // and is no property of the bridge this test checks).
            if t < 6.5 {
                last_pose = Some(s.pose);
            }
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
        if t > 7.2 && !stale_seen {
            stale_seen = rig.status().is_some_and(|s| s["joints_stale"] == true);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let standin_ok = standin.wait().expect("stand-in ends").success();
    let log = rig.finish();
    assert!(standin_ok, "stand-in failed; bridge log:\n{log}");
    let r = read_report(&report);
    // Every trajectory was what an rmw_zenoh subscriber of ros2_kortex takes.
    assert_eq!(r["bad"], 0, "{r}");
    assert!(r["ok"].as_u64().is_some_and(|n| n > 50), "{r}\n{log}");
    // The hand followed the mock arm to the target.
    let pose = last_pose
        .expect("hand states")
        .to_isometry("hand")
        .expect("pose");
    let err = (pose.translation.vector - target.translation.vector).norm();
    assert!(err < 0.01, "hand {err} m from the target\n{log}");
    // The gripper: an open goal at start, a close goal, an open goal; every
    // one well formed; the hand reports closed only once the controller
    // said the knuckle got there (its stroke is 0.5 s), and open again.
    let g = &r["gripper"];
    assert_eq!(g["bad"], 0, "{r}");
    assert_eq!(g["refused"], 0, "{r}");
    let asked: Vec<f64> = g["asked"]
        .as_array()
        .expect("asked")
        .iter()
        .filter_map(serde_json::Value::as_f64)
        .collect();
    assert_eq!(asked, [0.0, 0.8, 0.0], "{r}\n{log}");
    let closed = closed_seen_at.expect("the hand never reported its gripper closed");
    println!(
        "gripper: closed reported {:.2} s after the close command, open again {:.2} s after the open",
        closed - close_at,
        open_again_at.map_or(f64::NAN, |t| t - open_at)
    );
    assert!(
        closed - close_at >= 0.45,
        "closed reported {closed:.2} s: before the knuckle could have closed"
    );
    assert!(closed < open_at, "closed reported only at {closed:.2} s");
    assert!(
        open_again_at.is_some_and(|t| t < open_at + 1.5),
        "{open_again_at:?}"
    );
    println!("start-open goal ended {ready:.2} s after the stand-in started");
    // Joint states stopped at 7 s (stand-in time): within the staleness limit (50 ms) and a
    // control cycle or two the bridge stopped streaming, and said so.
    let late: Vec<f64> = r["after_stop_s"]
        .as_array()
        .expect("after_stop_s")
        .iter()
        .filter_map(serde_json::Value::as_f64)
        .collect();
    // The hold latency: from the last joint state to the last trajectory.
    let hold = late.iter().copied().fold(0.0f64, f64::max);
    println!(
        "hold latency after losing joint states: {hold:.3} s ({} trajectories after)",
        late.len()
    );
    assert!(
        late.iter().all(|t| *t < 0.2),
        "streamed {late:?} s after the joint states stopped"
    );
    assert!(stale_seen, "the bridge never reported stale joints\n{log}");
    // The bridge's node, its publisher and its action clients are in the
    // ROS graph.
    let tokens: Vec<&str> = r["tokens"]
        .as_array()
        .expect("tokens")
        .iter()
        .filter_map(serde_json::Value::as_str)
        .collect();
    for wanted in [
        "/NN/%/%left/bgbg_bridge_left",
        "/MP/%/%left/bgbg_bridge_left/%left%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_",
        "/SC/%/%left/bgbg_bridge_left/%left%robotiq_gripper_controller%gripper_cmd%_action%send_goal/control_msgs::action::dds_::ParallelGripperCommand_SendGoal_/RIHS01_",
        "/SC/%/%left/bgbg_bridge_left/%left%robotiq_gripper_controller%gripper_cmd%_action%get_result/control_msgs::action::dds_::ParallelGripperCommand_GetResult_/RIHS01_",
    ] {
        assert!(tokens.iter().any(|t| t.contains(wanted)), "{wanted} not in {tokens:?}");
    }
}

#[test]
fn a_refused_gripper_goal_and_a_vanished_driver_hold_the_arm_until_the_driver_is_back() {
    let mut rig = Rig::new();
    let (first, second) = (rig.path("first.json"), rig.path("second.json"));
    // A driver whose gripper controller refuses every goal, gone after 3 s.
    let mut refusing = standin(
        rig.ros,
        &["--refuse-gripper-goals", "--duration-s", "3"],
        &first,
    );
    let target = world_state::table_pose(-0.3, 0.1, 0.2, 0.0);
    let states = rig.states();
    let start = Instant::now();
    let mut back: Option<Child> = None;
    let (mut refused_seen, mut stale_seen, mut closed_early) = (false, false, false);
    let mut sent_while_gone: Option<(u64, u64)> = None;
    let mut closed_again_at = None::<f64>;
    let mut fresh_again = false;
    while start.elapsed() < Duration::from_secs(20) {
        let t = start.elapsed().as_secs_f64();
        rig.target(&target, Gripper::Closed);
        let state = latest(&states);
        if t < 6.0 && state.as_ref().is_some_and(|s| s.gripper_closed) {
            closed_early = true;
        }
        let status = rig.status();
        if t < 3.0 {
            refused_seen |= status.as_ref().is_some_and(|s| {
                s["ros2"]["gripper"]["refused"].as_u64().unwrap_or(0) >= 1
                    && s["ros2"]["gripper_error"]
                        .as_str()
                        .is_some_and(|e| e.contains("refused"))
            });
        }
        if (4.0..6.0).contains(&t) {
            if let Some(s) = &status {
                stale_seen |= s["joints_stale"] == true;
                let sent = s["ros2"]["sent"].as_u64().unwrap_or(0);
                sent_while_gone = Some(sent_while_gone.map_or((sent, sent), |(a, _)| (a, sent)));
            }
        }
        if t >= 6.0 && back.is_none() {
            // The driver is back, its gripper controller well.
            back = Some(standin(rig.ros, &["--duration-s", "12"], &second));
        }
        if t > 6.0 {
            if state.as_ref().is_some_and(|s| s.gripper_closed) && closed_again_at.is_none() {
                closed_again_at = Some(t);
            }
            fresh_again |= status.is_some_and(|s| s["joints_stale"] == false);
            if closed_again_at.is_some() && fresh_again {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = rig.finish();
    assert!(refusing.wait().expect("ends").success(), "{log}");
    if let Some(mut b) = back {
        let _ = b.wait();
    }
    let r1 = read_report(&first);
    assert!(
        r1["gripper"]["refused"].as_u64().is_some_and(|n| n >= 1),
        "{r1}"
    );
    assert_eq!(r1["gripper"]["bad"], 0, "{r1}");
    assert!(
        refused_seen,
        "no refused goal in the bridge's status\n{log}"
    );
    assert!(
        !closed_early,
        "the hand reported closed with the goal refused"
    );
    assert!(
        stale_seen,
        "the driver went, the joints were not called stale\n{log}"
    );
    let (a, b) = sent_while_gone.expect("statuses while the driver was gone");
    assert_eq!(a, b, "trajectories streamed with no driver");
    let closed =
        closed_again_at.unwrap_or_else(|| panic!("never closed after the driver came back\n{log}"));
    assert!(fresh_again, "joints never fresh again\n{log}");
    println!("driver back at 6.0 s: gripper closed at {closed:.1} s");
    let r2 = read_report(&second);
    assert_eq!(r2["bad"], 0, "{r2}");
    assert_eq!(r2["gripper"]["bad"], 0, "{r2}");
}
