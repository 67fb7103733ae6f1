//! Whole simulated cells: real processes on a real bus (zenoh on loopback,
//! ephemeral ports, multicast off), with faults injected from outside.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bus::{BusConfig, Keys};

fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    // target/<profile>/deps/<test> -> target/<profile>
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .to_path_buf()
}

fn bgbg() -> PathBuf {
    target_dir().join("bgbg")
}

/// Whole cells run one at a time: seven processes each would starve one another on a 2-core
/// machine. `cargo test` runs the tests of this file on parallel threads; each test holds this
/// lock for its whole length (under nextest, one process per test, it is never contended).
/// A test that failed poisons the lock; the next one still runs.
fn one_cell_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

struct Cell {
    child: Child,
    dir: Option<tempfile::TempDir>,
    hub: String,
    prefix: String,
}

/// `kill -<signal> <pid>`; `what` names the process in the failure.
fn send_signal(pid: u32, signal: &str, what: &str) {
    let ok = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(pid.to_string())
        .status()
        .expect("kill");
    assert!(ok.success(), "kill -{signal} {what}");
}

impl Cell {
    fn start(scenario: &str, seed: u64, extra: &[&str]) -> Self {
        Self::start_for(scenario, seed, 120, extra)
    }

    fn start_for(scenario: &str, seed: u64, timeout_s: u32, extra: &[&str]) -> Self {
        // Arms on the ros2 backend move in real time.
        let speed = if extra.contains(&"ros2") { 1.0 } else { 10.0 };
        Self::launch(
            &tests::scenario_path(scenario),
            seed,
            timeout_s,
            speed,
            extra,
        )
    }

    fn launch(scenario: &Path, seed: u64, timeout_s: u32, speed: f64, extra: &[&str]) -> Self {
        let dir = tempfile::tempdir().expect("run dir");
        let port = free_port();
        let hub = format!("tcp/127.0.0.1:{port}");
        let prefix = format!("test-{port}");
        let child = Command::new(bgbg())
            .args(["launch", "--scenario"])
            .arg(scenario)
            .args([
                "--seed",
                &seed.to_string(),
                "--speed",
                &speed.to_string(),
                "--timeout",
                &timeout_s.to_string(),
            ])
            .args(["--hub", &hub, "--prefix", &prefix])
            .arg("--run-dir")
            .arg(dir.path())
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("bgbg launch starts");
        Self {
            child,
            dir: Some(dir),
            hub,
            prefix,
        }
    }

