//! kinova-bridge: turns an arm's hand targets into smooth, safe set points
//! (quintic splines, speed / acceleration / workspace limits, a watchdog) and
//! drives an arm backend. Only the simulated backend exists so far; the
//! Kortex backend will implement [`bridge::ArmBackend`].

pub mod bridge;
pub mod service;
pub mod tracking;
