//! The parameter tables of a scenario file: `[planner]`, `[sim]`,
//! `[runtime]`, `[randomise]` and `[perception.noise]`. Each is read from the
//! file as it is (serde, unknown keys refused), a key left out takes its
//! default (`defaults.rs`), and the whole table is checked in `check.rs`.

use serde::{Deserialize, Serialize};

/// Planner parameters (the paper's `t_s`, `ε`, `ε_g` and the decisions of
/// `docs/method.md`). Plain data; the planner in `agent-arm` reads it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerParams {
    /// Step size `t_s` of equation `eq:gradient_update`.
    pub step_size: f64,
    /// `ε` of equation `eq:contact_dynamics`: contact when the squared
    /// hand–component feature distance is below it.
    pub contact_threshold: f64,
    /// `ε_g`: a component with goal loss at or below it counts as placed.
    pub goal_threshold: f64,
    /// A carried component whose goal lies inside the hand's set is
    /// released once its goal loss is at or below this (≤ `ε_g`): placed
    /// more precisely than the placed test asks, so perception noise does
    /// not flip a just-placed part back above `ε_g` and draw the arm into
    /// re-placing it forever.
    pub release_threshold: f64,
    /// While a hand still works on its own part, another part becomes
    /// eligible only above this goal loss (≥ `ε_g`), not above `ε_g`: a
    /// placed part that perception noise or a neighbour's nudge lifts just
    /// over `ε_g` waits until the hand is free, instead of drawing it away
    /// from the part in progress and back.
    pub reopen_threshold: f64,
    /// Height of the pre-grasp above the component, m.
    pub pregrasp_height: f64,
    /// Squared horizontal feature distance below which the hand descends
    /// from the pre-grasp to the grasp (and a carried component from the
    /// pre-place to its goal).
    pub pregrasp_switch: f64,
    /// Height above the goal a carried component travels at until it is
    /// aligned over the goal (the pre-place), m.
    pub preplace_height: f64,
    /// Squared distance in the table plane (m²) below which a carried
    /// component descends from its pre-place to its goal, its yaw within
    /// `pregrasp_switch` (a part lowered from farther sweeps its neighbours
    /// along the table).
    pub preplace_switch: f64,
    /// `σ²` of the smooth contact surrogate `P̃ = exp(−d²/σ²)`, m².
    pub contact_scale: f64,
    /// Weight `μ` of the log barrier for the workspace constraints.
    pub barrier_weight: f64,
    /// Largest hand translation per tick (trust region), m.
    pub max_translation: f64,
    /// Largest hand yaw change per tick, rad.
    pub max_rotation: f64,
    /// Margin inside the workspace used when judging how far a component
    /// can still be improved by this hand, m.
    pub workspace_margin: f64,
    /// A free component whose goal lies outside this hand's set is picked up
    /// again only when it is this much farther from its goal than the hand
    /// can bring it, m (hysteresis at handovers).
    pub handover_tolerance: f64,
    /// A part this hand has already let go of `k` times ranks in the
    /// selection at `repeat_cost^k` times its energy (≥ 1; 1 turns it off):
    /// a part that keeps being knocked out of place by the hand's own work
    /// elsewhere (two placed parts with a loose one wedged between them)
    /// gives way to the other parts instead of being re-placed forever.
    pub repeat_cost: f64,
    /// A hand carrying a part lets it go where it is once it has not moved
    /// (within 0.5 mm) for this many ticks in a row: blocked.
    pub stall_ticks: u32,
}

