//! `bgbg launch`: start a whole simulated cell, one OS process per role and
//! per arm, and supervise it.
//!
//! The launcher is the cell's hub: it listens on the hub endpoint (default
//! `tcp/127.0.0.1:7447`) that every process and every tool connects to. It
//! writes `logs/<process>.log`, `pids/<process>.pid` and, at the end,
//! `result.json` into the run directory, and exits 0 only when the assembly
//! completed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use bus::{BusConfig, Keys, Node, Progress, Queue, Role, WorldSnapshot};
use serde::Serialize;
use tokio::process::{Child, Command};
use world_state::Scenario;

use crate::experiments::placement_error::PlacementRow;
use crate::experiments::run_files::{write_rows, PLACEMENT_CSV};

/// Options of `bgbg launch`.
#[derive(Debug, Clone, clap::Args)]
pub struct LaunchArgs {
    /// Scenario file (TOML).
    #[arg(long, default_value = "scenarios/square.toml")]
    pub scenario: PathBuf,
    /// Seed of the simulated initial poses and camera noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run the simulation this many times faster than real time (default:
    /// 10, or 1 with `--camera synthetic`: rendering and detecting frames
    /// take real time, docs/perception.md; always 1 with `--arm-backend
    /// ros2`: real arms move in real time).
    #[arg(long)]
    pub speed: Option<f64>,
    /// Give up after this many seconds (wall clock).
    #[arg(long, default_value_t = 300.0)]
    pub timeout: f64,
    /// Run directory for logs, pid files and result.json.
    #[arg(long, default_value = "runs/cell")]
    pub run_dir: PathBuf,
    /// Restart a process that dies (off by default: fault tests rely on a
    /// dead arm staying dead).
    #[arg(long)]
    pub restart: bool,
    /// Key prefix of the cell.
    #[arg(long, default_value = bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Hub endpoint the launcher listens on and every process connects to.
    #[arg(long, default_value = bus::DEFAULT_HUB)]
    pub hub: String,
    /// Keep running after the assembly completed, until the timeout or a
    /// signal (to inspect or disturb a finished cell).
    #[arg(long)]
    pub linger: bool,
    /// How the bridges drive the arms: `sim` (simulated arms), or `ros2`
    /// (every arm needs `[arm.mount]`): each bridge on its `ros2` backend,
    /// speaking rmw_zenoh to a ros2_kortex stand-in with mock hardware
    /// started per arm as ros2_kortex's stock launch runs (one ROS domain per
    /// arm, numbered from 0, root namespace, no joint prefix; its own
    /// loopback port; the mock joints starting at the arm's home). The
    /// stand-in is an independent Python implementation (eclipse-zenoh and
    /// rosbags; `--python`; docs/kinova.md).
    #[arg(long, value_enum, default_value = "sim")]
    pub arm_backend: ArmBackendChoice,
    /// `--arm-backend ros2`: the Python that runs the ros2_kortex stand-ins,
    /// with the packages `eclipse-zenoh` and `rosbags` (default:
    /// `$BGBG_PYTHON`, else `python3`).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// What the cell's cameras publish: `detections` (simulated tag poses
    /// with noise) or `synthetic` (sim-world renders grey frames and
    /// tag-filter detects the tags in them; docs/perception.md).
    #[arg(long, value_enum, default_value = "detections")]
    pub camera: sim::world::CameraMode,
    /// Synthetic frames per second of simulated time, per camera (`--camera
    /// synthetic`; default: 5, or 12 shared among the cameras when there are
    /// more than two).
    #[arg(long)]
    pub frame_hz: Option<f64>,
    /// The simulated gripper takes a part whose yaw differs from the hand's
    /// by up to this many degrees (default: 5 with `--camera synthetic`, as
    /// a parallel gripper's fingers turn a beam into line; else the
    /// scenario's `sim.grasp_yaw_tolerance_deg`, 0 by default: the paper's
    /// contact test). From pixels a part's yaw is known to a few tenths of
    /// a degree, and the paper's test allows 0.57° (docs/perception.md).
    #[arg(long)]
    pub grasp_yaw_tolerance_deg: Option<f64>,
    /// Draw the hands into synthetic frames, hiding the tags under them.
    #[arg(long)]
    pub occlude_hands: bool,
    /// Record the cell's bus to this MCAP file (`bgbg record`, started
    /// before the cell and finished after it; `docs/recording.md`).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Simulation only: sim-world runs on this scenario, the world as it
    /// really is (where the cameras and the arm bases truly are), while
    /// every other process runs on `--scenario`, what the cell believes.
    /// For testing calibration against a known truth (docs/calibration.md).
    #[arg(long)]
    pub sim_scenario: Option<PathBuf>,
    /// A cell for calibration (`bgbg calibrate`): sim-world and the arms'
    /// bridges only, no agents (nothing moves the arms but joint targets),
    /// no tag-filter or world-state; needs `--camera synthetic`. It runs
    /// until the timeout or a signal, and exits 0 unless a process died.
    #[arg(long, visible_alias = "no-agents")]
    pub calibration: bool,
}

