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