    fn pid(&self, process: &str) -> u32 {
        let path = self.path().join("pids").join(format!("{process}.pid"));
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(text) = std::fs::read_to_string(&path) {
                if let Ok(pid) = text.trim().parse() {
                    return pid;
                }
            }
            assert!(Instant::now() < deadline, "no pid file {}", path.display());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn signal(&self, process: &str, signal: &str) {
        send_signal(self.pid(process), signal, process);
    }

    /// Ask a lingering launcher to end the cell now (SIGTERM, as Ctrl-C would); `finish` then
    /// collects its result.
    fn stop(&self) {
        send_signal(self.child.id(), "TERM", "the launcher");
    }

    /// Wait for the launcher; returns (exit success, result.json).
    fn finish(mut self) -> (bool, serde_json::Value, tempfile::TempDir) {
        let deadline = Instant::now() + Duration::from_secs(150);
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("wait") {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("launcher did not finish");
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let text = std::fs::read_to_string(self.path().join("result.json")).expect("result.json");
        let result: serde_json::Value = serde_json::from_str(&text).expect("result json");
        if !status.success() {
            self.report_failure();
        }
        let dir = self.dir.take().expect("run dir");
        (status.success(), result, dir)
    }

    /// A cell that did not assemble: print the end of every process's log
    /// and every process's final status (CI keeps only the output), and
    /// copy both to `target/cell-failures/<prefix>/` for a local look.
    fn report_failure(&self) {
        let logs = self.path().join("logs");
        let kept = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../target/cell-failures")
            .join(&self.prefix);
        let _ = std::fs::create_dir_all(&kept);
        let Ok(entries) = std::fs::read_dir(&logs) else {
            return;
        };
        let mut paths: Vec<_> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for path in paths {
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue;
            };
            if let Some(name) = path.file_name() {
                let _ = std::fs::write(kept.join(name), &text);
            }
            let lines: Vec<&str> = text.lines().collect();
            eprintln!("── {} (last 20 of {} lines)", path.display(), lines.len());
            for line in &lines[lines.len().saturating_sub(20)..] {
                eprintln!("{line}");
            }
        }
        if let Ok(text) = std::fs::read_to_string(self.path().join("status.json")) {
            let _ = std::fs::write(kept.join("status.json"), &text);
            if let Ok(serde_json::Value::Object(all)) = serde_json::from_str(&text) {
                eprintln!("── final statuses");
                for (key, status) in all {
                    eprintln!("{key} {status}");
                }
            }
        }
        eprintln!("logs kept in {}", kept.display());
    }

    fn path(&self) -> &Path {
        self.dir.as_ref().expect("run dir").path()
    }

    fn keys(&self) -> Keys {
        Keys::new(&self.prefix).expect("prefix")
    }

    /// Whether the launcher is still running.
    fn running(&mut self) -> bool {
        self.child.try_wait().expect("wait").is_none()
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        let _ = self.child.kill();
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

async fn client(hub: &str) -> zenoh::Session {
    // The launcher may still be starting: retry for a while.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    loop {
        match zenoh::open(BusConfig::tool(hub).to_zenoh().expect("config")).await {
            Ok(s) => return s,
            Err(e) => assert!(
                tokio::time::Instant::now() < deadline,
                "no cell at {hub}: {e}"
            ),
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn status(session: &zenoh::Session, key: &str) -> Option<serde_json::Value> {
    let replies = session
        .get(key)
        .timeout(Duration::from_secs(1))
        .await
        .ok()?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            return serde_json::from_slice(&sample.payload().to_bytes()).ok();
        }
    }
    None
}

async fn wait_for<T>(what: &str, limit: Duration, mut probe: impl AsyncFnMut() -> Option<T>) -> T {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        if let Some(v) = probe().await {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn placed(session: &zenoh::Session, keys: &Keys) -> u64 {
    status(session, &keys.status(bus::Role::WorldState, "main"))
        .await
        .and_then(|s| s["placed"].as_u64())
        .unwrap_or(0)
}

/// Watches every arm's published sub-goals for the one-holder rule: two
/// arms must never both claim to hold the same component at the same time
/// (claims within `SIMULTANEOUS` of each other; a dead arm's last claim ages
/// out).
#[derive(Default)]
struct ClaimMonitor {
    latest: std::collections::BTreeMap<u16, bus::SubGoalMsg>,
    violations: Vec<String>,
    seen: u64,
}

impl ClaimMonitor {
    const SIMULTANEOUS_US: u64 = 200_000;

    fn observe(&mut self, sample: &zenoh::sample::Sample) {
        let Ok(m) = bus::decode::<bus::SubGoalMsg>(&sample.payload().to_bytes()) else {
            return;
        };
        self.seen += 1;
        if m.holding {
            for (arm, other) in &self.latest {
                if *arm != m.arm
                    && other.holding
                    && other.component == m.component
                    && m.stamp_us.abs_diff(other.stamp_us) < Self::SIMULTANEOUS_US
                {
                    self.violations.push(format!(
                        "arms {} and {} both hold component {:?}",
                        arm, m.arm, m.component
                    ));
                }
            }
        }
        self.latest.insert(m.arm, m);
    }
}

type Samples =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Watch the left arm's liveliness and every arm's sub-goals; once the left
/// arm holds a part (mid-assembly, the hardest moment), SIGKILL it.
async fn kill_left_while_carrying(
    cell: &Cell,
    s: &zenoh::Session,
) -> (Samples, Samples, ClaimMonitor, Instant) {
    kill_while_carrying(cell, s, "left", 0).await
}

/// SIGKILL agent-arm `name` (arm id `id`) as soon as it publishes a
/// sub-goal saying it holds a part; its liveliness, every sub-goal (fed to
/// a claim monitor so far) and the kill time.
async fn kill_while_carrying(
    cell: &Cell,
    s: &zenoh::Session,
    name: &str,
    id: u16,
) -> (Samples, Samples, ClaimMonitor, Instant) {
    let keys = cell.keys();
    let alive = s
        .liveliness()
        .declare_subscriber(keys.alive(bus::Role::Arm, name))
        .history(true)
        .await
        .expect("liveliness");
    let subgoals = s
        .declare_subscriber(keys.all_subgoals())
        .await
        .expect("subscribe");
    let mut monitor = ClaimMonitor::default();
    until_holding(&subgoals, &mut monitor, Some(id), Duration::from_secs(60)).await;
    let killed = Instant::now();
    cell.signal(&format!("agent-arm-{name}"), "KILL");
    (alive, subgoals, monitor, killed)
}

/// Wait until `arm` (any arm for `None`) publishes a sub-goal saying it
/// holds a part, feeding `monitor` meanwhile.
async fn until_holding(
    subgoals: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    monitor: &mut ClaimMonitor,
    arm: Option<u16>,
    limit: Duration,
) {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let sample = tokio::time::timeout_at(deadline, subgoals.recv_async())
            .await
            .expect("the arm holds a part in time")
            .expect("sample");
        monitor.observe(&sample);
        if monitor
            .latest
            .iter()
            .any(|(a, m)| arm.is_none_or(|arm| arm == *a) && m.holding)
        {
            return;
        }
    }
}

/// Feed `monitor` until the launcher exits.
async fn monitor_until_done(
    cell: &mut Cell,
    subgoals: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    monitor: &mut ClaimMonitor,
) {
    while cell.running() {
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subgoals.recv_async()).await
        {
            monitor.observe(&sample);
        }
    }
}

fn died(result: &serde_json::Value) -> Vec<&str> {
    result["died"]
        .as_array()
        .expect("died")
        .iter()
        .filter_map(|d| d["name"].as_str())
        .collect()
}

#[test]
fn the_default_scenario_assembles_across_processes() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 1, &[]);
    let prefix = cell.prefix.clone();
    let (ok, result, dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["assembled"], true);
    assert_eq!(result["placed"], 8);
    assert!(
        result["died"].as_array().is_some_and(Vec::is_empty),
        "{result}"
    );
    for process in [
        "sim-world",
        "tag-filter",
        "world-state",
        "agent-arm-left",
        "agent-arm-right",
        "kinova-bridge-left",
    ] {
        assert!(dir
            .path()
            .join("logs")
            .join(format!("{process}.log"))
            .exists());
        assert!(dir
            .path()
            .join("pids")
            .join(format!("{process}.pid"))
            .exists());
    }
    // Every process's final status, by key.
    let statuses: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("status.json")).expect("status.json"),
    )
    .expect("status json");
    for (role, name) in [("arm", "left"), ("arm", "right"), ("world-state", "main")] {
        let status = &statuses[format!("{prefix}/status/{role}/{name}")];
        assert_eq!(status["name"], name, "{statuses}");
    }
}

