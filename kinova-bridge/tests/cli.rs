//! `kinova-bridge` as the launcher runs it: an arm the scenario does not name is refused.
//! (This test is also what makes `cargo test` build the `kinova-bridge` program the cell tests start.)

use std::process::Command;

#[test]
fn an_arm_the_scenario_does_not_name_is_refused_naming_it() {
    let o = Command::new(env!("CARGO_BIN_EXE_kinova-bridge"))
        .args(["--arm", "middle", "--scenario"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/square.toml"
        ))
        .output()
        .expect("kinova-bridge runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("middle"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_mounted_arm_that_cannot_reach_its_set_is_refused_naming_the_arm_and_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("far.toml");
    let pair = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/gen3-pair.toml"
    ))
    .expect("gen3-pair");
    // The left arm's pedestal 1 m further out: its set is out of reach.
    std::fs::write(
        &bad,
        pair.replacen(
            "base = [-0.75, 0.0, 0.3, 0.0]",
            "base = [-1.75, 0.0, 0.3, 0.0]",
            1,
        ),
    )
    .expect("write");
    let o = Command::new(env!("CARGO_BIN_EXE_kinova-bridge"))
        .args(["--arm", "left", "--scenario"])
        .arg(&bad)
        .output()
        .expect("kinova-bridge runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("arm `left`") && err.contains("cannot reach"),
        "{err}"
    );
    assert!(err.contains("(-0.45, "), "names a point: {err}");
}
