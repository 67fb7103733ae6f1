//! `world-state` as the launcher runs it: a missing scenario or goal file is a clear error.
//! (This test is also what makes `cargo test` build the `world-state` program the cell tests start.)

use std::process::Command;

#[test]
fn a_missing_scenario_or_goal_file_is_an_error_naming_the_file() {
    let o = Command::new(env!("CARGO_BIN_EXE_world-state"))
        .args(["--scenario", "/nonexistent/cell.toml"])
        .output()
        .expect("world-state runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("/nonexistent/cell.toml"), "{err}");

    let o = Command::new(env!("CARGO_BIN_EXE_world-state"))
        .arg("--scenario")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/square.toml"
        ))
        .args(["--goals", "/nonexistent/goals.toml"])
        .output()
        .expect("world-state runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("/nonexistent/goals.toml"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
