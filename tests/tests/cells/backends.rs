//! Arm backends in a cell: two Gen3 arms driven in joint space (a pair, and
//! two on one torso handing a pin over), and the ros2 backend driving
//! ros2_kortex stand-ins.

use std::path::Path;

use crate::harness::{one_cell_at_a_time, watch_subgoals_until_done, Cell, ClaimMonitor};

/// A two-arm scenario run to completion, every part placed.
struct TwoArmRun {
    /// The final statuses of the left and right bridges.
    bridges: [serde_json::Value; 2],
    /// Every arm's sub-goals over the run: who held what, and when two
    /// claimed one part at once.
    claims: ClaimMonitor,
    /// The run directory.
    dir: tempfile::TempDir,
}

/// Run a two-arm scenario to completion watching its arms' sub-goals, and
/// require every part placed and never two arms holding one part.
fn two_arm_cell(scenario: &str, seed: u64, extra: &[&str]) -> TwoArmRun {
    let mut cell = Cell::start(scenario, seed, extra);
    let prefix = cell.prefix.clone();
    let claims = watch_subgoals_until_done(&mut cell);
    let (ok, result, dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["placed"], result["components"], "{result}");
    assert!(claims.violations.is_empty(), "{:?}", claims.violations);
    let statuses: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("status.json")).expect("status.json"),
    )
    .expect("status json");
    let bridge = |arm: &str| statuses[format!("{prefix}/status/bridge/{arm}")].clone();
    TwoArmRun {
        bridges: [bridge("left"), bridge("right")],
        claims,
        dir,
    }
}

#[test]
fn two_gen3_arms_driven_in_joint_space_assemble_their_pins() {
    let _serial = one_cell_at_a_time();
    let run = two_arm_cell("gen3-pair", 3, &[]);
    for bridge in &run.bridges {
        // The joint-space path ran: IK, joint limits and the clearance check
        // against the other arm's published joints.
        assert_eq!(bridge["backend"], "sim-gen3", "{bridge}");
        assert_eq!(bridge["ik_reached"], true, "{bridge}");
        assert!(bridge["clearance"].is_null(), "{bridge}");
    }
}

/// The hand-over of `scenarios/torso.toml`: the traveller starts where only
/// the left arm reaches and ends where only the right one does, so the left
/// arm must have held it first and the right arm last, from the arms' own
/// sub-goals (`holding` with the traveller), never both at once (checked by
/// [`two_arm_cell`]).
fn assert_the_traveller_was_handed_over(run: &TwoArmRun, what: &str) {
    let scenario = tests::scenario("torso");
    let id = |name: &str| {
        scenario
            .components
            .iter()
            .position(|c| c.name == name)
            .and_then(|i| u16::try_from(i).ok())
            .unwrap_or_else(|| panic!("torso.toml has no component {name}"))
    };
    let arm = |name: &str| {
        scenario
            .arms
            .iter()
            .position(|a| a.name == name)
            .and_then(|i| u16::try_from(i).ok())
            .unwrap_or_else(|| panic!("torso.toml has no arm {name}"))
    };
    let (left, right) = (arm("left"), arm("right"));
    let held_by = run
        .claims
        .holders
        .get(&id("traveller"))
        .cloned()
        .unwrap_or_default();
    println!(
        "{what}: the traveller held by arms {held_by:?} in turn ({} sub-goals watched)",
        run.claims.seen
    );
    assert_eq!(
        held_by.first(),
        Some(&left),
        "{what}: the left arm did not take the traveller first: {held_by:?}"
    );
    assert_eq!(
        held_by.last(),
        Some(&right),
        "{what}: the right arm did not hold the traveller last: {held_by:?}"
    );
    // Every other pin stays on its side: one arm, and the one that reaches it.
    for (pin, side) in [
        ("pinA", left),
        ("pinB", left),
        ("pinC", right),
        ("pinD", right),
    ] {
        if let Some(arms) = run.claims.holders.get(&id(pin)) {
            assert!(
                arms.iter().all(|a| *a == side),
                "{what}: {pin} held by arms {arms:?}"
            );
        }
    }
}

#[test]
fn two_gen3_arms_on_one_torso_hand_a_pin_over_in_joint_space() {
    let _serial = one_cell_at_a_time();
    let run = two_arm_cell("torso", 2, &[]);
    assert_the_traveller_was_handed_over(&run, "seed 2");
    for bridge in &run.bridges {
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
        let what = format!("ros2, seed {seed}");
        let run = two_arm_cell("torso", seed, &["--arm-backend", "ros2"]);
        assert_the_traveller_was_handed_over(&run, &what);
        check_ros2_bridges(&run.bridges, run.dir.path(), &what);
    }
}
