//! Whole simulated cells: real processes on a real bus (zenoh on loopback,
//! ephemeral ports, multicast off), with faults injected from outside.
//!
//! One test binary (one link), a module per theme; [`harness`] starts the
//! cells (`bgbg launch`) and watches them. The cells run one at a time
//! ([`harness::one_cell_at_a_time`]).

mod harness;

mod backends;
mod basics;
mod calibration;
mod faults;
mod perception;
mod recording;
