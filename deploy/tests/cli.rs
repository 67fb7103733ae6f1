//! The `bgbg` program as a user runs it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bgbg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bgbg"))
        .args(args)
        .current_dir(workspace_root())
        .output()
        .expect("bgbg runs")
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn run_writes_the_trajectory_and_the_loss_plot() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8 path");
    let o = bgbg(&[
        "run",
        "--scenario",
        "scenarios/handover.toml",
        "--seed",
        "4",
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("assembled     yes (placed 2/2)"),
        "{stdout}"
    );
    assert!(stdout.contains("farthest      "), "{stdout}");
    let csv = std::fs::read_to_string(dir.path().join("trajectory.csv")).expect("csv");
    let mut lines = csv.lines();
    let header = lines.next().expect("header");
    assert!(
        header.starts_with("step,total_loss,normalised_loss,placed,left_subgoal,left_phase"),
        "{header}"
    );
    assert!(lines.count() > 10);
    let png = std::fs::read(dir.path().join("loss.png")).expect("png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn a_broken_scenario_is_a_clear_error_naming_the_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.toml");
    let square =
        std::fs::read_to_string(workspace_root().join("scenarios/square.toml")).expect("square");
    std::fs::write(
        &bad,
        square.replacen(
            "size = [0.66, 0.042, 0.042]",
            "size = [0.66, -0.042, 0.042]",
            1,
        ),
    )
    .expect("write");
    let o = bgbg(&[
        "run",
        "--scenario",
        bad.to_str().expect("utf-8"),
        "--out",
        dir.path().to_str().expect("utf-8"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(err.contains("component[0].size"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    std::fs::write(
        &bad,
        "[scenario]\nname = \"x\"\nsteps = 10\n[[component]]\nname = 3\n",
    )
    .expect("write");
    let o = bgbg(&["run", "--scenario", bad.to_str().expect("utf-8")]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o.stderr).contains("name"), "{}", text(&o.stderr));

    let o = bgbg(&["run", "--scenario", "/nonexistent/file.toml"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("cannot read scenario"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn invalid_arguments_are_rejected() {
    let o = bgbg(&["run", "--seed", "minus-one"]);
    assert_eq!(o.status.code(), Some(2));
    let o = bgbg(&["bench", "convergence", "--runs", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let o = bgbg(&["fly"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn bench_convergence_writes_the_summary_and_ends_with_the_assembled_count() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8 path");
    let o = bgbg(&[
        "bench",
        "convergence",
        "--scenario",
        "scenarios/square.toml",
        "--runs",
        "3",
        "--seed",
        "10",
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    let last = stdout.lines().last().expect("output");
    assert!(
        last.starts_with("assembled ") && last.ends_with("/3"),
        "{last}"
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(summary["runs"], 3);
    assert_eq!(summary["threshold"], 0.05);
    let per_run = summary["per_run"].as_array().expect("per_run");
    assert_eq!(per_run.len(), 3);
    assert_eq!(per_run[0]["seed"], 10);
    assert!(per_run[0]["final_loss"].is_number());
    assert!(per_run[0].get("steps_to_converge").is_some());
    let converged = per_run
        .iter()
        .filter(|r| r["final_loss"].as_f64().is_some_and(|l| l < 0.05))
        .count();
    assert_eq!(summary["converged"], converged);
    let assembled = per_run.iter().filter(|r| r["assembled"] == true).count();
    assert_eq!(summary["assembled"], assembled);
    assert!(last == format!("assembled {assembled}/3"), "{last}");
    // The authors' setting beside the headline: a 180-step budget, and one
    // normaliser for all runs (the largest total loss of any run).
    assert_eq!(summary["budget_steps"], 180);
    let within = per_run
        .iter()
        .filter(|r| r["steps_to_assemble"].as_u64().is_some_and(|s| s <= 180))
        .count();
    assert_eq!(summary["within_budget"]["assembled"], within);
    let common = summary["common_normaliser"].as_f64().expect("normaliser");
    assert!(common > 0.0);
    for r in per_run {
        // The common normaliser is at least each run's own maximum.
        assert!(
            r["final_loss_common"].as_f64() <= r["final_loss"].as_f64(),
            "{r}"
        );
    }
    assert_eq!(summary["contested_grasps"], 0);
    assert!(stdout.contains("within 180 steps: assembled "), "{stdout}");
    assert!(dir.path().join("loss_curves.png").exists());
}

#[test]
fn bench_timing_ends_with_the_per_component_median() {
    let o = bgbg(&[
        "bench",
        "timing",
        "--scenario",
        "scenarios/handover.toml",
        "--runs",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    let last = stdout.lines().last().expect("output");
    assert!(last.starts_with("per_component_us median="), "{last}");
    // The figures, not only their labels: what was asked for, and spreads
    // that are positive, finite and ordered.
    let head = figures(&stdout, "runs=");
    let components = world_state::Scenario::load(&workspace_root().join("scenarios/handover.toml"))
        .expect("scenario")
        .components
        .len();
    assert_eq!(head["runs"], 2.0, "{stdout}");
    assert_eq!(head["components"], components as f64, "{stdout}");
    assert!((0.0..=2.0).contains(&head["assembled"]), "{stdout}");
    let spread = |name: &str| {
        let f = figures(&stdout, &format!("{name} "));
        let (median, p90, max) = (f["median"], f["p90"], f["max"]);
        assert!(
            median.is_finite() && median > 0.0 && median <= p90 && p90 <= max,
            "{name}: {f:?}"
        );
        (median, max)
    };
    let (_, ticks_max) = spread("ticks_per_run");
    let (_, tick_ns_max) = spread("per_tick_ns");
    let (_, component_us_max) = spread("per_component_us");
    spread("sim_per_run_ms");
    // A run's planner time is the sum of its ticks: at least its longest
    // tick, at most its tick count times the longest (µs against ns: a
    // wrong unit is off by 1000).
    let run_ns = component_us_max * components as f64 * 1000.0;
    assert!(run_ns >= 0.99 * tick_ns_max, "{stdout}");
    assert!(run_ns <= 1.01 * ticks_max * tick_ns_max, "{stdout}");
}

/// The `key=value` figures of the output line that starts with `start`.
fn figures(stdout: &str, start: &str) -> std::collections::BTreeMap<String, f64> {
    let line = stdout
        .lines()
        .find(|l| l.starts_with(start))
        .unwrap_or_else(|| panic!("no line starting with {start:?} in:\n{stdout}"));
    line.split_whitespace()
        .filter_map(|field| field.split_once('='))
        .map(|(k, v)| {
            let v: f64 = v
                .parse()
                .unwrap_or_else(|_| panic!("{k}={v} is no number in {line:?}"));
            (k.to_owned(), v)
        })
        .collect()
}

#[test]
fn a_closed_stdout_ends_the_program_quietly_instead_of_a_panic() {
    // `bgbg run … | head -0`: the reader is gone before the first line.
    let dir = tempfile::tempdir().expect("tempdir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_bgbg"))
        .args(["run", "--scenario", "scenarios/handover.toml", "--out"])
        .arg(dir.path())
        .current_dir(workspace_root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("bgbg runs");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let err = text(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(0), "{err}");
}

#[test]
fn bench_variants_summarises_every_scenario_of_a_directory() {
    let dir = tempfile::tempdir().expect("tempdir");
    let variants = dir.path().join("variants");
    std::fs::create_dir(&variants).expect("dir");
    for name in ["handover", "square"] {
        std::fs::copy(
            workspace_root().join(format!("scenarios/{name}.toml")),
            variants.join(format!("{name}.toml")),
        )
        .expect("copy");
    }
    std::fs::write(variants.join("notes.txt"), "not a scenario").expect("write");
    let out = dir.path().join("out");
    let o = bgbg(&[
        "bench",
        "variants",
        "--dir",
        variants.to_str().expect("utf-8"),
        "--runs",
        "2",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("handover ") && l.contains(" 2/2 ")),
        "{stdout}"
    );
    let rows: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("variants.json")).expect("variants.json"),
    )
    .expect("json");
    let rows = rows.as_array().expect("rows");
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["variant"], "handover");
    assert_eq!(rows[1]["parts"], 8);
    assert!(out.join("square.json").exists());
    // An empty directory is an error, not an empty table.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).expect("dir");
    let o = bgbg(&["bench", "variants", "--dir", empty.to_str().expect("utf-8")]);
    assert_eq!(o.status.code(), Some(1));
}

/// `bgbg run` leaves the files `bgbg report` reads; the report's Table I is
/// the statistics of the run's final errors, which the run's own
/// `farthest` line bounds.
#[test]
fn report_turns_run_directories_into_table_one_and_figures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut runs = Vec::new();
    for seed in ["1", "2"] {
        let out = dir.path().join(seed);
        let o = bgbg(&[
            "run",
            "--scenario",
            "scenarios/two-arrows.toml",
            "--seed",
            seed,
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
        runs.push(out);
    }
    let placement = std::fs::read_to_string(runs[0].join("placement.csv")).expect("placement");
    let mut lines = placement.lines();
    assert_eq!(
        lines.next(),
        Some("run,component,placed,dx_mm,dy_mm,dyaw_deg")
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    assert_eq!(rows.len(), 4, "one row per part");
    // Every part placed, within ε_g = 1e-4 of its goal: |dx|, |dy| ≤ 10 mm.
    for r in &rows {
        assert_eq!(r[2], "true", "{r:?}");
        for v in &r[3..5] {
            assert!(v.parse::<f64>().expect("number").abs() <= 10.0, "{r:?}");
        }
    }
    let report = dir.path().join("report");
    let o = bgbg(&[
        "report",
        runs[0].to_str().expect("utf-8"),
        runs[1].to_str().expect("utf-8"),
        "--out",
        report.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("8 placed of 8 components in 2 runs"),
        "{stdout}"
    );
    let table: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("table1.json")).expect("json"))
            .expect("json");
    // Recompute X from the two files.
    let mut dx = Vec::new();
    for run in &runs {
        let text = std::fs::read_to_string(run.join("placement.csv")).expect("csv");
        dx.extend(text.lines().skip(1).map(|l| {
            l.split(',')
                .nth(3)
                .expect("dx")
                .parse::<f64>()
                .expect("f64")
        }));
    }
    let mean = dx.iter().sum::<f64>() / 8.0;
    let rmse = (dx.iter().map(|v| v * v).sum::<f64>() / 8.0).sqrt();
    let x = &table["x_mm"];
    assert!(
        (x["mean"].as_f64().expect("mean") - mean).abs() < 1e-9,
        "{x}"
    );
    assert!(
        (x["rmse"].as_f64().expect("rmse") - rmse).abs() < 1e-9,
        "{x}"
    );
    let page = std::fs::read_to_string(report.join("report.md")).expect("page");
    for link in ["errors.png", "loss.png", "timing.png"] {
        assert!(page.contains(link), "{page}");
        let png = std::fs::read(report.join(link)).expect("png");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }
    // No run files: an error naming the directory, exit 1.
    let o = bgbg(&[
        "report",
        report.to_str().expect("utf-8"),
        "--out",
        report.to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("no placement.csv"),
        "{}",
        text(&o.stderr)
    );
}

/// `bgbg replay` refuses bad input before it joins the bus: a speed out of
/// range, a bad key expression, a missing file, a file that is no MCAP.
#[test]
fn replay_rejects_bad_speeds_keys_and_files_with_a_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let not_mcap = dir.path().join("x.mcap");
    std::fs::write(&not_mcap, b"not an mcap file").expect("write");
    let not_mcap = not_mcap.to_str().expect("utf-8");
    for (args, why) in [
        (vec!["replay", not_mcap, "--speed", "1e-300"], "--speed"),
        (vec!["replay", not_mcap, "--speed", "NaN"], "--speed"),
        (vec!["replay", not_mcap, "--keys", "a//b"], "--keys"),
        (vec!["replay", "/nonexistent.mcap"], "reading"),
        (vec!["replay", not_mcap], "no MCAP file"),
    ] {
        let o = bgbg(&args);
        assert!(!o.status.success(), "{args:?}");
        assert!(
            text(&o.stderr).contains(why),
            "{args:?}: {}",
            text(&o.stderr)
        );
    }
}

/// A `bgbg` built without the `view` feature takes `bgbg view`'s arguments
/// and says how to build the viewer instead of a parse error.
#[cfg(not(feature = "view"))]
#[test]
fn view_without_the_feature_says_how_to_build_it() {
    let out = bgbg(&["view", "--from", "x.mcap", "--save", "x.rrd"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("built without the viewer") && err.contains("--features view"),
        "{err}"
    );
}

/// With the feature, a missing recording is an error naming the file, and
/// writes no `.rrd`.
#[cfg(feature = "view")]
#[test]
fn view_of_a_missing_recording_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("dir");
    let rrd = dir.path().join("x.rrd");
    let rrd_arg = rrd.display().to_string();
    let out = bgbg(&["view", "--from", "no-such.mcap", "--save", &rrd_arg]);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("no-such.mcap"),
        "{}",
        text(&out.stderr)
    );
    assert!(!rrd.exists());
}

/// With the feature, `--connect` to where no viewer listens is an error
/// that says so, at once.
#[cfg(feature = "view")]
#[test]
fn view_with_no_viewer_at_the_address_says_so() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port");
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let out = bgbg(&["view", "--connect", &url, "--duration", "1"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("no Rerun viewer listens at"), "{err}");
}