/// Run a two-arm scenario to completion, require every part placed, and
/// return `result.json`, the final statuses of the left and right bridges,
/// and the run directory.
fn two_arm_cell(
    scenario: &str,
    seed: u64,
    extra: &[&str],
) -> (serde_json::Value, [serde_json::Value; 2], tempfile::TempDir) {
    let cell = Cell::start(scenario, seed, extra);
    let prefix = cell.prefix.clone();
    let (ok, result, dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["placed"], result["components"], "{result}");
    let statuses: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("status.json")).expect("status.json"),
    )
    .expect("status json");
    let bridge = |arm: &str| statuses[format!("{prefix}/status/bridge/{arm}")].clone();
    (result, [bridge("left"), bridge("right")], dir)
}

#[test]
fn two_gen3_arms_driven_in_joint_space_assemble_their_pins() {
    let _serial = one_cell_at_a_time();
    let (_, bridges, _dir) = two_arm_cell("gen3-pair", 3, &[]);
    for bridge in &bridges {
        // The joint-space path ran: IK, joint limits and the clearance check
        // against the other arm's published joints.
        assert_eq!(bridge["backend"], "sim-gen3", "{bridge}");
        assert_eq!(bridge["ik_reached"], true, "{bridge}");
        assert!(bridge["clearance"].is_null(), "{bridge}");
    }
}

/// Run `scenarios/torso.toml` (seed 2) to completion with the traveller
/// handed over; the final statuses of the two bridges and the run directory.
fn torso_bridges(extra: &[&str]) -> ([serde_json::Value; 2], tempfile::TempDir) {
    let (result, bridges, dir) = two_arm_cell("torso", 2, extra);
    // All five placed: the traveller starts where only the left arm
    // reaches and ends where only the right one does, so it was handed over.
    // pinC, pinD and the traveller at least (a part re-placed counts again).
    assert!(
        result["placed_by_arm"]["right"]
            .as_u64()
            .is_some_and(|n| n >= 3),
        "{result}"
    );
    (bridges, dir)
}

#[test]
fn two_gen3_arms_on_one_torso_hand_a_pin_over_in_joint_space() {
    let _serial = one_cell_at_a_time();
    let (bridges, _dir) = torso_bridges(&[]);
    for bridge in &bridges {
        assert_eq!(bridge["backend"], "sim-gen3", "{bridge}");
        assert!(bridge["clearance"].is_null(), "{bridge}");
    }
}

