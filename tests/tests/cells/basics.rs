//! The default cell end to end, cells kept apart by their prefixes, and
//! `bgbg bench bus` across processes.

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use crate::harness::{bgbg, client, free_port, one_cell_at_a_time, runtime, Cell};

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

/// One line of `bgbg bench bus`'s figures, `name k=v k=v ...`: its name and
/// its values by key.
fn bench_line(text: &str, name: &str) -> BTreeMap<String, f64> {
    let line = text
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name))
        .unwrap_or_else(|| panic!("no `{name}` line in:\n{text}"));
    line.split_whitespace()
        .skip(1)
        .map(|field| {
            let (k, v) = field
                .split_once('=')
                .unwrap_or_else(|| panic!("`{field}` in `{line}` is not key=value"));
            let v: f64 = v
                .parse()
                .unwrap_or_else(|e| panic!("`{field}` in `{line}`: {e}"));
            assert!(v.is_finite(), "`{line}`");
            (k.to_owned(), v)
        })
        .collect()
}

/// `bgbg bench bus` (the figures themselves are judged in docs/bus.md):
/// echo processes, then real agents, each answering every one of the
/// samples asked for. Checked here: every figure is there, finite and
/// positive, each spread ordered (median ≤ p90 ≤ p99 ≤ max) and within the
/// 500 ms a round may wait, the header counts what was asked, and the
/// verdict line repeats the figures above it and judges them as it says.
#[test]
fn bench_bus_measures_baseline_and_replanning_across_processes() {
    let _serial = one_cell_at_a_time();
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
    println!("{text}");
    // The header line has no name: its first field is `samples=`.
    let header: BTreeMap<String, f64> = text
        .lines()
        .find(|l| l.starts_with("samples="))
        .map(|l| bench_line(&format!("header {l}"), "header"))
        .unwrap_or_else(|| panic!("no `samples=` line in:\n{text}"));
    assert_eq!(header.get("samples"), Some(&20.0), "{text}");
    let arms = tests::scenario("square").arms.len();
    assert_eq!(header.get("arms"), Some(&(arms as f64)), "{text}");
    assert!(header.get("spacing_us").is_some_and(|s| *s > 0.0), "{text}");
    // Every kept sample answered within its round's 500 ms.
    let round_us = 500_000.0;
    let mut median = BTreeMap::new();
    for (name, limit) in [
        ("one_way_bus_us", round_us / 2.0),
        ("one_way_bus_back_to_back_us", round_us / 2.0),
        ("ping_pong_round_trip_us", round_us),
        ("round_trip_to_target_us", round_us),
        // Stamped by the agent against the snapshot's stamp: the same round,
        // plus at most the clock's rounding.
        ("replanning_latency_us", round_us + 1_000.0),
    ] {
        let f = bench_line(&text, name);
        let at = |k: &str| {
            *f.get(k)
                .unwrap_or_else(|| panic!("`{name}` has no {k}: {f:?}"))
        };
        let (m, p90, p99, max) = (at("median"), at("p90"), at("p99"), at("max"));
        assert!(m > 0.0, "{name}: {f:?}");
        assert!(
            m <= p90 && p90 <= p99 && p99 <= max,
            "{name} not ordered: {f:?}"
        );
        assert!(max <= limit, "{name}: {f:?} beyond {limit} us");
        median.insert(name, m);
    }
    // The paced round trip is twice the one-way figure (printed rounded).
    assert!(
        (median["ping_pong_round_trip_us"] / 2.0 - median["one_way_bus_us"]).abs() <= 1.0,
        "{median:?}"
    );
    let tick = bench_line(&text, "planner_tick_us");
    let tick = *tick.get("median").expect("planner_tick_us median");
    assert!(tick > 0.0 && tick < round_us, "planner tick {tick} us");
    // `target: median replanning latency L us <= 1.2 x O + T = B us: met`.
    let verdict = text
        .lines()
        .find(|l| l.starts_with("target: median replanning latency"))
        .unwrap_or_else(|| panic!("no verdict in:\n{text}"));
    let numbers: Vec<f64> = verdict
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    let [latency, factor, one_way, tick_again, bound] = numbers[..] else {
        panic!("`{verdict}`: expected five figures, got {numbers:?}");
    };
    assert_eq!(latency, median["replanning_latency_us"], "{verdict}");
    assert_eq!(one_way, median["one_way_bus_us"], "{verdict}");
    assert!((tick_again - tick).abs() <= 0.05, "{verdict}");
    assert!(
        (bound - (factor * one_way + tick)).abs() <= 1.5,
        "{verdict}"
    );
    let met = verdict.ends_with(": met");
    assert!(met || verdict.ends_with(": NOT met"), "{verdict}");
    // Rounded figures: a latency within rounding of the bound may go either way.
    if (latency - bound).abs() > 1.0 {
        assert_eq!(met, latency <= bound, "{verdict}");
    }
}
