//! The bridge's ROS 2 bytes checked by an independent implementation:
//! Python `rosbags` (its own CDR codec and type store) decodes every payload
//! the bridge and its stand-in put on the wire for the gripper's action and
//! the arm's stream, finds the values the bridge meant, encodes them again to
//! the same bytes, and computes the same RIHS01 hashes for the action's
//! message types (`tests/py/rosbags_check.py`).
//!
//! Python with rosbags comes from `BGBG_PYTHON` (`.ci/run` makes a venv in
//! `target/ci-venv` and sets it), else `python3`. Without rosbags the test
//! says it is skipped and passes, unless `BGBG_PYTHON` is set: then a
//! missing rosbags is a failure, so CI cannot skip it by accident.

use std::io::Write;
use std::process::{Command, Stdio};

use kinova_bridge::gen3::{ArmModel, HOME};
use kinova_bridge::ros2::gripper::{self, GripperAction, GripperOutcome};
use kinova_bridge::ros2::msgs::goal_status;
use kinova_bridge::ros2::type_hash::ros2_kortex;
use kinova_bridge::ros2::{encode, Duration, JointTrajectory, JointTrajectoryPoint, Time};
use serde_json::{json, Value};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn python() -> Option<String> {
    let explicit = std::env::var("BGBG_PYTHON").ok();
    let py = explicit.clone().unwrap_or_else(|| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import rosbags"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match (ok, explicit) {
        (true, _) => Some(py),
        (false, Some(p)) => panic!("BGBG_PYTHON={p} has no rosbags: `{p} -m pip install rosbags`"),
        (false, None) => None,
    }
}

#[test]
fn rosbags_decodes_reencodes_and_hashes_what_the_bridge_sends() {
    let Some(py) = python() else {
        println!(
            "SKIPPED: Python rosbags not found (bash .ci/run installs it into target/ci-venv; \
             or set BGBG_PYTHON to a python with rosbags)"
        );
        return;
    };
    let id: [u8; 16] = core::array::from_fn(|i| u8::try_from(i * 7 + 3).unwrap_or(0));
    let joint = "left_robotiq_85_left_knuckle_joint";
    let outcome = GripperOutcome {
        status: goal_status::SUCCEEDED,
        position: 0.61,
        stalled: true,
        reached_goal: false,
    };
    let pg = "control_msgs/action/ParallelGripperCommand";
    let gc = "control_msgs/action/GripperCommand";
    let p = GripperAction::Parallel;
    let g = GripperAction::GripperCommand;
    let uuid = json!({ "uuid": id.to_vec() });
    let model = ArmModel::gen3().expect("model");
    let trajectory = JointTrajectory {
        joint_names: model.joint_names("right_").to_vec(),
        points: vec![JointTrajectoryPoint {
            positions: HOME.to_vec(),
            velocities: vec![0.1, -0.2, 0.0, 0.3, 0.0, -0.1, 0.05],
            time_from_start: Duration::from_secs(0.02).expect("duration"),
            ..JointTrajectoryPoint::default()
        }],
        ..JointTrajectory::default()
    };
    let payloads = json!([
        {
            "type": format!("{pg}_SendGoal_Request"),
            "hex": hex(&p.goal_request(id, joint, gripper::CLOSED).expect("encode")),
            "expect": {"goal_id": uuid, "goal": {"command": {"name": [joint], "position": [0.8]}}},
        },
        {
            "type": format!("{pg}_GetResult_Request"),
            "hex": hex(&p.result_request(id).expect("encode")),
            "expect": {"goal_id": uuid},
        },
        {
            "type": format!("{pg}_GetResult_Response"),
            "hex": hex(&p.result_response(joint, &outcome).expect("encode")),
            "expect": {"status": 4, "result": {"state": {"name": [joint], "position": [0.61]},
                        "stalled": true, "reached_goal": false}},
        },
        {
            "type": format!("{pg}_SendGoal_Response"),
            "hex": hex(&gripper::goal_response(true, Time { sec: 1_700_000_000, nanosec: 5 }).expect("encode")),
            "expect": {"accepted": true, "stamp": {"sec": 1_700_000_000, "nanosec": 5}},
        },
        {
            "type": format!("{gc}_SendGoal_Request"),
            "hex": hex(&g.goal_request(id, joint, gripper::OPEN).expect("encode")),
            "expect": {"goal_id": uuid, "goal": {"command": {"position": 0.0, "max_effort": 0.0}}},
        },
        {
            "type": format!("{gc}_GetResult_Response"),
            "hex": hex(&g.result_response(joint, &outcome).expect("encode")),
            "expect": {"status": 4, "result": {"position": 0.61, "stalled": true, "reached_goal": false}},
        },
        {
            "type": "trajectory_msgs/msg/JointTrajectory",
            "hex": hex(&encode(&trajectory).expect("encode")),
            "expect": {"joint_names": trajectory.joint_names,
                       "points": [{"positions": HOME.to_vec(), "velocities": trajectory.points[0].velocities,
                                   "time_from_start": {"sec": 0, "nanosec": 20_000_000}}]},
        },
    ]);
    let registry = ros2_kortex();
    let mut hashes = serde_json::Map::new();
    for action in [pg, gc] {
        for part in [
            "_Goal",
            "_Result",
            "_Feedback",
            "_SendGoal_Request",
            "_SendGoal_Response",
            "_GetResult_Request",
            "_GetResult_Response",
            "_FeedbackMessage",
        ] {
            let ty = format!("{action}{part}");
            let h = registry.type_hash(&ty).expect("described");
            hashes.insert(ty, Value::String(h));
        }
    }
    let job = json!({ "payloads": payloads, "hashes": hashes });
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/py/rosbags_check.py");
    let mut child = Command::new(&py)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python starts");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(job.to_string().as_bytes())
        .expect("job written");
    let out = child.wait_with_output().expect("python ends");
    assert!(
        out.status.success(),
        "rosbags_check.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("report json");
    println!("rosbags checked {} payloads and hashes", report["checked"]);
    assert_eq!(report["failures"], json!([]), "{report}");
    assert_eq!(report["checked"], 7 + 16, "{report}");
}