/// What a cell's ros2_kortex stand-in saw (its `--report`, written as the
/// cell ended).
fn standin_report(dir: &Path, arm: &str) -> serde_json::Value {
    let path = dir.join(format!("ros2-kortex-standin-{arm}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("stand-in report")
}

fn check_ros2_bridges(bridges: &[serde_json::Value; 2], dir: &Path, what: &str) {
    for (arm, bridge) in ["left", "right"].iter().zip(bridges) {
        assert_eq!(bridge["backend"], "ros2", "{bridge}");
        // Joint states came back from the stand-in and none was refused.
        assert!(
            bridge["ros2"]["sent"].as_u64().is_some_and(|n| n > 100),
            "{bridge}"
        );
        assert!(
            bridge["ros2"]["joint_states"]
                .as_u64()
                .is_some_and(|n| n > 100),
            "{bridge}"
        );
        assert_eq!(bridge["ros2"]["refused"], 0, "{bridge}");
        assert_eq!(bridge["ros2"]["not_sent"], 0, "{bridge}");
        // Each placement took a close and an open goal of the gripper's
        // action (and one open at start), none refused.
        let gripper = &bridge["ros2"]["gripper"];
        assert!(gripper["done"].as_u64().is_some_and(|n| n >= 3), "{bridge}");
        assert_eq!(gripper["refused"], 0, "{bridge}");
        // The controller (an independent stand-in applying its rules)
        // accepted every trajectory.
        let r = standin_report(dir, arm);
        println!(
            "{what} {arm}: {} trajectories accepted, {} refused",
            r["trajectories"]["accepted"], r["trajectories"]["refused"]
        );
        assert_eq!(r["trajectories"]["refused"], 0, "{r}");
        assert!(
            r["trajectories"]["accepted"]
                .as_u64()
                .is_some_and(|n| n > 100),
            "{r}"
        );
    }
}

#[test]
fn with_the_ros2_backend_the_torso_arms_drive_ros2_kortex_stand_ins_and_hand_over() {
    if tests::python_with(&["zenoh", "rosbags"]).is_none() {
        return;
    }
    let _serial = one_cell_at_a_time();
    for seed in [2, 31] {
        let (result, bridges, dir) = two_arm_cell("torso", seed, &["--arm-backend", "ros2"]);
        assert!(
            result["placed_by_arm"]["right"]
                .as_u64()
                .is_some_and(|n| n >= 3),
            "{result}"
        );
        check_ros2_bridges(&bridges, dir.path(), &format!("seed {seed}"));
    }
}

/// A process's command line, from `/proc`.
fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .expect("cmdline")
        .split(|b| *b == 0)
        .filter(|a| !a.is_empty())
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect()
}

#[test]
fn a_ros2_driver_killed_mid_run_leaves_its_workspace_and_its_arm_rejoins_when_it_is_back() {
    if tests::python_with(&["zenoh", "rosbags"]).is_none() {
        return;
    }
    let _serial = one_cell_at_a_time();
    // The run a new user tried: the left driver SIGKILLed 6 s into seed 31.
    let cell = Cell::start("torso", 31, &["--arm-backend", "ros2"]);
    let rt = runtime();
    let s = rt.block_on(client(&cell.hub));
    std::thread::sleep(Duration::from_secs(6));
    let pid = cell.pid("ros2-kortex-standin-left");
    let args = cmdline(pid);
    send_signal(pid, "KILL", "the left stand-in");
    let killed = Instant::now();
    let keys = Keys::new(&cell.prefix).expect("keys");
    let (mut left_held, mut left_agent_holds, mut right_takes_over) = (None, None, None);
    while killed.elapsed() < Duration::from_secs(4) {
        let bridge = rt.block_on(status(&s, &keys.status(bus::Role::Bridge, "left")));
        let agent = rt.block_on(status(&s, &keys.status(bus::Role::Arm, "left")));
        let right = rt.block_on(status(&s, &keys.status(bus::Role::Arm, "right")));
        let t = killed.elapsed().as_secs_f64();
        if std::env::var_os("BGBG_DEBUG").is_some() {
            println!("{t:.1} {bridge:?}\n{agent:?}\n{right:?}");
        }
        // Stale joints, or the controller gone from the ROS graph: either.
        if bridge.is_some_and(|b| b["hold"].is_object() && b["ready"] == false) {
            left_held.get_or_insert(t);
        }
        if agent.is_some_and(|a| {
            a["hold_reason"]
                .as_str()
                .is_some_and(|r| r.contains("bridge"))
        }) {
            left_agent_holds.get_or_insert(t);
        }
        if right.is_some_and(|r| {
            r["taking_over"]
                .as_array()
                .is_some_and(|a| a.iter().any(|n| n == "left"))
        }) {
            right_takes_over.get_or_insert(t);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // The driver comes back, the arm where the bridge last measured it (a
    // driver's restart does not move the arm).
    let last: bus::JointStateMsg = rt
        .block_on(async {
            let sub = s
                .declare_subscriber(keys.arm_joints("left"))
                .with(zenoh::handlers::RingChannel::new(1))
                .await
                .expect("subscribe");
            let sample = tokio::time::timeout(Duration::from_secs(2), sub.recv_async())
                .await
                .expect("the left bridge's joints")
                .expect("sample");
            bus::decode(&sample.payload().to_bytes())
        })
        .expect("joints");
    let mut again = args.clone();
    let at = again
        .iter()
        .position(|a| a.starts_with("--initial-joints="))
        .expect("--initial-joints");
    let q: Vec<String> = last.position.iter().map(|q| format!("{q:.6}")).collect();
    again[at] = format!("--initial-joints={}", q.join(","));
    let mut back = Command::new(&again[0])
        .args(&again[1..])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the stand-in again");
    let (ok, result, dir) = cell.finish();
    let _ = back.kill();
    let _ = back.wait();
    println!(
        "left driver killed: bridge held after {left_held:?} s, its agent stopped after \
         {left_agent_holds:?} s, the right arm took over after {right_takes_over:?} s"
    );
    assert!(left_held.is_some_and(|t| t < 1.0), "{left_held:?}");
    assert!(left_agent_holds.is_some(), "the left agent kept planning");
    assert!(right_takes_over.is_some(), "the right arm never took over");
    assert!(ok, "{result}");
    assert_eq!(result["placed"], result["components"], "{result}");
    let _ = dir;
}

#[test]
fn an_arm_killed_while_carrying_is_seen_gone_within_a_second_and_the_survivor_finishes() {
    let _serial = one_cell_at_a_time();
    for seed in [2, 5, 7] {
        let mut cell = Cell::start("square", seed, &[]);
        let rt = runtime();
        let (gone_after, monitor) = rt.block_on(async {
            let s = client(&cell.hub).await;
            let (alive, subgoals, mut monitor, killed) = kill_left_while_carrying(&cell, &s).await;
            let gone_after = loop {
                let sample = tokio::time::timeout(Duration::from_secs(5), alive.recv_async())
                    .await
                    .expect("liveliness change within 5 s")
                    .expect("sample");
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    break killed.elapsed();
                }
            };
            monitor_until_done(&mut cell, &subgoals, &mut monitor).await;
            (gone_after, monitor)
        });
        assert!(
            gone_after < Duration::from_secs(1),
            "seed {seed}: seen gone after {gone_after:?}"
        );
        assert!(
            monitor.violations.is_empty(),
            "seed {seed}: {:?}",
            monitor.violations
        );
        let (ok, result, _dir) = cell.finish();
        assert!(ok, "seed {seed}: {result}");
        assert_eq!(died(&result), ["agent-arm-left"], "seed {seed}");
        assert_eq!(result["contested_grasps"], 0, "seed {seed}: {result}");
    }
}

#[test]
fn with_three_arms_the_survivors_take_over_the_killed_middle_arms_slice() {
    let _serial = one_cell_at_a_time();
    // The middle hand's slice of the row lies outside both other hands'
    // assigned sets: the cell completes only if they grow over it.
    let mut cell = Cell::start("three-arms", 1, &[]);
    let keys = cell.keys();
    let rt = runtime();
    let monitor = rt.block_on(async {
        let s = client(&cell.hub).await;
        let (_alive, subgoals, mut monitor, _) = kill_while_carrying(&cell, &s, "middle", 1).await;
        wait_for(
            "the survivors to take over the middle slice",
            Duration::from_secs(5),
            async || {
                for name in ["west", "east"] {
                    let st = status(&s, &keys.status(bus::Role::Arm, name)).await?;
                    let over = st["taking_over"] == serde_json::json!(["middle"]);
                    if !(st["workspace"] == "grown" && over && st["peers"] == 1) {
                        return None;
                    }
                }
                Some(())
            },
        )
        .await;
        monitor_until_done(&mut cell, &subgoals, &mut monitor).await;
        monitor
    });
    assert!(monitor.violations.is_empty(), "{:?}", monitor.violations);
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(died(&result), ["agent-arm-middle"]);
    assert_eq!(result["contested_grasps"], 0, "{result}");
}

#[test]
fn a_killed_arm_restarted_rejoins_without_two_arms_holding_one_part() {
    let _serial = one_cell_at_a_time();
    let mut cell = Cell::start("square", 4, &["--restart"]);
    let keys = cell.keys();
    let rt = runtime();
    let monitor = rt.block_on(async {
        let s = client(&cell.hub).await;
        let (alive, subgoals, mut monitor, _) = kill_left_while_carrying(&cell, &s).await;
        // Gone, then back: the launcher restarts it.
        let mut went = false;
        loop {
            let sample = tokio::time::timeout(Duration::from_secs(10), alive.recv_async())
                .await
                .expect("liveliness change within 10 s")
                .expect("sample");
            match sample.kind() {
                zenoh::sample::SampleKind::Delete => went = true,
                zenoh::sample::SampleKind::Put if went => break,
                zenoh::sample::SampleKind::Put => {}
            }
        }
        // The two arms see each other again and both work on.
        wait_for(
            "the arms to see each other again",
            Duration::from_secs(10),
            async || {
                let left = status(&s, &keys.status(bus::Role::Arm, "left")).await?;
                let right = status(&s, &keys.status(bus::Role::Arm, "right")).await?;
                (left["peers"] == 1 && right["peers"] == 1).then_some(())
            },
        )
        .await;
        monitor_until_done(&mut cell, &subgoals, &mut monitor).await;
        monitor
    });
    assert!(monitor.violations.is_empty(), "{:?}", monitor.violations);
    assert!(
        monitor.seen > 100,
        "watched only {} sub-goals",
        monitor.seen
    );
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(died(&result), ["agent-arm-left"]);
    assert_eq!(result["contested_grasps"], 0, "{result}");
}

#[test]
fn a_stopped_arm_is_treated_as_gone_and_its_hand_stops_then_it_resumes_on_fresh_state() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 3, &[]);
    let keys = cell.keys();
    let scenario = tests::scenario("square");
    let rt = runtime();
    rt.block_on(async {
        let s = client(&cell.hub).await;
        let snapshots = s
            .declare_subscriber(keys.world_snapshot())
            .with(zenoh::handlers::FifoChannel::new(100_000))
            .await
            .expect("subscribe");
        let left_subgoals = s
            .declare_subscriber(keys.arm_subgoal("left"))
            .with(zenoh::handlers::FifoChannel::new(100_000))
            .await
            .expect("subscribe");
        wait_for("a placed part", Duration::from_secs(60), async || {
            (placed(&s, &keys).await >= 1).then_some(())
        })
        .await;
        cell.signal("agent-arm-left", "STOP");
        let stopped = Instant::now();
        // The peer drops it from its stale sub-goal stamps, long before
        // zenoh's lease would expire (~10 s).
        let noticed = loop {
            let st = status(&s, &keys.status(bus::Role::Arm, "right")).await;
            if st.is_some_and(|st| st["peers"] == 0) {
                break stopped.elapsed();
            }
            assert!(
                stopped.elapsed() < Duration::from_secs(3),
                "the right arm still sees its peer"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        assert!(
            noticed < Duration::from_millis(500),
            "noticed after {noticed:?}"
        );
        // Its bridge's watchdog halts the hand.
        wait_for(
            "the left bridge to halt",
            Duration::from_secs(3),
            async || {
                let st = status(&s, &keys.status(bus::Role::Bridge, "left")).await?;
                (st["halted"] == true).then_some(())
            },
        )
        .await;
        // Stopped for longer than any input stays fresh.
        tokio::time::sleep(Duration::from_millis(700)).await;
        cell.signal("agent-arm-left", "CONT");
        // After SIGCONT: every plan (anything but `hold`) is made on a
        // snapshot that was fresh when the arm published its plan.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let mut stamps = std::collections::HashMap::new();
        while let Ok(Some(sample)) = snapshots.try_recv() {
            if let Ok(snap) = bus::decode::<bus::WorldSnapshot>(&sample.payload().to_bytes()) {
                stamps.insert(snap.seq, snap.stamp_us);
            }
        }
        let limit_us = scenario.runtime.input_stale_ms * 1000 + 20_000;
        let (mut plans, mut holds) = (0, 0);
        while let Ok(Some(sample)) = left_subgoals.try_recv() {
            let Ok(m) = bus::decode::<bus::SubGoalMsg>(&sample.payload().to_bytes()) else {
                continue;
            };
            if m.phase == bus::Phase::Hold {
                holds += 1;
                continue;
            }
            if let Some(snap_stamp) = stamps.get(&m.snapshot_seq) {
                assert!(
                    m.stamp_us.saturating_sub(*snap_stamp) <= limit_us,
                    "planned on snapshot {} from {} ms before: {m:?}",
                    m.snapshot_seq,
                    m.stamp_us.saturating_sub(*snap_stamp) / 1000
                );
                plans += 1;
            }
        }
        assert!(
            plans > 0,
            "the arm made no plan after SIGCONT (holds: {holds})"
        );
    });
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["contested_grasps"], 0, "{result}");
}

#[test]
fn garbage_on_every_key_is_counted_and_survived() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start_for("handover", 1, 30, &["--linger"]);
    let keys = cell.keys();
    let rt = runtime();
    rt.block_on(async {
        let s = client(&cell.hub).await;
        wait_for("the world state", Duration::from_secs(20), async || {
            status(&s, &keys.status(bus::Role::WorldState, "main")).await
        })
        .await;
        let nan_target = bus::HandTarget {
            arm: 0,
            seq: 1,
            stamp_us: bus::now_us(),
            pose: bus::WirePose {
                x: f64::NAN,
                y: 0.0,
                z: 0.2,
                qw: 1.0,
                qx: 0.0,
                qy: 0.0,
                qz: 0.0,
            },
            gripper: bus::Gripper::Closed,
        };
        let nan_bytes = bus::encode(&nan_target).expect("encodes: NaN is caught on decode");
        let mut truncated = bus::encode(&bus::Progress {
            seq: 1,
            stamp_us: 1,
            placed: 0,
            total: 2,
            normalised_loss: 0.5,
            assembled: false,
        })
        .expect("encode");
        truncated.truncate(truncated.len() - 2);
        let payloads: Vec<Vec<u8>> = vec![
            b"garbage".to_vec(),
            vec![0xff; 3],
            truncated,
            vec![0u8; bus::MAX_PAYLOAD + 10],
            nan_bytes,
        ];
        let targets = [
            keys.world_snapshot(),
            keys.world_progress(),
            keys.arm_subgoal("left"),
            keys.arm_target("left"),
            keys.arm_state("left"),
            keys.arm_state("right"),
            keys.camera_detections("top"),
            keys.tags_components(),
        ];
        for round in 0..5 {
            for key in &targets {
                for p in &payloads {
                    // One oversized burst is enough; more only congests the links.
                    if round > 0 && p.len() > bus::MAX_PAYLOAD {
                        continue;
                    }
                    s.put(key, p.clone()).await.expect("put");
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        for (role, name) in [
            (bus::Role::Bridge, "left"),
            (bus::Role::WorldState, "main"),
            (bus::Role::TagFilter, "main"),
            (bus::Role::Arm, "left"),
            (bus::Role::Sim, "table"),
        ] {
            let st = status(&s, &keys.status(role, name)).await.expect("status");
            let dropped = st["counters"]["dropped_bad_sample"].as_u64().unwrap_or(0);
            assert!(dropped > 0, "{role:?}/{name} counted no bad samples: {st}");
        }
        // The cell lingers (so that it is still up for the garbage above); once it has
        // assembled, end it rather than wait out its timeout.
        wait_for("the assembly", Duration::from_secs(25), async || {
            status(&s, &keys.status(bus::Role::WorldState, "main"))
                .await
                .filter(|st| st["assembled"] == true)
        })
        .await;
        // The launcher reads progress every 50 ms; give it that one message.
        tokio::time::sleep(Duration::from_millis(300)).await;
    });
    cell.stop();
    let (_, result, _dir) = cell.finish();
    assert!(
        result["died"].as_array().is_some_and(Vec::is_empty),
        "a process died: {result}"
    );
    assert_eq!(result["assembled"], true, "{result}");
}

#[test]
fn two_cells_with_different_prefixes_do_not_see_each_other() {
    let _serial = one_cell_at_a_time();
    let a = Cell::start_for("handover", 1, 8, &["--linger"]);
    let b = Cell::start_for("handover", 2, 8, &["--linger"]);
    let rt = runtime();
    rt.block_on(async {
        let s = client(&a.hub).await;
        let sub = s.declare_subscriber("**").await.expect("subscribe");
        let deadline = tokio::time::Instant::now() + Duration::from_secs(4);
        let mut seen = 0;
        while let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
            let key = sample.key_expr().as_str().to_owned();
            assert!(key.starts_with(&a.prefix), "cell A's hub carried {key}");
            seen += 1;
        }
        assert!(seen > 0, "cell A published nothing");
    });
    let (_, ra, _da) = a.finish();
    let (_, rb, _db) = b.finish();
    assert_eq!(ra["assembled"], true, "{ra}");
    assert_eq!(rb["assembled"], true, "{rb}");
}

#[test]
fn world_state_and_tag_filter_restarted_mid_run_the_cell_recovers() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 1, &["--restart"]);
    let keys = cell.keys();
    let rt = runtime();
    rt.block_on(async {
        let s = client(&cell.hub).await;
        wait_for("a placed part", Duration::from_secs(60), async || {
            (placed(&s, &keys).await >= 1).then_some(())
        })
        .await;
        // A hung world-state: snapshots stop, the arms hold while their
        // inputs are stale, and resume when it comes back.
        cell.signal("world-state", "STOP");
        // Their status says why (`hold_reason`), and clears it on resuming.
        wait_for("the arms to hold", Duration::from_secs(5), async || {
            let st = status(&s, &keys.status(bus::Role::Arm, "right")).await?;
            (st["sub_goal"]["phase"] == "hold"
                && st["hold_reason"] == "the world snapshot is stale")
                .then_some(())
        })
        .await;
        cell.signal("world-state", "CONT");
        wait_for("the arms to resume", Duration::from_secs(5), async || {
            let st = status(&s, &keys.status(bus::Role::Arm, "right")).await?;
            (st["sub_goal"]["phase"] != "hold" && st["hold_reason"].is_null()).then_some(())
        })
        .await;
        // A dead world-state, restarted by the launcher (--restart), killed
        // while an arm carries a part: the new one must learn that the
        // closed gripper holds it (it never saw the grasp).
        let subgoals = s
            .declare_subscriber(keys.all_subgoals())
            .await
            .expect("subscribe");
        let mut monitor = ClaimMonitor::default();
        until_holding(&subgoals, &mut monitor, None, Duration::from_secs(30)).await;
        cell.signal("world-state", "KILL");
        tokio::time::sleep(Duration::from_millis(300)).await;
        wait_for("world-state back", Duration::from_secs(20), async || {
            status(&s, &keys.status(bus::Role::WorldState, "main")).await
        })
        .await;
        cell.signal("tag-filter", "KILL");
        wait_for("tag-filter back", Duration::from_secs(20), async || {
            status(&s, &keys.status(bus::Role::TagFilter, "main")).await
        })
        .await;
    });
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    let died: Vec<&str> = result["died"]
        .as_array()
        .expect("died")
        .iter()
        .filter_map(|d| d["name"].as_str())
        .collect();
    assert_eq!(died, ["world-state", "tag-filter"]);
}

