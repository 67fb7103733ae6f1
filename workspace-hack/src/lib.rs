//! Feature unification, not code: see this crate's `Cargo.toml` for why it
//! exists and `.ci/check-features` for the check that keeps it right.
