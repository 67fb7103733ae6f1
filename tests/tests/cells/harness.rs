//! The harness of the cell tests: a cell started with `bgbg launch` on a
//! loopback hub of its own ([`Cell`]), a bus client to watch it, status
//! queries, waits, signals to its processes, and the one-holder watch over
//! the arms' sub-goals ([`ClaimMonitor`]).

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

/// The `bgbg` program `cargo build --workspace --bins` made beside this test.
pub fn bgbg() -> PathBuf {
    target_dir().join("bgbg")
}

/// Whole cells run one at a time: seven processes each would starve one another on a 2-core
/// machine. `cargo test` runs the tests of this file on parallel threads; each test holds this
/// lock for its whole length (under nextest, one process per test, it is never contended).
/// A test that failed poisons the lock; the next one still runs.
pub fn one_cell_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A loopback TCP port free at the time of asking.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A cell started with `bgbg launch` in a run directory of its own; killed
/// when dropped.
pub struct Cell {
    child: Child,
    dir: Option<tempfile::TempDir>,
    /// The cell's zenoh hub (`tcp/127.0.0.1:<port>`).
    pub hub: String,
    /// Its key prefix.
    pub prefix: String,
}

/// `kill -<signal> <pid>`; `what` names the process in the failure.
pub fn send_signal(pid: u32, signal: &str, what: &str) {
    let ok = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(pid.to_string())
        .status()
        .expect("kill");
    assert!(ok.success(), "kill -{signal} {what}");
}

impl Cell {
    /// A shipped scenario at `seed`, 120 s timeout, at the speed its backend allows.
    pub fn start(scenario: &str, seed: u64, extra: &[&str]) -> Self {
        Self::start_for(scenario, seed, 120, extra)
    }

    /// [`Cell::start`] with a timeout, s.
    pub fn start_for(scenario: &str, seed: u64, timeout_s: u32, extra: &[&str]) -> Self {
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

    /// `bgbg launch` of the scenario file `scenario`, with `extra` arguments.
    pub fn launch(scenario: &Path, seed: u64, timeout_s: u32, speed: f64, extra: &[&str]) -> Self {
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

    /// The pid of one of the cell's processes (from its pid file; waits up to 10 s).
    pub fn pid(&self, process: &str) -> u32 {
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

    /// `kill -<signal>` one of the cell's processes by name.
    pub fn signal(&self, process: &str, signal: &str) {
        send_signal(self.pid(process), signal, process);
    }

    /// Ask a lingering launcher to end the cell now (SIGTERM, as Ctrl-C would); `finish` then
    /// collects its result.
    pub fn stop(&self) {
        send_signal(self.child.id(), "TERM", "the launcher");
    }

    /// Wait for the launcher; returns (exit success, result.json).
    pub fn finish(mut self) -> (bool, serde_json::Value, tempfile::TempDir) {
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

    /// The run directory.
    pub fn path(&self) -> &Path {
        self.dir.as_ref().expect("run dir").path()
    }

    /// The cell's bus keys.
    pub fn keys(&self) -> Keys {
        Keys::new(&self.prefix).expect("prefix")
    }

    /// Whether the launcher is still running.
    pub fn running(&mut self) -> bool {
        self.child.try_wait().expect("wait").is_none()
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        let _ = self.child.kill();
    }
}

/// A two-thread tokio runtime for a test's bus client.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

/// A bus client on the cell's hub (waits up to 20 s for the hub).
pub async fn client(hub: &str) -> zenoh::Session {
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

/// One process's status (its queryable at `key`), or `None` within 1 s.
pub async fn status(session: &zenoh::Session, key: &str) -> Option<serde_json::Value> {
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

/// Poll `probe` every 50 ms until it gives a value; fails after `limit`.
pub async fn wait_for<T>(
    what: &str,
    limit: Duration,
    mut probe: impl AsyncFnMut() -> Option<T>,
) -> T {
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

/// world-state's count of placed components (0 before it answers).
pub async fn placed(session: &zenoh::Session, keys: &Keys) -> u64 {
    status(session, &keys.status(bus::Role::WorldState, "main"))
        .await
        .and_then(|s| s["placed"].as_u64())
        .unwrap_or(0)
}

/// Watches every arm's published sub-goals for the one-holder rule: two
/// arms must never both claim to hold the same component at the same time
/// (claims within `SIMULTANEOUS` of each other; a dead arm's last claim ages
/// out). It also keeps, per component, the arms that held it in turn.
#[derive(Default)]
pub struct ClaimMonitor {
    /// Each arm's latest sub-goal, by arm id.
    pub latest: std::collections::BTreeMap<u16, bus::SubGoalMsg>,
    /// Two arms claiming one component at once, as found.
    pub violations: Vec<String>,
    /// Sub-goals watched.
    pub seen: u64,
    /// Per component id, the arm ids whose sub-goals said they held it, in
    /// the order they took it (an arm taking it again after another is
    /// listed again; one arm's holds in a row, once).
    pub holders: std::collections::BTreeMap<u16, Vec<u16>>,
}

impl ClaimMonitor {
    /// Two claims this close in time are simultaneous.
    pub const SIMULTANEOUS_US: u64 = 200_000;

    /// Take one sample of `<prefix>/arm/*/subgoal` into account.
    pub fn observe(&mut self, sample: &zenoh::sample::Sample) {
        let Ok(m) = bus::decode::<bus::SubGoalMsg>(&sample.payload().to_bytes()) else {
            return;
        };
        self.seen += 1;
        if let (true, Some(component)) = (m.holding, m.component) {
            let arms = self.holders.entry(component).or_default();
            if arms.last() != Some(&m.arm) {
                arms.push(m.arm);
            }
        }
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

/// A zenoh subscriber's queue of samples.
pub type Samples =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Watch the left arm's liveliness and every arm's sub-goals; once the left
/// arm holds a part (mid-assembly, the hardest moment), SIGKILL it.
pub async fn kill_left_while_carrying(
    cell: &Cell,
    s: &zenoh::Session,
) -> (Samples, Samples, ClaimMonitor, Instant) {
    kill_while_carrying(cell, s, "left", 0).await
}

/// SIGKILL agent-arm `name` (arm id `id`) as soon as it publishes a
/// sub-goal saying it holds a part; its liveliness, every sub-goal (fed to
/// a claim monitor so far) and the kill time.
pub async fn kill_while_carrying(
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
pub async fn until_holding(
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
pub async fn monitor_until_done(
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

/// Watch every arm's sub-goals from now until the launcher exits: the
/// one-holder rule and who held what ([`ClaimMonitor`]).
pub fn watch_subgoals_until_done(cell: &mut Cell) -> ClaimMonitor {
    runtime().block_on(async {
        let s = client(&cell.hub).await;
        let subgoals = s
            .declare_subscriber(cell.keys().all_subgoals())
            .await
            .expect("subscribe");
        let mut monitor = ClaimMonitor::default();
        monitor_until_done(cell, &subgoals, &mut monitor).await;
        monitor
    })
}

/// The names of the processes `result.json` says died during the run.
pub fn died(result: &serde_json::Value) -> Vec<&str> {
    result["died"]
        .as_array()
        .expect("died")
        .iter()
        .filter_map(|d| d["name"].as_str())
        .collect()
}

/// Poll `probe` every 200 ms until it gives a value; fails after `limit`.
pub fn wait_for_sync<T>(limit: Duration, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(Instant::now() < deadline, "not within {limit:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}