/// `bgbg launch --arm-backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ArmBackendChoice {
    /// Simulated arms.
    Sim,
    /// ros2_kortex stand-ins over rmw_zenoh.
    Ros2,
}

/// Final placement error over the components (`result.json`), from the
/// perceived poses: what a real cell measures too.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlacementError {
    /// Mean horizontal distance from the goal, mm.
    pub mean_mm: f64,
    /// Largest horizontal distance from the goal, mm.
    pub max_mm: f64,
    /// Largest yaw error, degrees (wrapped into ±180).
    pub max_yaw_deg: f64,
}

impl PlacementError {
    /// The error of every component in `snapshot`; `None` when it has none.
    #[must_use]
    pub fn of(snapshot: &WorldSnapshot) -> Option<Self> {
        let mut errs = Vec::with_capacity(snapshot.components.len());
        for c in &snapshot.components {
            let (Ok(pose), Ok(goal)) = (c.pose.to_isometry("pose"), c.goal.to_isometry("goal"))
            else {
                continue;
            };
            let d = pose.translation.vector - goal.translation.vector;
            let yaw = world_state::yaw_of(&pose) - world_state::yaw_of(&goal);
            let yaw = (yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            errs.push((d.xy().norm() * 1000.0, yaw.abs().to_degrees()));
        }
        if errs.is_empty() {
            return None;
        }
        #[allow(clippy::cast_precision_loss)]
        let n = errs.len() as f64;
        Some(Self {
            mean_mm: errs.iter().map(|e| e.0).sum::<f64>() / n,
            max_mm: errs.iter().map(|e| e.0).fold(0.0, f64::max),
            max_yaw_deg: errs.iter().map(|e| e.1).fold(0.0, f64::max),
        })
    }
}

/// `result.json`.
#[derive(Debug, Clone, Serialize)]
pub struct LaunchResult {
    /// Every component placed and none held, as world-state reported.
    pub assembled: bool,
    /// Wall-clock seconds from start to the end of the run.
    pub elapsed_s: f64,
    /// Last normalised loss world-state reported.
    pub final_normalised_loss: Option<f64>,
    /// Components placed at the end.
    pub placed: Option<u32>,
    /// Components in the cell.
    pub components: usize,
    /// Components each arm released at their goal (from world-state's status).
    pub placed_by_arm: serde_json::Value,
    /// Times a gripper closed on a part another hand held (the simulated
    /// table's count; 0 when the arms keep to the one-holder rule). `null`
    /// when the simulator did not answer.
    pub contested_grasps: Option<u64>,
    /// How far the components ended from their goals, as the cell's
    /// perception saw them in world-state's last snapshot; `null` without
    /// a snapshot.
    pub placement: Option<PlacementError>,
    /// Processes that exited during the run, with their exit status.
    pub died: Vec<DeadProcess>,
    /// Why the run ended: `assembled`, `timeout`, `signal`.
    pub ended_by: String,
}

/// A process that exited.
#[derive(Debug, Clone, Serialize)]
pub struct DeadProcess {
    /// Process name, e.g. `agent-arm-left`.
    pub name: String,
    /// Exit status as text.
    pub status: String,
    /// Seconds after start.
    pub at_s: f64,
}

impl LaunchArgs {
    /// `--speed`, or its default for the camera mode.
    #[must_use]
    pub fn speed(&self) -> f64 {
        self.speed.unwrap_or(match (self.camera, self.arm_backend) {
            // Real (or mock) arms move in real time.
            (_, ArmBackendChoice::Ros2) | (sim::world::CameraMode::Synthetic, _) => 1.0,
            (sim::world::CameraMode::Detections, ArmBackendChoice::Sim) => 10.0,
        })
    }

