//! `bgbg view` on a real cell: a live view and the view of its recording,
//! both saved as `.rrd` files and read back with Rerun's own decoder; and,
//! where the machine has Rerun's viewer (Python `rerun-sdk`), Xvfb and a
//! software Vulkan driver, a screenshot of the viewer showing the file.
//!
//! Needs the cell's programs (`cargo build --workspace`) and this feature:
//! `cargo test -p deploy --features view --test view`.
#![cfg(feature = "view")]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use deploy::view::{rrd_summary, RrdSummary, PLACED, SIM_TIME, STAMP, TABLE};

fn bgbg() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_bgbg"))
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn wait(child: &mut Child, what: &str, limit: Duration) -> std::process::Output {
    let deadline = Instant::now() + limit;
    while child.try_wait().expect("wait").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{what} did not finish in {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut out = String::new();
    let mut err = String::new();
    use std::io::Read as _;
    if let Some(mut s) = child.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    if let Some(mut s) = child.stderr.take() {
        let _ = s.read_to_string(&mut err);
    }
    std::process::Output {
        status: child.wait().expect("status"),
        stdout: out.into_bytes(),
        stderr: err.into_bytes(),
    }
}

/// Messages of one type name in a recording (`bgbg inspect --json`), per key.
fn recorded(file: &Path) -> serde_json::Value {
    let out = Command::new(bgbg())
        .args(["inspect", "--json"])
        .arg(file)
        .output()
        .expect("bgbg inspect");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json")
}

fn messages_on(report: &serde_json::Value, topic: &str) -> u64 {
    report["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .find(|c| c["topic"] == topic)
        .and_then(|c| c["messages"].as_u64())
        .unwrap_or(0)
}

/// Every entity of the square's two arms and eight parts is there.
fn has_the_cell(summary: &RrdSummary, what: &str) {
    let scenario =
        world_state::Scenario::load(&repo().join("scenarios/square.toml")).expect("square");
    let mut want = vec!["/world/table".to_owned(), "/plots/loss".to_owned()];
    for c in &scenario.components {
        want.push(format!("/world/components/{}", c.name));
        want.push(format!("/world/goals/{}", c.name));
    }
    for a in &scenario.arms {
        for e in [
            "world/arms/{}/workspace",
            "world/arms/{}/hand",
            "world/arms/{}/hand/gripper",
            "world/arms/{}/target",
            "world/arms/{}/subgoal",
            "arms/{}/subgoal",
            "plots/energy/{}",
        ] {
            want.push(format!("/{}", e.replace("{}", &a.name)));
        }
    }
    for e in &want {
        let rows = summary.entities.get(e);
        assert!(
            rows.is_some_and(|r| r.static_rows + r.temporal_rows > 0),
            "{what}: no rows of {e}: {:?}",
            summary.entities.keys().collect::<Vec<_>>()
        );
    }
    assert!(summary.timelines.contains(SIM_TIME), "{what}: {summary:?}");
    assert!(summary.timelines.contains(STAMP), "{what}: {summary:?}");
}

#[test]
fn a_cell_viewed_live_and_from_its_recording_has_every_entity_and_a_row_per_message() {
    let dir = tempfile::tempdir().expect("dir");
    let port = free_port();
    let hub = format!("tcp/127.0.0.1:{port}");
    let prefix = format!("view-{port}");
    let mcap = dir.path().join("cell.mcap");
    let live = dir.path().join("live.rrd");
    let mut cell = Command::new(bgbg())
        .current_dir(repo())
        .args([
            "launch",
            "--scenario",
            "scenarios/square.toml",
            "--seed",
            "1",
        ])
        .args([
            "--speed",
            "10",
            "--timeout",
            "120",
            "--hub",
            &hub,
            "--prefix",
            &prefix,
        ])
        .arg("--run-dir")
        .arg(dir.path().join("run"))
        .arg("--record")
        .arg(&mcap)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("bgbg launch starts");
    // The live view joins once the launcher's hub listens (a tool gives up
    // after 5 s without one: start it again until it stays).
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut viewer = loop {
        let mut v = Command::new(bgbg())
            .current_dir(repo())
            .args(["view", "--hub", &hub, "--prefix", &prefix])
            .args(["--duration", "150", "--save"])
            .arg(&live)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("bgbg view starts");
        std::thread::sleep(Duration::from_secs(1));
        if v.try_wait().expect("wait").is_none() {
            break v;
        }
        assert!(
            Instant::now() < deadline,
            "bgbg view could not join: {}",
            String::from_utf8_lossy(&wait(&mut v, "view", Duration::from_secs(1)).stderr)
        );
    };
    let cell_out = wait(&mut cell, "the cell", Duration::from_secs(150));
    assert!(
        cell_out.status.success(),
        "the cell failed (are the cell's programs built? cargo build --workspace): {}",
        String::from_utf8_lossy(&cell_out.stderr)
    );
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(viewer.id().to_string())
        .status();
    let view_out = wait(&mut viewer, "the live view", Duration::from_secs(30));
    assert!(
        view_out.status.success(),
        "{}",
        String::from_utf8_lossy(&view_out.stderr)
    );
    let live_summary = rrd_summary(&live).expect("the live .rrd reads back");
    has_the_cell(&live_summary, "live");

    // The recording, viewed: one row of the loss per recorded Progress and
    // one of each arm's energy per recorded sub-goal. From another directory:
    // the recording carries its scenario's text.
    let from = dir.path().join("from.rrd");
    let out = Command::new(bgbg())
        .current_dir(dir.path())
        .args(["view", "--from"])
        .arg(&mcap)
        .arg("--save")
        .arg(&from)
        .output()
        .expect("bgbg view --from");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("0 undecodable, 0 with unknown ids"),
        "{stdout}"
    );
    let summary = rrd_summary(&from).expect("the recording's .rrd reads back");
    has_the_cell(&summary, "from the recording");
    let report = recorded(&mcap);
    assert_eq!(report["metadata"]["speed"], "10", "{}", report["metadata"]);
    let progress = messages_on(&report, &format!("{prefix}/world/progress"));
    assert!(progress > 10, "{progress} progress messages");
    assert_eq!(
        summary.entities["/plots/loss"].temporal_rows as u64, progress,
        "one loss row per Progress"
    );
    for arm in ["left", "right"] {
        let subgoals = messages_on(&report, &format!("{prefix}/arm/{arm}/subgoal"));
        let states = messages_on(&report, &format!("{prefix}/arm/{arm}/state"));
        assert_eq!(
            summary.entities[&format!("/plots/energy/{arm}")].temporal_rows as u64,
            subgoals,
            "{arm}: one energy row per sub-goal"
        );
        // Each hand state logs its pose and its axes: two rows.
        assert_eq!(
            summary.entities[&format!("/world/arms/{arm}/hand")].temporal_rows as u64,
            2 * states,
            "{arm}: hand rows"
        );
    }
    // The live view saw the same cell, within 20 % (its own subscription,
    // joined and left at other times than the recorder's; data-low keys may
    // drop samples under load).
    let live_loss = live_summary.entities["/plots/loss"].temporal_rows as u64;
    assert!(
        live_loss * 10 >= progress * 8 && live_loss * 10 <= progress * 12,
        "live {live_loss} against recorded {progress}"
    );

    // Both read the cell's speed (the live view from world-state's status,
    // the other from the recording's metadata): simulated time spans of the
    // same length, 10 × the wall-clock one.
    let length = |s: &RrdSummary, t: &str| {
        let (lo, hi) = s.spans[t];
        (hi - lo) as f64 * 1e-9
    };
    let (live_sim, sim, wall) = (
        length(&live_summary, SIM_TIME),
        length(&summary, SIM_TIME),
        length(&summary, STAMP),
    );
    assert!(
        (sim / wall - 10.0).abs() < 0.01,
        "{sim} s simulated in {wall} s"
    );
    assert!(
        (live_sim / sim - 1.0).abs() < 0.2,
        "live {live_sim} s of simulated time, recorded {sim} s"
    );

    streamed_to_rerun(&mcap, &summary, dir.path());
    screenshot(&from, dir.path());
}

fn rerun_program() -> Option<PathBuf> {
    std::env::var_os("BGBG_RERUN")
        .map(PathBuf::from)
        .or_else(|| {
            let venv = repo().join("target/ci-venv/bin/rerun");
            venv.exists().then_some(venv)
        })
}

/// `--connect`: the view streamed over gRPC to Rerun's own server (`rerun
/// --save`, which writes what it receives) holds the same rows as the file
/// `--save` wrote. Skipped, saying why, without Rerun.
fn streamed_to_rerun(mcap: &Path, saved: &RrdSummary, dir: &Path) {
    let Some(rerun) = rerun_program() else {
        println!(
            "SKIPPED --connect to Rerun's server: no `rerun` program (bash .ci/run installs \
             rerun-sdk==0.36.3 into target/ci-venv; or set BGBG_RERUN)"
        );
        return;
    };
    let port = free_port();
    let got = dir.join("got.rrd");
    let mut server = Command::new(&rerun)
        .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
        .arg(&got)
        .env("RERUN_ANALYTICS", "0")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rerun starts");
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < deadline,
            "rerun's server did not listen on {port}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = Command::new(bgbg())
        .current_dir(repo())
        .args(["view", "--from"])
        .arg(mcap)
        .args(["--connect", &format!("rerun+http://127.0.0.1:{port}/proxy")])
        .output()
        .expect("bgbg view --connect");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = Command::new("kill")
        .arg("-INT")
        .arg(server.id().to_string())
        .status();
    let server_out = wait(&mut server, "rerun --save", Duration::from_secs(30));
    let streamed = rrd_summary(&got)
        .unwrap_or_else(|e| panic!("{e:#}: {}", String::from_utf8_lossy(&server_out.stderr)));
    assert_eq!(
        &streamed.entities, &saved.entities,
        "streamed against saved"
    );
}

/// Rerun's viewer (the Python package's `rerun` program, of the SDK's
/// version), rendering with Mesa's software Vulkan driver in its headless
/// mode, takes a screenshot of `rrd`; the picture must show the cell: pixels
/// of the table's colour and of the placed parts' colour in the 3D view.
/// Skipped, saying why, where the machine lacks the viewer or the driver.
fn screenshot(rrd: &Path, dir: &Path) {
    let rerun = std::env::var_os("BGBG_RERUN")
        .map(PathBuf::from)
        .or_else(|| {
            let venv = repo().join("target/ci-venv/bin/rerun");
            venv.exists().then_some(venv)
        });
    let Some(rerun) = rerun else {
        println!(
            "SKIPPED the screenshot: no Rerun viewer (bash .ci/run installs rerun-sdk==0.36.3 \
             into target/ci-venv; or set BGBG_RERUN)"
        );
        return;
    };
    let icd = Path::new("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json");
    if !icd.exists() {
        println!(
            "SKIPPED the screenshot: no software Vulkan driver (apt-get install mesa-vulkan-drivers)"
        );
        return;
    }
    let shot = dir.join("view.png");
    let mut viewer = Command::new(&rerun)
        .arg(rrd)
        .args(["--headless", "--window-size", "1280x800", "--screenshot-to"])
        .arg(&shot)
        .args(["--bind", "127.0.0.1", "--port", &free_port().to_string()])
        .env("VK_ICD_FILENAMES", icd)
        .env("WGPU_BACKEND", "vulkan")
        .env("RERUN_ANALYTICS", "0")
        .env("XDG_RUNTIME_DIR", dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rerun starts");
    let out = wait(
        &mut viewer,
        "rerun --screenshot-to",
        Duration::from_secs(120),
    );
    if let Some(keep) = std::env::var_os("BGBG_VIEW_SCREENSHOT") {
        let _ = std::fs::copy(&shot, keep);
    }
    let (table, placed) = cell_pixels(&shot);
    assert!(
        table > 500 && placed > 200,
        "the screenshot does not show the cell ({table} table pixels, {placed} placed-part \
         pixels; {}): {}",
        shot.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Pixels near the table's colour and near a placed part's (lit surfaces
/// shade them: within a factor of the base colour, same hue).
fn cell_pixels(png: &Path) -> (usize, usize) {
    let Ok(img) = image::open(png) else {
        return (0, 0);
    };
    let near = |p: [u8; 3], base: [u8; 4]| {
        let scale = f64::from(p[1]) / f64::from(base[1]).max(1.0);
        (0.5..=1.6).contains(&scale)
            && p.iter()
                .zip(&base[..3])
                .all(|(&c, b)| (f64::from(c) - scale * f64::from(*b)).abs() < 18.0)
    };
    let (mut table, mut placed) = (0, 0);
    for p in img.to_rgb8().pixels() {
        if near(p.0, TABLE) {
            table += 1;
        }
        if near(p.0, PLACED) {
            placed += 1;
        }
    }
    (table, placed)
}