#[test]
fn bench_bus_measures_baseline_and_replanning_across_processes() {
    let _serial = one_cell_at_a_time();
    // A smoke run of `bgbg bench bus` (figures are judged in docs/bus.md,
    // never here): echo processes, real agents, every line printed.
    let port = free_port();
    let out = Command::new(bgbg())
        .args(["bench", "bus", "--samples", "20", "--scenario"])
        .arg(tests::scenario_path("square"))
        .args(["--hub", &format!("tcp/127.0.0.1:{port}")])
        .output()
        .expect("bgbg bench bus runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for line in [
        "one_way_bus_us median=",
        "one_way_bus_back_to_back_us median=",
        "planner_tick_us median=",
        "replanning_latency_us median=",
        "round_trip_to_target_us median=",
        "target: median replanning latency",
    ] {
        assert!(text.contains(line), "no `{line}` in:\n{text}");
    }
}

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

/// Perception from pixels: sim-world renders its camera's frames, tag-filter
/// detects the tags in them and solves each part's pose, and the arms work
/// the square to convergence on what it publishes (docs/perception.md: it
/// assembled in 8 of 8 seeds run alone, but a run beside other tests ended
/// at 6 of 8 placed, so the whole assembly is not what this test requires).
#[test]
fn with_a_synthetic_camera_the_square_converges_from_rendered_frames() {
    let _serial = one_cell_at_a_time();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/square-in-view.toml");
    let cell = Cell::launch(&scenario, 1, 120, 2.0, &["--camera", "synthetic"]);
    let keys = Keys::new(&cell.prefix).expect("keys");
    let rt = runtime();
    let frames = rt.block_on(async {
        let session = client(&cell.hub).await;
        let filter_key = keys.status(bus::Role::TagFilter, "main");
        let perceived = wait_for(
            "all 8 parts perceived from frames",
            Duration::from_secs(40),
            async || {
                let s = status(&session, &filter_key).await?;
                (s["perceived_components"] == 8 && s["stale_components"] == 0).then_some(s)
            },
        )
        .await;
        let tags = perceived["counters"]["tags_detected"].as_u64().unwrap_or(0);
        let frames = perceived["counters"]["frames_detected"]
            .as_u64()
            .unwrap_or(0);
        assert!(frames > 0 && tags >= 8 * frames, "{perceived}");
        // Parts at rest are solved on their supports (world-state says
        // which are held).
        let resting = wait_for(
            "estimates of parts at rest",
            Duration::from_secs(20),
            async || {
                let s = status(&session, &filter_key).await?;
                s["counters"]["resting_estimates"]
                    .as_u64()
                    .filter(|n| *n > 0)
            },
        )
        .await;
        eprintln!(
            "synthetic camera: {frames} frames, {tags} tags detected, {resting} resting estimates"
        );
        // Tracking (the launcher passes `--track`): once every part has a
        // pose, frames are read only around the tags it knows, every fifth
        // whole.
        wait_for(
            "frames read whole and around known tags",
            Duration::from_secs(20),
            async || {
                let s = status(&session, &filter_key).await?;
                let count = |k: &str| s["counters"][k].as_u64().unwrap_or(0);
                (count("whole_frames") > 0 && count("tracked_frames") > count("whole_frames"))
                    .then_some(())
            },
        )
        .await;
        frames
    });
    let (_, result, _dir) = cell.finish();
    eprintln!("synthetic camera cell: {result}");
    // The paper's convergence (normalised loss below 0.05) and most parts
    // placed; before issue #10's fixes the same run ended at 3 of 8 placed
    // with a normalised loss of 0.28.
    let loss = result["final_normalised_loss"]
        .as_f64()
        .unwrap_or(f64::INFINITY);
    assert!(loss < 0.05, "{result}");
    assert!(result["placed"].as_u64().unwrap_or(0) >= 5, "{result}");
    assert!(
        result["died"].as_array().is_some_and(Vec::is_empty),
        "{result}"
    );
    assert!(frames > 0);
}

