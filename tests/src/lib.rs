//! Cross-crate and multi-process tests of bgbg live in `tests/`; this library
//! holds what they share.

use std::path::{Path, PathBuf};

use world_state::Scenario;

/// Path of a shipped scenario file, e.g. `scenario_path("square")`.
#[must_use]
pub fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(format!("{name}.toml"))
}

/// Load a shipped scenario; panics with the loader's message (tests only).
#[must_use]
pub fn scenario(name: &str) -> Scenario {
    match Scenario::load(&scenario_path(name)) {
        Ok(s) => s,
        Err(e) => panic!("shipped scenario {name}: {e}"),
    }
}

/// The Python that has `modules`, for the tests against independent
/// references: `BGBG_PYTHON` (`.ci/run` makes a venv in `target/ci-venv` and
/// sets it), else `python3`. `None` when that Python lacks them and
/// `BGBG_PYTHON` is not set: the test says it is skipped. With `BGBG_PYTHON`
/// set, a missing module is a failure, so CI cannot skip a test by accident.
///
/// # Panics
/// `BGBG_PYTHON` set to a Python without `modules`.
#[must_use]
pub fn python_with(modules: &[&str]) -> Option<PathBuf> {
    let explicit = std::env::var_os("BGBG_PYTHON").map(PathBuf::from);
    let py = explicit.clone().unwrap_or_else(|| PathBuf::from("python3"));
    let ok = std::process::Command::new(&py)
        .args(["-c", &format!("import {}", modules.join(", "))])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match (ok, explicit) {
        (true, _) => Some(py),
        (false, Some(p)) => panic!(
            "BGBG_PYTHON={} lacks {modules:?}: `{0} -m pip install eclipse-zenoh==1.10.2 rosbags==0.11.9`",
            p.display()
        ),
        (false, None) => {
            println!(
                "SKIPPED: no Python with {modules:?} (set BGBG_PYTHON; `.ci/run` makes one in target/ci-venv)"
            );
            None
        }
    }
}

/// The ros2_kortex stand-in: an independent Python implementation of ROS 2
/// over zenoh (eclipse-zenoh and rosbags), sharing no code with the bridge.
#[must_use]
pub fn ros2_standin_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("standins/ros2_kortex_standin.py")
}
