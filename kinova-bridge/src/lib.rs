//! kinova-bridge: turns an arm's hand targets into smooth, safe set points
//! (quintic splines, speed / acceleration / workspace limits, a watchdog) and
//! drives an arm backend. Only the simulated backend exists so far; the
//! Kortex backend will implement [`bridge::ArmBackend`]. The joint-space
//! pieces for real Gen3 arms are here as pure math: the arm model and its
//! kinematics ([`gen3`]), inverse kinematics ([`ik`]), joint limits
//! ([`joint_motion`]) and clearance between arms and from the table
//! ([`clearance`]); `docs/kinova.md`.

pub mod bridge;
pub mod clearance;
pub mod gen3;
pub mod gen3_arm;
pub mod holds;
pub mod ik;
pub mod joint_motion;
pub mod ros2;
pub mod ros2_link;
pub mod service;
pub mod tracking;
