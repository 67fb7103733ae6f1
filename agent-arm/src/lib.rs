//! The BGBG planner of one arm (paper: "Augmenting The Energy Function" and
//! "Bimanual Assembly"). Each arm runs its own [`Planner`]; every tick it reads
//! the component state, its own hand and the other arms' published sub-goals,
//! and returns the sub-goal it publishes and the hand target it commands.
//!
//! What is here:
//!
//! * [`planner`]: the [`Planner`] and its tick, one planning step of one hand:
//!   the sub-goal selection `n* = argmin f` (equation `eq:cost`) and the
//!   barrier-constrained step (equations `eq:gradient_update`,
//!   `eq:ineq_const`). Its parts: [`planner::types`] (what a tick reads and
//!   returns: [`TickInput`], [`TickOutput`]), [`planner::memory`] (the hand's
//!   memory of its own work, [`WorkMemory`]: repeat counts, stalls) and
//!   [`planner::peers`] (the conflict rule [`peer_has_priority`], the giving
//!   side of a handover, [`takeover_workspace`] for arms whose peers died).
//! * [`energy`]: the pure functions the planner is built on: the contact
//!   test and surrogate (equation `eq:contact_dynamics`), the per-hand energy,
//!   the log barrier and fraction-to-boundary rule, the reachable goal and
//!   the achievable goal loss of a handover.
//! * [`service`]: the `agent-arm` process, one arm's planner on the bus
//!   (event-driven replanning on world snapshots, holding on stale inputs,
//!   standing aside under the e-stop).
//! * [`fixture`]: a deterministic synthetic cell for the benchmarks and the
//!   allocation test.
//!
//! The planner is pure computation: no I/O, no async, no clock, and no
//! allocation per tick (`tests/no_alloc.rs`). `docs/method.md` maps every
//! rule onto the paper.
//!
//! # Example
//!
//! One beam 30 cm from its goal and one arm; the hand starts at its home
//! pose. The first tick selects the beam and heads for its pre-grasp; with
//! the hand going where it is sent, it descends and closes on the beam.
//!
//! ```
//! use agent_arm::{ComponentView, HandView, Phase, Planner, TickInput, WorkMemory};
//! use world_state::{table_pose, ComponentId, ComponentState, Scenario};
//!
//! let scenario = Scenario::parse(
//!     r#"
//! [scenario]
//! name = "one-beam"
//! steps = 50
//!
//! [[component]]
//! name = "beam"
//! kind = "beam"
//! size = [0.3, 0.042, 0.042]
//! goal = [0.2, 0.1, 0.021, 0.0]
//!
//! [[arm]]
//! name = "left"
//! home = [0.0, 0.0, 0.3, 0.0]
//! [arm.workspace]
//! min = [-0.6, -0.6, 0.0]
//! max = [0.6, 0.6, 0.5]
//! "#,
//!     "<example>",
//! )?;
//! let arm = &scenario.arms[0];
//! let planner = Planner::for_scenario(arm, &scenario);
//! let beam = ComponentView::new(&ComponentState {
//!     id: ComponentId(0),
//!     pose: table_pose(0.2, -0.2, 0.021, 0.0),
//!     goal: scenario.components[0].goal,
//!     held_by: None,
//! });
//! let mut hand = HandView { pose: arm.home, gripper_closed: false };
//! let memory = WorkMemory::default();
//! let tick = |hand: &HandView| {
//!     planner.tick(&TickInput {
//!         hand,
//!         components: &[beam],
//!         peers: &[],
//!         published: None,
//!         memory: &memory,
//!     })
//! };
//!
//! let mut out = tick(&hand);
//! assert_eq!(out.sub_goal.component, Some(ComponentId(0)));
//! assert_eq!(out.sub_goal.phase, Phase::Approach);
//! // f = g·exp(d²/σ²): g = 0.3² (eq:goal), d² = 0.2² + 0.2² + 0.279².
//! let f = 0.09 * (0.04 + 0.04 + 0.279_f64.powi(2)).exp();
//! assert!((out.sub_goal.energy - f).abs() < 1e-12);
//!
//! let mut phases = vec![out.sub_goal.phase];
//! while out.sub_goal.phase != Phase::Grasp && phases.len() < 50 {
//!     hand.pose = out.command.target;
//!     out = tick(&hand);
//!     phases.push(out.sub_goal.phase);
//! }
//! assert!(phases.contains(&Phase::Descend));
//! assert_eq!(out.sub_goal.phase, Phase::Grasp);
//! assert_eq!(out.command.gripper, agent_arm::Gripper::Closed);
//! # Ok::<(), world_state::ScenarioError>(())
//! ```

pub mod energy;
pub mod fixture;
pub mod planner;
pub mod service;

pub use planner::{
    peer_has_priority, takeover_workspace, ComponentView, Gripper, HandCommand, HandView,
    PeerSubGoal, Phase, Planner, SubGoal, TickInput, TickOutput, WorkMemory,
};
pub use world_state::{wrap_angle, PlannerParams};
