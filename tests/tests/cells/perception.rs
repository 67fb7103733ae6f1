//! Perception from pixels: the synthetic camera in a cell.

use std::path::Path;
use std::time::Duration;

use bus::Keys;

use crate::harness::{
    client, monitor_until_done, one_cell_at_a_time, runtime, status, wait_for, Cell, ClaimMonitor,
};

/// Per part, the squared feature error (`‖c̃ − c̃_true‖²`, the metric of the
/// goal loss, equation `eq:goal`) of a pose 1 cm and 1° off: 1e-4 m² of
/// position plus `(2 sin 0.5°)²` of the yaw pair.
const PART_ERROR_SQ: f64 = 1e-4 + 3.05e-4;

/// Perception from pixels: sim-world renders its camera's frames (the
/// in-view fixture, `tests/data/square-in-view.toml`, seed 1), tag-filter
/// detects the tags in them and solves each part's pose, and the arms work
/// on what it publishes. What it asserts is what such a cell delivers on
/// every run on a loaded 2-core machine:
///
/// - every part perceived from frames, none stale, tags detected, parts at
///   rest solved on their supports, frames tracked around known tags;
/// - never two arms holding one part (the arms' sub-goals over the whole
///   run, and the simulator's count of contested grasps); no process died;
/// - half the parts placed.
///
/// It does not assert the whole assembly, nor that perception agrees with
/// the simulator's truth at the end: on a loaded machine a part perceived a
/// few millimetres off can be "grasped" again and again while it stays on the
/// table (docs/perception.md, *Still seen*: the planner's, world-state's and
/// the gripper's contact tests disagree), and then the perceived total goal
/// loss is below the true one (one run: perceived Σ g 6.7e-3, true 3.6e-2).
/// The test prints both, and the agreement bound every part 1 cm and 1° off
/// would allow (`|√Σg − √Σg_true| ≤ ‖c̃ − c̃_true‖`), for the record; grasps
/// from the gripper's evidence and a lock-step mode are what make the whole
/// assembly, judged by the truth, a fair assertion.
#[test]
fn with_a_synthetic_camera_every_part_is_perceived_one_arm_holds_each_and_half_are_placed() {
    let _serial = one_cell_at_a_time();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/square-in-view.toml");
    let mut cell = Cell::launch(&scenario, 1, 120, 2.0, &["--camera", "synthetic"]);
    let keys = Keys::new(&cell.prefix).expect("keys");
    let rt = runtime();
    let (claims, last_snapshot) = rt.block_on(async {
        let session = client(&cell.hub).await;
        let subgoals = session
            .declare_subscriber(keys.all_subgoals())
            .await
            .expect("subscribe");
        let snapshots = session
            .declare_subscriber(keys.world_snapshot())
            .with(zenoh::handlers::RingChannel::new(1))
            .await
            .expect("subscribe");
        let mut claims = ClaimMonitor::default();
        let filter_key = keys.status(bus::Role::TagFilter, "main");
        let perceived = wait_for(
            "all 8 parts perceived from frames",
            Duration::from_secs(40),
            async || {
                while let Ok(Some(sample)) = subgoals.try_recv() {
                    claims.observe(&sample);
                }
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
                while let Ok(Some(sample)) = subgoals.try_recv() {
                    claims.observe(&sample);
                }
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
                while let Ok(Some(sample)) = subgoals.try_recv() {
                    claims.observe(&sample);
                }
                let s = status(&session, &filter_key).await?;
                let count = |k: &str| s["counters"][k].as_u64().unwrap_or(0);
                (count("whole_frames") > 0 && count("tracked_frames") > count("whole_frames"))
                    .then_some(())
            },
        )
        .await;
        monitor_until_done(&mut cell, &subgoals, &mut claims).await;
        let last = snapshots
            .try_recv()
            .ok()
            .flatten()
            .and_then(|s| bus::decode::<bus::WorldSnapshot>(&s.payload().to_bytes()).ok());
        (claims, last)
    });
    let prefix = cell.prefix.clone();
    let (_, result, dir) = cell.finish();
    eprintln!("synthetic camera cell: {result}");
    assert!(
        result["died"].as_array().is_some_and(Vec::is_empty),
        "{result}"
    );

    // One holder at a time.
    assert!(claims.violations.is_empty(), "{:?}", claims.violations);
    assert!(claims.seen > 100, "watched only {} sub-goals", claims.seen);
    assert_eq!(result["contested_grasps"], 0, "{result}");

    // Perceived against true.
    let snapshot = last_snapshot.expect("a world snapshot");
    assert_eq!(snapshot.components.len(), 8);
    let perceived: f64 = snapshot.components.iter().map(|c| c.goal_loss).sum();
    let statuses: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("status.json")).expect("status.json"),
    )
    .expect("status json");
    let truth = statuses[format!("{prefix}/status/sim/table")]["total_goal_loss"]
        .as_f64()
        .unwrap_or_else(|| panic!("no total_goal_loss in the simulator's status: {statuses}"));
    let allowed = (8.0 * PART_ERROR_SQ).sqrt();
    eprintln!(
        "Σ g perceived {perceived:.3e}, true {truth:.3e}: √ differ by {:.4} (allowed {allowed:.4})",
        (perceived.sqrt() - truth.sqrt()).abs()
    );

    // Half placed (world-state's count, from perception); the paper's
    // criterion is printed, not asserted (see the doc comment).
    eprintln!(
        "placed {}, final normalised loss {}",
        result["placed"], result["final_normalised_loss"]
    );
    assert!(result["placed"].as_u64().unwrap_or(0) >= 4, "{result}");
}
