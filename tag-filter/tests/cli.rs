//! `tag-filter` as the launcher runs it: bad options are refused before it touches the bus.
//! (This test is also what makes `cargo test` build the `tag-filter` program the cell tests start.)

use std::process::Command;

#[test]
fn an_unreadable_scenario_is_an_error_and_a_bad_option_is_a_usage_error() {
    let o = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
        .args(["--scenario", "/nonexistent/cell.toml"])
        .output()
        .expect("tag-filter runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("/nonexistent/cell.toml"), "{err}");

    let o = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
        .args(["--scenario", "x.toml", "--max-position-error", "fast"])
        .output()
        .expect("tag-filter runs");
    assert_eq!(o.status.code(), Some(2));
}
