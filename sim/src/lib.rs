//! The simulated table of bgbg (paper: "Simulation Setup"): components as
//! parry cuboids resting on a table plane, hands with open or closed grippers,
//! rigid carrying, quasi-static pushing, and disturbance injection.
//!
//! There is no gravity and no dynamics: a released component stays where it
//! was let go (never below the table); a carried component that runs into a
//! free one pushes it out along the contact normal; motion that would need to
//! push something held or pinned is stopped. Deterministic: no clocks, no
//! threads, no hash-ordered iteration.

pub mod sampling;
pub mod table;
pub mod world;

pub use sampling::{check_goals, sample_initial_poses};
pub use table::{MotionReport, SimError, SimHand, Table};