/// Simulation parameters of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Height of the table plane, m.
    pub table_height: f64,
    /// Penetration depth tolerated between touching components (mating
    /// clearance), m. Deeper overlaps are resolved by pushing.
    pub contact_slop: f64,
    /// Longest hand translation between two contact resolutions, m.
    pub substep_length: f64,
    /// A closing gripper grasps the nearest free component whose squared
    /// feature distance to the hand is below this.
    pub grasp_threshold: f64,
    /// With a positive value, a closing gripper grasps a part whose grasp
    /// position lies within `√grasp_threshold` of the hand and whose yaw is
    /// within this many degrees of the hand's: a parallel gripper squeezing
    /// a beam turns it into line with its fingers. 0 (the default, the
    /// paper's contact test): position and yaw together in the feature
    /// distance, where `grasp_threshold` = 1e-4 allows 0.57° of yaw — less
    /// than a 20-pixel AprilTag's yaw error (`docs/perception.md`).
    pub grasp_yaw_tolerance_deg: f64,
    /// A carried part that is held back this far from where the arm moved
    /// the hand (blocked against something that cannot be pushed) slips out
    /// of the gripper, m.
    pub slip_distance: f64,
    /// Quasi-static gravity: a part no hand holds settles straight down
    /// onto what lies under it (the table, or the top of a part its
    /// footprint overlaps), without tipping. Off by default: the paper's
    /// simulation has none, and the square's goals float 2 cm above the
    /// table. With it on, every goal must rest on the table or on other
    /// goals.
    pub gravity: bool,
    /// The hand is a collider: the gripper's body, a box of `hand_size`
    /// whose bottom face lies `hand_clearance` above the grasp point,
    /// pushes the parts it moves through (the fingers are taken as thin
    /// and in line with the part they close on). Off by default (the
    /// paper's hands are points).
    pub hand_collider: bool,
    /// Extents of the gripper body in the hand frame (x along the part's
    /// long axis, y across the fingers, z up), m.
    pub hand_size: [f64; 3],
    /// Height of the gripper body's bottom face above the grasp point, m.
    pub hand_clearance: f64,
    /// Samples per pixel side of the synthetic camera (1 to 4; n² rays a
    /// pixel). One ray a pixel aliases a tag's edges: its corners come out
    /// 0.1-0.4 px off, the same way in every frame of a still scene, which
    /// no averaging removes; a real sensor integrates light over each
    /// pixel's area. Calibration needs 3 (`docs/calibration.md`); 1, the
    /// default, is what a cell's real-time render affords.
    pub render_supersample: u32,
}

/// Rates, limits and timeouts of a running cell (multi-process runtime).
/// Rates and speeds are in simulated time and scale with `--speed`;
/// timeouts are wall-clock, since they protect real hardware.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeParams {
    /// Planner ticks per second of each agent-arm.
    pub tick_hz: f64,
    /// World snapshots per second.
    pub snapshot_hz: f64,
    /// Bridge control cycles per second.
    pub control_hz: f64,
    /// Camera frames per second (simulated camera).
    pub camera_hz: f64,
    /// A peer's sub-goal older than this counts as gone, ms.
    pub peer_stale_ms: u64,
    /// An agent holds still when its inputs are older than this, ms.
    pub input_stale_ms: u64,
    /// A component not seen for this long is marked stale, ms.
    pub perception_stale_ms: u64,
    /// The bridge stops the hand when no target arrived for this long, ms.
    pub watchdog_ms: u64,
    /// When the arm's agent process is gone (its liveliness token vanished)
    /// for this long, its bridge opens the gripper, leaving the part on the
    /// table for the other arms to take over, ms. 0: never (the gripper
    /// keeps holding until an agent commands it).
    pub agent_lost_release_ms: u64,
    /// Largest hand speed, m/s.
    pub max_speed: f64,
    /// Largest hand acceleration, m/s².
    pub max_accel: f64,
    /// Largest hand yaw rate, rad/s.
    pub max_yaw_rate: f64,
}

/// Simulated detection noise of the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectionNoise {
    /// Standard deviation of the position noise, m.
    pub position_m: f64,
    /// Standard deviation of the yaw noise, degrees.
    pub yaw_deg: f64,
    /// Probability that a tag is missed in a frame.
    pub dropout: f64,
    /// Delay between capture and publication, ms.
    pub latency_ms: u64,
}

/// Randomisation of initial poses around the goals.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomise {
    /// Uniform offset in x in `[−offset_x, offset_x]`, m.
    pub offset_x: f64,
    /// Uniform offset in y in `[−offset_y, offset_y]`, m.
    pub offset_y: f64,
    /// Yaw uniform in `[−yaw_deg, yaw_deg]`, degrees.
    pub yaw_deg: f64,
    /// Attempts per component to find a collision-free, reachable pose.
    pub max_tries: u32,
}