/// `bgbg estop` or `bgbg estop --reset` against a cell; its output.
fn estop(cell: &Cell, reset: bool) -> String {
    let mut cmd = Command::new(bgbg());
    cmd.arg("estop");
    if reset {
        cmd.arg("--reset");
    }
    let out = cmd
        .args(["--hub", &cell.hub, "--prefix", &cell.prefix])
        .stdin(Stdio::null())
        .output()
        .expect("bgbg estop runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "bgbg estop (reset: {reset}) failed:\n{text}"
    );
    text
}

#[test]
fn the_estop_stops_the_default_cell_a_restarted_bridge_stays_stopped_and_only_the_reset_releases_it(
) {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 3, &["--restart"]);
    let rt = runtime();
    let s = rt.block_on(client(&cell.hub));
    let keys = Keys::new(&cell.prefix).expect("keys");
    std::thread::sleep(Duration::from_secs(2));
    let said = estop(&cell, false);
    println!("{said}");
    let bridge = |arm: &str| rt.block_on(status(&s, &keys.status(bus::Role::Bridge, arm)));
    let agent = |arm: &str| rt.block_on(status(&s, &keys.status(bus::Role::Arm, arm)));
    for arm in ["left", "right"] {
        let b = bridge(arm).expect("bridge status");
        assert_eq!(b["hold"]["kind"], "estop", "{b}");
        assert_eq!(b["ready"], false, "{b}");
        let a = agent(arm).expect("agent status");
        assert!(
            a["hold_reason"]
                .as_str()
                .is_some_and(|r| r.contains("e-stop")),
            "{a}"
        );
    }
    // The hands stand still (braked to rest within 1 s at 10x speed).
    let hands = |rt: &tokio::runtime::Runtime| {
        rt.block_on(async {
            let sub = s
                .declare_subscriber(format!("{}/arm/*/state", cell.prefix))
                .with(zenoh::handlers::FifoChannel::new(256))
                .await
                .expect("subscribe");
            let mut last: std::collections::BTreeMap<u16, [f64; 3]> = Default::default();
            let mut moved = 0.0f64;
            let until = Instant::now() + Duration::from_millis(800);
            std::thread::sleep(Duration::from_millis(300));
            while Instant::now() < until {
                if let Ok(Ok(sample)) =
                    tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await
                {
                    if let Ok(h) = bus::decode::<bus::HandStateMsg>(&sample.payload().to_bytes()) {
                        let p = [h.pose.x, h.pose.y, h.pose.z];
                        if let Some(q) = last.insert(h.arm, p) {
                            let d = ((p[0] - q[0]).powi(2)
                                + (p[1] - q[1]).powi(2)
                                + (p[2] - q[2]).powi(2))
                            .sqrt();
                            moved = moved.max(d);
                        }
                    }
                }
            }
            moved
        })
    };
    std::thread::sleep(Duration::from_secs(1));
    let moved = hands(&rt);
    assert!(
        moved < 1e-4,
        "a hand moved {moved} m in one state period under the e-stop"
    );
    // A bridge that starts while the e-stop is engaged starts stopped.
    let old = bridge("left").expect("status")["uptime_s"]
        .as_f64()
        .unwrap_or(0.0);
    cell.signal("kinova-bridge-left", "KILL");
    let again = wait_for_sync(Duration::from_secs(15), || {
        bridge("left").filter(|b| b["uptime_s"].as_f64().is_some_and(|u| u < old))
    });
    assert_eq!(
        again["hold"]["kind"], "estop",
        "a restarted bridge moved: {again}"
    );
    assert_eq!(again["estop"]["engaged"], true, "{again}");
    // Only the operator's reset releases it; then the cell assembles.
    estop(&cell, true);
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["placed"], result["components"], "{result}");
}

fn wait_for_sync<T>(limit: Duration, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(Instant::now() < deadline, "not within {limit:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}
