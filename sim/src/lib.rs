//! The simulated table of bgbg (paper: "Simulation Setup"): components as
//! parry cuboids resting on a table plane, hands with open or closed grippers,
//! rigid carrying, quasi-static pushing, and disturbance injection.
//!
//! There is no gravity and no dynamics: a released component stays where it
//! was let go (never below the table); a carried component that runs into a
//! free one pushes it out along the contact normal; motion that would need to
//! push something held or pinned is stopped. Deterministic: no clocks, no
//! threads, no hash-ordered iteration.
//!
//! What there is:
//! - [`table`]: the [`Table`] itself; [`Table::command`] moves a hand (and
//!   what its closed gripper holds) and reports what happened
//!   ([`MotionReport`]); [`Table::disturb`] is a person moving a part.
//! - [`sampling`]: the initial poses of a run, drawn around the goals as the
//!   scenario's `[randomise]` says ([`sample_initial_poses`]), and the check
//!   that the goals do not overlap ([`check_goals`]).
//! - [`world`]: the `sim-world` process: [`world::SimWorld`], a pure step
//!   that moves the hands to the hand states received and takes the
//!   cameras' detections or frames on the clock it is given, and
//!   [`world::run`], the loop that connects it to the bus.
//!
//! Build the table of the paper's square and step it: a hand closes on a
//! beam and lifts it.
//!
//! ```
//! use nalgebra::Translation3;
//! use sim::{sample_initial_poses, Table};
//! use world_state::{ArmId, Scenario};
//!
//! let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/square.toml");
//! let square = Scenario::load(&path)?;
//! let initial = sample_initial_poses(&square, 1)?;
//! let mut table = Table::new(&square, &initial)?;
//! let left = ArmId(0);
//! let beam = table.poses()[0];
//! // The hand goes to the beam with its gripper open, then closes on it.
//! table.command(left, &beam, false)?;
//! let grasp = table.command(left, &beam, true)?;
//! assert_eq!(grasp.grasped, Some(square.components[0].id));
//! // It lifts the beam 0.2 m: the beam goes with it.
//! let lifted = Translation3::new(0.0, 0.0, 0.2) * beam;
//! table.command(left, &lifted, true)?;
//! let z = table.poses()[0].translation.z;
//! assert!((z - (beam.translation.z + 0.2)).abs() < 1e-9);
//! // Let go of, it stays where it was released (no gravity by default).
//! let release = table.command(left, &lifted, false)?;
//! assert_eq!(release.released, Some(square.components[0].id));
//! assert!((table.poses()[0].translation.z - z).abs() < 1e-9);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod sampling;
pub mod table;
pub mod world;

pub use sampling::{check_goals, sample_initial_poses};
pub use table::{MotionReport, SimError, SimHand, Table};