    /// `--frame-hz`, or its default for `cameras` cameras: each camera's
    /// frames are rendered by sim-world and detected by tag-filter, both on
    /// the cell's cores.
    #[must_use]
    pub fn frame_hz(&self, cameras: usize) -> f64 {
        #[allow(clippy::cast_precision_loss)]
        let shared = 12.0 / cameras.max(1) as f64;
        self.frame_hz.unwrap_or(shared.min(5.0))
    }
}

/// The simulated gripper's yaw tolerance in a cell perceiving from pixels,
/// degrees (`--grasp-yaw-tolerance-deg`).
pub const SYNTHETIC_GRASP_YAW_DEG: f64 = 5.0;

/// Process name of `--record`'s recorder.
const RECORDER: &str = "record";

struct Spec {
    name: String,
    program: PathBuf,
    args: Vec<String>,
}

fn binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating bgbg")?;
    let dir = exe.parent().context("bgbg has no directory")?;
    for candidate in [dir.join(name), dir.join("..").join(name)] {
        if candidate.exists() {
            return Ok(candidate);
        }
    }
    bail!(
        "cannot find the `{name}` program next to {}: build the workspace first (`cargo build --workspace`)",
        exe.display()
    )
}

/// The ros2_kortex stand-in (`tests/standins/ros2_kortex_standin.py`, an
/// independent Python implementation of ROS 2 over zenoh), built into
/// `bgbg` so a launch needs no source tree.
const ROS2_STANDIN: &str = include_str!("../../../tests/standins/ros2_kortex_standin.py");

