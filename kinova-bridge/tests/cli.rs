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
