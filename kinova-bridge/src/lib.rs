//! kinova-bridge: turns an arm's hand targets into smooth, safe set points
//! and drives the arm through one [`bridge::ArmBackend`] (the paper's
//! tracking of the planner's motions by each hand). Reference:
//! `docs/kinova.md` (the Gen3 model, kinematics, safety, holds, the ros2
//! backend) and `docs/deploy.md` (running it).
//!
//! **Backends** (`--backend`, the status field `backend`):
//! * `sim-point`: [`bridge::SimArm`], a point hand with first-order tracking
//!   and Cartesian speed and acceleration limits (an arm without
//!   `[arm.mount]`);
//! * `sim-gen3`: [`gen3_arm::Gen3Arm`], a Kinova Gen3 in joint space: IK
//!   warm-started each cycle, joint limits, clearance from the table and the
//!   other arms (a mounted arm);
//! * `ros2`: [`ros2_arm::Ros2Arm`], a real (or mock) Gen3 under ros2_kortex,
//!   spoken to in rmw_zenoh's wire format through [`ros2_link::Ros2Link`]:
//!   joint trajectories out, joint states, faults and the gripper's action
//!   in. A Kortex API backend would implement the same trait.
//!
//! **Safety layers**, outermost first: the holds ([`holds`]: e-stop,
//! controller fault, controller missing from the ROS graph, stale joints,
//! tracking divergence; a held arm brakes and its ready token is
//! withdrawn); the bridge ([`bridge::Bridge`]: targets clamped into the
//! arm's workspace, non-finite ones refused, quintic segments within the
//! speed and acceleration limits ([`tracking`]), a watchdog that stops the
//! hand when targets stop); in joint space, the joint limits
//! ([`joint_motion`]) and the clearance between arms and from the table
//! ([`clearance`]). The arm model and its kinematics ([`gen3`]) and inverse
//! kinematics ([`ik`]) are pure math.
//!
//! **The process**: [`step::BridgeCore`] is one control cycle as a pure,
//! synchronous step over plain data (targets, the e-stop, fault-reset
//! requests and the clock in; hand state, joints, the ready token and
//! status out); [`service`] is the thin async shell around it on the bus.
//! [`ros2`] is ROS 2's wire format as rmw_zenoh puts it on zenoh (CDR, the
//! attachment, keys, liveliness tokens, type hashes, trajectory windows,
//! the gripper action, the ROS graph), pure bytes in and out.
//!
//! The bridge keeps a hand inside its workspace whatever it is asked:
//!
//! ```
//! use kinova_bridge::bridge::{ArmBackend, Bridge, SimArm};
//! use kinova_bridge::tracking::Limits;
//! use nalgebra::Vector3;
//! use world_state::{table_pose, Workspace};
//!
//! let limits = Limits {
//!     max_speed: 0.5,
//!     max_accel: 2.0,
//!     max_yaw_rate: 2.0,
//!     workspace: Workspace::boxed(Vector3::new(-0.5, -0.5, 0.0), Vector3::new(0.5, 0.5, 0.6)),
//! };
//! let home = table_pose(0.0, 0.0, 0.3, 0.0);
//! let mut bridge = Bridge::new(&home, limits, 0.5, 0.05);
//! let mut arm = SimArm::new(&home, limits);
//! // A target 1 m past the workspace's +x face and under the table, sent
//! // every 100 ms for 4 s; the arm is commanded every 10 ms.
//! let outside = table_pose(1.5, 0.0, -0.2, 0.0);
//! for k in 0..400 {
//!     let t = f64::from(k) * 0.01;
//!     if k % 10 == 0 {
//!         bridge.on_target(t, &outside, false).expect("a finite target");
//!     }
//!     let sp = bridge.set_point(t);
//!     assert!(sp.dq.xyz().norm() <= 0.5 + 1e-9, "within the speed limit");
//!     arm.command(&sp, bridge.close_gripper(), 0.01).expect("sim arm");
//! }
//! let p = arm.measured().0.translation.vector;
//! assert!((p.x - 0.5).abs() < 1e-3 && p.z.abs() < 1e-3, "on the workspace's corner: {p:?}");
//! assert!(bridge.on_target(4.0, &table_pose(f64::NAN, 0.0, 0.3, 0.0), false).is_err());
//! ```

pub mod bridge;
pub mod clearance;
pub mod gen3;
pub mod gen3_arm;
pub mod holds;
pub mod ik;
pub mod joint_motion;
pub mod ros2;
pub mod ros2_arm;
pub mod ros2_link;
pub mod service;
pub mod step;
pub mod tracking;