/// The Python that runs the stand-in and the script written into the run
/// directory; a clear error when that Python lacks its packages.
fn ros2_standin(args: &LaunchArgs) -> Result<(PathBuf, PathBuf)> {
    let python = args
        .python
        .clone()
        .or_else(|| std::env::var_os("BGBG_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let ok = std::process::Command::new(&python)
        .args(["-c", "import zenoh, rosbags"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        bail!(
            "--arm-backend ros2 runs its ros2_kortex stand-ins in Python with eclipse-zenoh and \
             rosbags, which `{}` lacks: `python3 -m venv .venv && .venv/bin/pip install \
             eclipse-zenoh==1.10.2 rosbags==0.11.9`, then `--python .venv/bin/python` (or set \
             BGBG_PYTHON)",
            python.display()
        );
    }
    std::fs::create_dir_all(&args.run_dir)
        .with_context(|| format!("creating {}", args.run_dir.display()))?;
    let script = args.run_dir.join("ros2_kortex_standin.py");
    std::fs::write(&script, ROS2_STANDIN)
        .with_context(|| format!("writing {}", script.display()))?;
    Ok((python, script))
}

/// Where an operator homes a mounted arm before the cell starts: the joints
/// that put its hand at its `home` (what the bridge expects), as the
/// stand-in's `--initial-joints`.
fn ros2_home_joints(arm: &world_state::ArmSpec) -> Result<String> {
    let mount = arm
        .mount
        .as_ref()
        .with_context(|| format!("arm `{}` has no [arm.mount]", arm.name))?;
    let gen3 = kinova_bridge::service::gen3_for(arm, mount)?;
    Ok(gen3
        .joints()
        .q
        .iter()
        .map(|q| format!("{q:.6}"))
        .collect::<Vec<_>>()
        .join(","))
}

fn specs(args: &LaunchArgs, scenario: &Scenario) -> Result<Vec<Spec>> {
    let scenario_path = args.scenario.display().to_string();
    // The simulated world's truth, when it is not what the cell believes.
    let truth_path = args
        .sim_scenario
        .as_ref()
        .map_or_else(|| scenario_path.clone(), |p| p.display().to_string());
    let on = |path: &str, extra: &[&str]| {
        let mut v: Vec<String> = vec![
            "--scenario".into(),
            path.to_owned(),
            "--prefix".into(),
            args.prefix.clone(),
            "--hub".into(),
            args.hub.clone(),
            "--speed".into(),
            args.speed().to_string(),
            "--exit-with-launcher".into(),
        ];
        v.extend(extra.iter().map(|s| (*s).to_owned()));
        v
    };
    let common = |extra: &[&str]| on(&scenario_path, extra);
    let seed = args.seed.to_string();
    let frame_hz = args.frame_hz(scenario.perception.cameras.len()).to_string();
    let mut world = vec!["--seed", &seed];
    if args.camera == sim::world::CameraMode::Synthetic {
        world.extend(["--camera", "synthetic", "--frame-hz", &frame_hz]);
        if args.occlude_hands {
            world.push("--occlude-hands");
        }
    }
    let tolerance = args
        .grasp_yaw_tolerance_deg
        .or((args.camera == sim::world::CameraMode::Synthetic).then_some(SYNTHETIC_GRASP_YAW_DEG))
        .map(|d| d.to_string());
    if let Some(deg) = &tolerance {
        world.extend(["--grasp-yaw-tolerance-deg", deg]);
    }
    let mut out = Vec::new();
    if let Some(file) = &args.record {
        // First, so that it subscribes before anyone publishes.
        out.push(Spec {
            name: RECORDER.into(),
            program: std::env::current_exe().context("locating bgbg")?,
            args: vec![
                "record".into(),
                "--out".into(),
                file.display().to_string(),
                "--prefix".into(),
                args.prefix.clone(),
                "--hub".into(),
                args.hub.clone(),
                "--scenario".into(),
                scenario_path.clone(),
                "--seed".into(),
                seed.clone(),
                "--speed".into(),
                args.speed().to_string(),
            ],
        });
    }
    out.extend([Spec {
        name: "sim-world".into(),
        program: binary("sim-world")?,
        args: on(&truth_path, &world),
    }]);
    if !args.calibration {
        out.extend(perception_specs(args, &common)?);
    }
    for arm in &scenario.arms {
        let bridge = match args.arm_backend {
            ArmBackendChoice::Sim => common(&["--arm", &arm.name, "--backend", "sim"]),
            ArmBackendChoice::Ros2 => ros2_bridge(args, arm, &common, &mut out)?,
        };
        out.push(Spec {
            name: format!("kinova-bridge-{}", arm.name),
            program: binary("kinova-bridge")?,
            args: bridge,
        });
        if !args.calibration {
            out.push(Spec {
                name: format!("agent-arm-{}", arm.name),
                program: binary("agent-arm")?,
                args: common(&["--arm", &arm.name]),
            });
        }
    }
    Ok(out)
}

/// tag-filter and world-state.
fn perception_specs(
    args: &LaunchArgs,
    common: &dyn Fn(&[&str]) -> Vec<String>,
) -> Result<Vec<Spec>> {
    Ok(vec![
        Spec {
            name: "tag-filter".into(),
            program: binary("tag-filter")?,
            // Tags of the default size are about 20 pixels wide in the
            // synthetic 1280×720 frames: too few cells for decimation. It
            // tracks the tags it knows, reading whole frames now and then
            // (docs/perception.md): the cell's cameras share two cores.
            args: common(if args.camera == sim::world::CameraMode::Synthetic {
                &["--decimate", "1", "--track"]
            } else {
                &[]
            }),
        },
        Spec {
            name: "world-state".into(),
            program: binary("world-state")?,
            args: common(&[]),
        },
    ])
}

/// The ros2_kortex stand-in of `arm` (pushed onto `out`) and the
/// arguments of its bridge.
fn ros2_bridge(
    args: &LaunchArgs,
    arm: &world_state::ArmSpec,
    common: &dyn Fn(&[&str]) -> Vec<String>,
    out: &mut Vec<Spec>,
) -> Result<Vec<String>> {
    if (args.speed() - 1.0).abs() > 1e-9 {
        bail!(
            "--arm-backend ros2 drives arms that move in real time: run it at \
             --speed 1 (its default), not {}",
            args.speed()
        );
    }
    if arm.mount.is_none() {
        bail!(
            "--arm-backend ros2: arm `{}` has no [arm.mount] in {}",
            arm.name,
            args.scenario.display()
        );
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("a free port for a ros2_kortex stand-in")?
        .port();
    let router = format!("tcp/127.0.0.1:{port}");
    let (python, script) = ros2_standin(args)?;
    let home = ros2_home_joints(arm)?;
    let domain = arm.id.0.to_string();
    out.push(Spec {
        name: format!("ros2-kortex-standin-{}", arm.name),
        program: python,
        args: vec![
            "-u".into(),
            script.display().to_string(),
            "--listen".into(),
            router.clone(),
            "--domain".into(),
            domain.clone(),
            // One argument: a value starting with '-' would
            // read as an option.
            format!("--initial-joints={home}"),
            "--control".into(),
            format!("{}/standin/{}", args.prefix, arm.name),
            // What it saw (trajectories accepted and refused),
            // written when the cell ends.
            "--report".into(),
            args.run_dir
                .join(format!("ros2-kortex-standin-{}.json", arm.name))
                .display()
                .to_string(),
        ],
    });
    Ok(common(&[
        "--arm",
        &arm.name,
        "--backend",
        "ros2",
        "--ros-router",
        &router,
        "--ros-domain",
        &domain,
    ]))
}

fn spawn(spec: &Spec, run_dir: &Path) -> Result<Child> {
    let log_path = run_dir.join("logs").join(format!("{}.log", spec.name));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let err = log.try_clone().context("log handle")?;
    let child = Command::new(&spec.program)
        .args(&spec.args)
        .stdin(Stdio::null())
        .stdout(Stdio::from(log))
        .stderr(Stdio::from(err))
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", spec.program.display()))?;
    if let Some(pid) = child.id() {
        std::fs::write(
            run_dir.join("pids").join(format!("{}.pid", spec.name)),
            format!("{pid}\n"),
        )
        .context("writing pid file")?;
    }
    Ok(child)
}

/// Wait until `--record`'s recorder is subscribed (its status says
/// [`crate::recording::RECORDING_FIELD`]), at most 10 s.
async fn wait_for_recorder(
    node: &Node,
    keys: &Keys,
    child: &mut Child,
    run_dir: &Path,
) -> Result<()> {
    let pid = child.id().context("the recorder has no pid")?;
    let status_key = keys.status(Role::Tool, &format!("record-{pid}"));
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            bail!(
                "the recorder exited ({status}) before the cell started: see {}",
                run_dir
                    .join("logs")
                    .join(format!("{RECORDER}.log"))
                    .display()
            );
        }
        let statuses = super::statuses(node.session(), keys, Duration::from_millis(200))
            .await
            .unwrap_or_default();
        let subscribed = statuses.iter().any(|(key, text)| {
            key == &status_key
                && serde_json::from_str::<serde_json::Value>(text)
                    .is_ok_and(|v| v.get(crate::recording::RECORDING_FIELD).is_some())
        });
        if subscribed {
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    bail!("the recorder did not join the bus within 10 s")
}

fn terminate(children: &mut BTreeMap<String, Child>) {
    for child in children.values_mut() {
        if let Some(pid) = child.id() {
            // SIGTERM first: each process exits cleanly on its own.
            let _ = std::process::Command::new("kill")
                .arg("-TERM")
                .arg(pid.to_string())
                .status();
        }
    }
}

/// Run a cell to completion.
///
/// # Errors
/// Bad scenario, missing programs, or a bus failure at start.
#[allow(clippy::too_many_lines)]
pub async fn launch(args: &LaunchArgs) -> Result<std::process::ExitCode> {
    let scenario = Scenario::load(&args.scenario)?;
    check_calibration_options(args, &scenario)?;
    // Fail fast on a scenario the simulation cannot start.
    let starts = sim::sample_initial_poses(&scenario, args.seed).context("initial poses")?;
    if args.camera == sim::world::CameraMode::Synthetic {
        // Say before the run what the arms would only say at its end.
        let unseen = tag_filter::camera::unseen_components(&scenario, &starts)
            .context("the scenario's cameras")?;
        if !unseen.is_empty() {
            let names: Vec<&str> = unseen
                .iter()
                .filter_map(|&i| scenario.components.get(i).map(|c| c.name.as_str()))
                .collect();
            out!(
                "warning: at seed {} {} where no camera sees {}: {}; the arms hold until \
                 perception has seen every part (docs/perception.md)",
                args.seed,
                if names.len() == 1 {
                    "a part starts"
                } else {
                    "parts start"
                },
                if names.len() == 1 { "it" } else { "them" },
                names.join(", ")
            );
        }
    }
    for sub in ["logs", "pids"] {
        std::fs::create_dir_all(args.run_dir.join(sub))
            .with_context(|| format!("creating {}", args.run_dir.join(sub).display()))?;
    }
    let keys = Keys::new(&args.prefix)?;
    let node = Node::open(
        &BusConfig::hub(&args.hub),
        keys.clone(),
        Role::Launch,
        "main",
    )
    .await
    .with_context(|| format!("listening on {}", args.hub))?;
    let progress = node
        .subscriber::<Progress>(keys.world_progress(), Queue::Latest(1))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let snapshots = node
        .subscriber::<WorldSnapshot>(keys.world_snapshot(), Queue::Latest(1))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let mut last_snapshot: Option<WorldSnapshot> = None;
    let specs = specs(args, &scenario)?;
    let mut children = BTreeMap::new();
    for spec in &specs {
        let mut child = spawn(spec, &args.run_dir)?;
        if spec.name == RECORDER {
            wait_for_recorder(&node, &keys, &mut child, &args.run_dir).await?;
        }
        children.insert(spec.name.clone(), child);
    }
    tracing::info!(processes = children.len(), hub = %args.hub, "cell started");
    eprintln!(
        "bgbg: cell `{}` started: {} processes, hub {}, run dir {}",
        args.prefix,
        children.len(),
        args.hub,
        args.run_dir.display()
    );

    let started = Instant::now();
    let mut died = Vec::new();
    let mut last: Option<Progress> = None;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    let mut poll = tokio::time::interval(Duration::from_millis(50));
    let ended_by = loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break "signal",
            _ = sigterm.recv() => break "signal",
            _ = poll.tick() => {}
        }
        if let Some(p) = progress.try_recv() {
            last = Some(p);
        }
        if let Some(s) = snapshots.try_recv() {
            last_snapshot = Some(s);
        }
        if last.as_ref().is_some_and(|p| p.assembled) && !args.linger {
            break "assembled";
        }
        if started.elapsed().as_secs_f64() > args.timeout {
            break "timeout";
        }
        let mut restart = Vec::new();
        for (name, child) in &mut children {
            if let Ok(Some(status)) = child.try_wait() {
                let at_s = started.elapsed().as_secs_f64();
                eprintln!("bgbg: process {name} exited ({status}) after {at_s:.1} s");
                died.push(DeadProcess {
                    name: name.clone(),
                    status: status.to_string(),
                    at_s,
                });
                restart.push(name.clone());
            }
        }
        for name in restart {
            children.remove(&name);
            // A restarted recorder would start its file over.
            if args.restart && name != RECORDER {
                if let Some(spec) = specs.iter().find(|s| s.name == name) {
                    eprintln!("bgbg: restarting {name}");
                    children.insert(name.clone(), spawn(spec, &args.run_dir)?);
                }
            }
        }
    };

    // Every process's last word, for a look at how the run ended.
    let statuses: serde_json::Map<String, serde_json::Value> =
        super::statuses(node.session(), &keys, Duration::from_millis(500))
            .await
            .unwrap_or_default()
            .into_iter()
            .map(|(key, text)| {
                let value = serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text));
                (key, value)
            })
            .collect();
    let world = statuses.get(&keys.status(Role::WorldState, "main"));
    let table = statuses.get(&keys.status(Role::Sim, "table"));
    let result = LaunchResult {
        assembled: ended_by == "assembled" || last.as_ref().is_some_and(|p| p.assembled),
        elapsed_s: started.elapsed().as_secs_f64(),
        final_normalised_loss: last.as_ref().map(|p| p.normalised_loss),
        placed: last.as_ref().map(|p| p.placed),
        components: scenario.components.len(),
        placed_by_arm: world
            .as_ref()
            .and_then(|w| w.get("placed_by_arm").cloned())
            .unwrap_or(serde_json::Value::Null),
        contested_grasps: table.map(|t| t["counters"]["contested_grasps"].as_u64().unwrap_or(0)),
        placement: last_snapshot.as_ref().and_then(PlacementError::of),
        died,
        ended_by: ended_by.to_owned(),
    };
    // Shut the cell down: SIGTERM, then SIGKILL after 2 s; no orphans. The
    // recorder last, so that it keeps the cell's last words, with time to
    // finish its file.
    let mut recorder: BTreeMap<String, Child> = children
        .remove(RECORDER)
        .map(|c| (RECORDER.to_owned(), c))
        .into_iter()
        .collect();
    for (group, grace) in [(&mut children, 2), (&mut recorder, 10)] {
        terminate(group);
        let deadline = Instant::now() + Duration::from_secs(grace);
        for child in group.values_mut() {
            let left = deadline.saturating_duration_since(Instant::now());
            if tokio::time::timeout(left, child.wait()).await.is_err() {
                let _ = child.kill().await;
            }
        }
    }
    let text = serde_json::to_string_pretty(&result)? + "\n";
    std::fs::write(args.run_dir.join("result.json"), &text).context("writing result.json")?;
    if let Some(snapshot) = &last_snapshot {
        // Table I's rows for `bgbg report`, from the perceived poses.
        let rows: Vec<PlacementRow> = snapshot
            .components
            .iter()
            .filter_map(|c| {
                let spec = scenario.components.get(usize::from(c.id))?;
                let pose = c.pose.to_isometry("pose").ok()?;
                let goal = c.goal.to_isometry("goal").ok()?;
                Some(PlacementRow::new(
                    &args.seed.to_string(),
                    &spec.name,
                    &pose,
                    &goal,
                    scenario.planner.goal_threshold,
                ))
            })
            .collect();
        write_rows(&args.run_dir.join(PLACEMENT_CSV), &rows)?;
    }
    let text = serde_json::to_string_pretty(&statuses)? + "\n";
    std::fs::write(args.run_dir.join("status.json"), &text).context("writing status.json")?;
    if let Some(p) = &result.placement {
        out!(
            "placement error (perceived): mean {:.1} mm, max {:.1} mm, max yaw {:.2} deg",
            p.mean_mm,
            p.max_mm,
            p.max_yaw_deg
        );
    }
    if args.calibration {
        out!(
            "calibration cell ended ({}) after {:.1} s",
            result.ended_by,
            result.elapsed_s
        );
    } else {
        out!(
            "{} after {:.1} s: placed {}/{}, normalised loss {}",
            if result.assembled {
                "assembled"
            } else {
                "not assembled"
            },
            result.elapsed_s,
            result.placed.map_or("?".into(), |p| p.to_string()),
            result.components,
            result
                .final_normalised_loss
                .map_or("?".into(), |l| format!("{l:.4}")),
        );
    }
    for d in &result.died {
        out!("died: {} ({}) at {:.1} s", d.name, d.status, d.at_s);
    }
    if !result.assembled && !args.calibration {
        // An arm that ended holding says why (its status `hold_reason`).
        for arm in &scenario.arms {
            let status = statuses.get(&keys.status(Role::Arm, &arm.name));
            if let Some(why) = status
                .and_then(|s| s.get("hold_reason"))
                .and_then(serde_json::Value::as_str)
            {
                out!("arm {} holding: {why}", arm.name);
            }
        }
    }
    // A calibration cell assembles nothing: it ends well unless a process
    // died.
    let ok = if args.calibration {
        result.died.is_empty()
    } else {
        result.assembled
    };
    Ok(if ok {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::FAILURE
    })
}

