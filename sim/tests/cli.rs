//! `sim-world` as the launcher runs it: bad input is a clear error before it touches the bus.
//! (This test is also what makes `cargo test` build the `sim-world` program the cell tests start.)

use std::process::Command;

#[test]
fn a_scenario_with_a_bad_field_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.toml");
    let square = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/square.toml"
    ))
    .expect("square");
    std::fs::write(&bad, square.replacen("size = [0.66,", "size = [nan,", 1)).expect("write");
    let o = Command::new(env!("CARGO_BIN_EXE_sim-world"))
        .arg("--scenario")
        .arg(&bad)
        .output()
        .expect("sim-world runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("component[0].size"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
