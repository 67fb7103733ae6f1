//! The bridge's `ros2` backend against a stand-in for ros2_kortex with mock
//! hardware (`ros2-kortex-standin`, a separate process on its own zenoh
//! port): the samples it streams are what an rmw_zenoh subscriber accepts
//! (the stand-in decodes and checks each one), the hand follows, and when
//! the joint states stop the bridge stops streaming and says so.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bus::{BusConfig, Gripper, HandStateMsg, HandTarget, Message, WirePose};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn program(name: &str) -> std::path::PathBuf {
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let exe = std::env::current_exe().expect("test executable");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join(name)
}

#[test]
fn the_ros2_backend_streams_valid_trajectories_follows_joint_states_and_holds_when_they_stop() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = dir.path().join("report.json");
    // The pair's left arm alone on the ros2 backend: the right arm keeps no
    // mount here, so no unheard-of peer holds the left one (it would: a
    // mounted peer never heard from cannot be judged).
    let pair = std::fs::read_to_string(tests::scenario_path("gen3-pair")).expect("gen3-pair");
    let right_mount =
        "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [0.75, 0.0, 0.3, 180.0]\n";
    assert!(pair.contains(right_mount));
    let scenario = dir.path().join("left-only.toml");
    std::fs::write(&scenario, pair.replace(right_mount, "")).expect("write");
    let (ros, hub) = (free_port(), free_port());
    let mut standin = Command::new(env!("CARGO_BIN_EXE_ros2-kortex-standin"))
        .args([
            "--listen",
            &format!("tcp/127.0.0.1:{ros}"),
            "--namespace",
            "left",
        ])
        .args(["--joint-states-for-s", "5", "--duration-s", "8", "--report"])
        .arg(&report)
        .stdin(Stdio::null())
        .spawn()
        .expect("stand-in starts");
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let prefix = format!("ros2test-{hub}");
    let session = rt
        .block_on(async {
            let config = BusConfig::hub(&format!("tcp/127.0.0.1:{hub}")).to_zenoh()?;
            zenoh::open(config).await.map_err(|e| e.to_string())
        })
        .expect("hub session");
    let mut bridge = Command::new(program("kinova-bridge"))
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
    let target = world_state::table_pose(-0.3, 0.1, 0.2, 0.0);
    let states = rt
        .block_on(async {
            session
                .declare_subscriber(format!("{prefix}/arm/left/state"))
                .with(zenoh::handlers::RingChannel::new(1))
                .await
        })
        .expect("subscribe");
    let start = Instant::now();
    let (mut seq, mut last_pose, mut stale_seen) = (0u64, None, false);
    while start.elapsed() < Duration::from_secs(7) {
        seq += 1;
        let msg = HandTarget {
            arm: 0,
            seq,
            stamp_us: bus::now_us(),
            pose: WirePose::from_isometry(&target),
            gripper: Gripper::Open,
        };
        let bytes = bus::encode(&msg).expect("encode");
        rt.block_on(async {
            session
                .put(format!("{prefix}/arm/left/target"), bytes)
                .encoding(bus::encoding_of::<HandTarget>())
                .await
        })
        .expect("put");
        if let Ok(Some(sample)) = states.try_recv() {
            if let Ok(s) = bus::decode::<HandStateMsg>(&sample.payload().to_bytes()) {
                if start.elapsed() < Duration::from_secs(5) {
                    last_pose = Some(s.pose);
                }
            }
        }
        if start.elapsed() > Duration::from_secs(6) && !stale_seen {
            let status: Option<serde_json::Value> = rt.block_on(async {
                let replies = session
                    .get(format!("{prefix}/status/bridge/left"))
                    .await
                    .ok()?;
                let reply = replies.recv_async().await.ok()?;
                let bytes = reply.result().ok()?.payload().to_bytes().to_vec();
                serde_json::from_slice(&bytes).ok()
            });
            stale_seen = status.is_some_and(|s| s["joints_stale"] == true);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let standin_ok = standin.wait().expect("stand-in ends").success();
    let _ = bridge.kill();
    let out = bridge.wait_with_output().expect("bridge ends");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(standin_ok, "stand-in failed; bridge log:\n{log}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("json");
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
    // Joint states stopped at 5 s: within the staleness limit (50 ms) and a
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
    // The bridge's node and its publisher are in the ROS graph.
    let tokens: Vec<&str> = r["tokens"]
        .as_array()
        .expect("tokens")
        .iter()
        .filter_map(serde_json::Value::as_str)
        .collect();
    assert!(
        tokens
            .iter()
            .any(|t| t.ends_with("/NN/%/%left/bgbg_bridge_left")),
        "{tokens:?}"
    );
    assert!(
        tokens.iter().any(|t| t.contains("/MP/%/%left/bgbg_bridge_left/%left%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_")),
        "{tokens:?}"
    );
    let _ = HandStateMsg::KIND;
}
