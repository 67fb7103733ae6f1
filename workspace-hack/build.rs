//! Empty on purpose: a build script makes cargo resolve this crate's
//! `[build-dependencies]`, whose features unify the host side of the
//! workspace's builds (see `Cargo.toml`).

fn main() {}
