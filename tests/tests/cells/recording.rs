//! `bgbg launch --record`: the recording read back by `bgbg inspect` and by
//! Python's `mcap`, and replayed to `bgbg spy`.

use std::path::Path;
use std::process::{Command, Stdio};

use bus::Keys;

use crate::harness::{bgbg, free_port, one_cell_at_a_time, Cell};

/// Python with the `mcap` package (`.ci/run` installs it into its venv),
/// as for rosbags: with `BGBG_PYTHON` set, a missing package fails.
fn python_with_mcap() -> Option<String> {
    let explicit = std::env::var("BGBG_PYTHON").ok();
    let py = explicit.clone().unwrap_or_else(|| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import mcap.reader"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match (ok, explicit) {
        (true, _) => Some(py),
        (false, Some(p)) => panic!("BGBG_PYTHON={p} has no mcap: `{p} -m pip install mcap`"),
        (false, None) => None,
    }
}

/// The independent reader: Python `mcap` (foxglove's), counting messages
/// per topic and checking each topic's log times never go back.
const PY_MCAP_COUNT: &str = r#"
import json, sys
from mcap.reader import make_reader
counts, last, back, encodings = {}, {}, 0, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    for schema, channel, message in reader.iter_messages():
        t = channel.topic
        counts[t] = counts.get(t, 0) + 1
        encodings[t] = [channel.message_encoding, schema.name if schema else None]
        if message.log_time < last.get(t, 0):
            back += 1
        last[t] = message.log_time
print(json.dumps({"counts": counts, "back": back, "encodings": encodings, "meta": meta}))
"#;

/// `bgbg launch --record`: the recorder starts before the cell and finishes
/// its file after it; `bgbg inspect` and Python's `mcap` read it back; and
/// `bgbg replay` of one key of it drives `bgbg spy` through the same
/// sequence of messages.
#[test]
fn a_recorded_cell_run_reads_back_in_bgbg_inspect_and_in_pythons_mcap_and_replays_to_spy() {
    let _serial = one_cell_at_a_time();
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("cell.mcap");
    let file_arg = file.display().to_string();
    let cell = Cell::start("square", 1, &["--record", &file_arg]);
    let keys = cell.keys();
    let (ok, result, _run) = cell.finish();
    assert!(ok, "{result}");

    let inspect = Command::new(bgbg())
        .args(["inspect", "--json"])
        .arg(&file)
        .output()
        .expect("bgbg inspect");
    assert!(
        inspect.status.success(),
        "{}",
        String::from_utf8_lossy(&inspect.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&inspect.stdout).expect("json");
    assert_eq!(report["finished"], true, "{report}");
    assert_eq!(report["metadata"]["seed"], "1");
    let channels = report["channels"].as_array().expect("channels");
    let count = |topic: &str| {
        channels
            .iter()
            .find(|c| c["topic"] == topic)
            .and_then(|c| c["messages"].as_u64())
            .unwrap_or(0)
    };
    for topic in [
        keys.world_snapshot(),
        keys.arm_subgoal("left"),
        keys.arm_target("right"),
        keys.arm_state("left"),
    ] {
        assert!(count(&topic) > 10, "{topic}: {report}");
        assert!(
            count(&format!("json/{topic}")) > 10,
            "json/{topic}: {report}"
        );
    }
    for c in channels {
        assert_eq!(c["decode_errors"], 0, "{c}");
        assert_eq!(c["out_of_order"], 0, "{c}");
    }

    let Some(py) = python_with_mcap() else {
        println!(
            "SKIPPED the Python mcap check: the mcap package not found (bash .ci/run \
             installs it into target/ci-venv; or set BGBG_PYTHON to a python with mcap)"
        );
        return;
    };
    let py_out = Command::new(&py)
        .args(["-c", PY_MCAP_COUNT])
        .arg(&file)
        .output()
        .expect("python runs");
    assert!(
        py_out.status.success(),
        "{}",
        String::from_utf8_lossy(&py_out.stderr)
    );
    let theirs: serde_json::Value = serde_json::from_slice(&py_out.stdout).expect("json");
    assert_eq!(theirs["back"], 0);
    for c in channels {
        let topic = c["topic"].as_str().expect("topic");
        assert_eq!(theirs["counts"][topic], c["messages"], "{topic}");
        assert_eq!(theirs["encodings"][topic][0], c["encoding"], "{topic}");
    }
    assert_eq!(
        theirs["encodings"][keys.world_snapshot()],
        serde_json::json!(["x-bgbg", "bgbg.WorldSnapshot"])
    );
    assert_eq!(theirs["meta"]["bgbg"]["seed"], "1");
    replays_to_spy(&file, &keys);
}

/// `bgbg replay --serve --lossless` of the left arm's sub-goals, watched by
/// `bgbg spy --json`: the same messages in the same order as recorded.
fn replays_to_spy(file: &Path, keys: &Keys) {
    let key = keys.arm_subgoal("left");
    let bytes = std::fs::read(file).expect("recording");
    let expr = zenoh::key_expr::KeyExpr::try_from(key.as_str()).expect("key");
    let recorded: Vec<u64> = deploy::replay::plan(&bytes, &[expr])
        .expect("plan")
        .iter()
        .map(|m| {
            bus::decode::<bus::SubGoalMsg>(&m.payload)
                .expect("decodes")
                .seq
        })
        .collect();
    assert!(recorded.len() > 10, "{}", recorded.len());
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let mut replay = Command::new(bgbg())
        .arg("replay")
        .arg(file)
        .args(["--serve", "--hub", &hub, "--keys", &key, "--speed", "4"])
        .args(["--lossless", "--wait-for-subscriber", "30"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("bgbg replay starts");
    let spy = Command::new(bgbg())
        .args([
            "spy",
            &key,
            "--json",
            "--hub",
            &hub,
            "--prefix",
            keys.prefix(),
        ])
        .args(["--count", &recorded.len().to_string(), "--duration", "60"])
        .output()
        .expect("bgbg spy");
    let replayed = replay.wait().expect("replay exits");
    let mut err = String::new();
    if let Some(mut e) = replay.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    assert!(replayed.success(), "{err}");
    let seen: Vec<u64> = String::from_utf8_lossy(&spy.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["key"] == key.as_str())
        .filter_map(|v| v["sample"]["message"]["seq"].as_u64())
        .collect();
    assert_eq!(seen, recorded, "spy saw the replay in the recorded order");
}