/// `--sim-scenario` must be the same cell (its arms and cameras by name),
/// only placed differently; `--calibration` needs frames.
///
/// # Errors
/// A truth that does not load or is another cell; `--calibration` without
/// `--camera synthetic`.
fn check_calibration_options(args: &LaunchArgs, scenario: &Scenario) -> Result<()> {
    if args.calibration && args.camera != sim::world::CameraMode::Synthetic {
        bail!(
            "--calibration runs a cell for `bgbg calibrate`, which reads camera frames: add              --camera synthetic"
        );
    }
    if let Some(path) = &args.sim_scenario {
        let truth =
            Scenario::load(path).with_context(|| format!("--sim-scenario {}", path.display()))?;
        let names = |s: &Scenario| {
            (
                s.arms.iter().map(|a| a.name.clone()).collect::<Vec<_>>(),
                s.perception
                    .cameras
                    .iter()
                    .map(|c| c.name.clone())
                    .collect::<Vec<_>>(),
            )
        };
        if names(&truth) != names(scenario) {
            bail!(
                "--sim-scenario {} is another cell: its arms and cameras {:?} are not --scenario's                  {:?} (the truth may place them differently, not change them)",
                path.display(),
                names(&truth),
                names(scenario)
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{SnapshotComponent, WirePose};
    use world_state::table_pose;

    fn component(id: u16, x: f64, yaw_deg: f64, goal_yaw_deg: f64) -> SnapshotComponent {
        SnapshotComponent {
            id,
            pose: WirePose::from_isometry(&table_pose(x, 0.0, 0.021, yaw_deg.to_radians())),
            goal: WirePose::from_isometry(&table_pose(0.0, 0.0, 0.021, goal_yaw_deg.to_radians())),
            goal_loss: 0.0,
            placed: true,
            held_by: None,
            stale: false,
        }
    }

    /// The launcher's arguments as `bgbg launch ARGS` would parse them.
    fn parsed(args: &[&str]) -> LaunchArgs {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            launch: LaunchArgs,
        }
        <Cli as clap::Parser>::parse_from(std::iter::once("launch").chain(args.iter().copied()))
            .launch
    }

    fn args_of<'a>(specs: &'a [Spec], name: &str) -> &'a [String] {
        &specs
            .iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no {name}"))
            .args
    }

    fn after<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .map(String::as_str)
    }

    #[test]
    fn a_cell_from_pixels_runs_in_real_time_tracks_and_grips_as_a_parallel_gripper() {
        let square = Scenario::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/square.toml"
        )))
        .expect("square");
        let Ok(pixels) = specs(&parsed(&["--camera", "synthetic"]), &square) else {
            // The cell's programs are built beside the tests by `cargo test
            // --workspace`; alone, `binary` cannot find them.
            eprintln!("skipped: the cell's programs are not built");
            return;
        };
        let world = args_of(&pixels, "sim-world");
        assert_eq!(after(world, "--speed"), Some("1"));
        // Six cameras of the default rig share 12 frames a second.
        assert_eq!(after(world, "--frame-hz"), Some("2"));
        assert_eq!(after(world, "--grasp-yaw-tolerance-deg"), Some("5"));
        let filter = args_of(&pixels, "tag-filter");
        assert!(filter.iter().any(|a| a == "--track"), "{filter:?}");
        assert_eq!(after(filter, "--decimate"), Some("1"));
        // Simulated detections: as before, and the scenario's gripper.
        let detections = specs(&parsed(&[]), &square).expect("specs");
        let world = args_of(&detections, "sim-world");
        assert_eq!(after(world, "--speed"), Some("10"));
        assert_eq!(after(world, "--grasp-yaw-tolerance-deg"), None);
        assert!(!args_of(&detections, "tag-filter")
            .iter()
            .any(|a| a == "--track"));
        // What the user says wins.
        let strict = specs(
            &parsed(&[
                "--camera",
                "synthetic",
                "--speed",
                "2",
                "--frame-hz",
                "3",
                "--grasp-yaw-tolerance-deg",
                "0",
            ]),
            &square,
        )
        .expect("specs");
        let world = args_of(&strict, "sim-world");
        assert_eq!(after(world, "--speed"), Some("2"));
        assert_eq!(after(world, "--frame-hz"), Some("3"));
        assert_eq!(after(world, "--grasp-yaw-tolerance-deg"), Some("0"));
    }

    #[test]
    fn a_calibration_cell_runs_the_truth_in_sim_world_and_no_agents() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/data/");
        let truth = format!("{dir}calibration-truth.toml");
        let scenario = Scenario::load(Path::new(&truth)).expect("fixture");
        let args = parsed(&[
            "--scenario",
            "believed.toml",
            "--sim-scenario",
            &truth,
            "--calibration",
            "--camera",
            "synthetic",
        ]);
        check_calibration_options(&args, &scenario).expect("the same cell");
        let Ok(cell) = specs(&args, &scenario) else {
            eprintln!("skipped: the cell's programs are not built");
            return;
        };
        let names: Vec<&str> = cell.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            ["sim-world", "kinova-bridge-left", "kinova-bridge-right"]
        );
        assert_eq!(
            after(args_of(&cell, "sim-world"), "--scenario"),
            Some(truth.as_str())
        );
        assert_eq!(
            after(args_of(&cell, "kinova-bridge-left"), "--scenario"),
            Some("believed.toml")
        );
        // Frames are needed; another cell is refused.
        let detections = parsed(&["--calibration"]);
        assert!(check_calibration_options(&detections, &scenario).is_err());
        let other = parsed(&["--sim-scenario", &format!("{dir}square-in-view.toml")]);
        let err = check_calibration_options(&other, &scenario).expect_err("another cell");
        assert!(err.to_string().contains("is another cell"), "{err}");
    }

    #[test]
    fn placement_error_is_horizontal_distance_and_wrapped_yaw() {
        let snapshot = WorldSnapshot {
            seq: 1,
            stamp_us: 0,
            components: vec![
                component(0, 0.004, 179.0, -179.0),
                component(1, -0.002, 0.5, 0.0),
            ],
        };
        let e = PlacementError::of(&snapshot).expect("two components");
        assert!((e.mean_mm - 3.0).abs() < 1e-9, "{e:?}");
        assert!((e.max_mm - 4.0).abs() < 1e-9, "{e:?}");
        // 179° against −179° is 2° off, not 358°.
        assert!((e.max_yaw_deg - 2.0).abs() < 1e-9, "{e:?}");
        let empty = WorldSnapshot {
            components: Vec::new(),
            ..snapshot
        };
        assert_eq!(PlacementError::of(&empty), None);
    }
}
