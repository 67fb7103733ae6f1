//! One planner tick of one hand: build the energy of every component, select
//! the sub-goal `n*` (equation `eq:cost`), and take the barrier-constrained
//! gradient step on the hand pose (equation `eq:gradient_update`).
//!
//! Pure: plain data in, plain data out; no I/O, no clock, no allocation.

/// The phase and gripper types are the bus messages' own (one definition each).
pub use bus::{Gripper, Phase};
use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use world_state::{
    feature_distance_sq, feature_pose, goal_loss, goal_loss_gradient, horizontal_distance_sq,
    pose_feature, pose_is_finite, table_pose_sin_cos, uprights_overlap, yaw_of, yaw_sin_cos, ArmId,
    ArmSpec, ComponentId, ComponentState, Feature, GraspAxis, PlannerParams, Scenario, Workspace,
};

use crate::energy::{
    achievable_goal_loss, barrier_gradient_of, contact_log_gradient, energy,
    fraction_to_boundary_of, in_contact, reachable_goal,
};

/// Fraction-to-boundary parameter `τ`: a step may use up to 90 % of the
/// remaining slack of any workspace constraint.
const FRACTION_TO_BOUNDARY: f64 = 0.9;
/// Margin kept inside the set by the feasibility-restoration step.
const RESTORE_MARGIN: f64 = 0.005;
/// A component is reachable when its grasp point is this far inside the set.
const REACH_MARGIN: f64 = 0.002;
/// A grasp off a part's centre ([`GraspAxis`]) is taken this far inside the
/// set, so the barrier's fraction-to-boundary step still reaches it.
const OFFSET_REACH_MARGIN: f64 = 0.01;
/// Grasp poses tried on each side of a part's centre when the centre is out
/// of reach, evenly spaced to the end of its grasp axis.
const OFFSET_GRASPS: u32 = 8;
/// A goal counts as occupied when a loose part comes within this of its
/// footprint (m): a part lowered onto its goal brushes what lies closer.
const GOAL_CLEARANCE: f64 = 0.01;
/// A carried part rises in place until it is within this fraction of the
/// pre-place height below it: travelling lower, it scrapes over the parts
/// around it (a plank dragged across the pegs of its neighbours).
const RISE_FRACTION: f64 = 0.2;
/// A carried part more than this below its place (m) rises in place to it
/// before it moves across: it must not slide up through what its goal
/// rests on.
const RISE_TOLERANCE: f64 = 0.005;
/// Releases beyond this many cost no more (`repeat_cost^k` stays finite).
const MAX_REPEATS: u32 = 32;

/// A component as the planner sees it: pose and goal in both forms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ComponentView {
    /// Which component.
    pub id: ComponentId,
    /// Current pose `c_n`.
    pub pose: Isometry3<f64>,
    /// `c̃_n`.
    pub feature: Feature,
    /// `c̃*_n`.
    pub goal_feature: Feature,
    /// The arm that carries it, if any.
    pub held_by: Option<ArmId>,
}

impl ComponentView {
    /// Build a view from a component's live state.
    #[must_use]
    pub fn new(state: &ComponentState) -> Self {
        Self {
            id: state.id,
            pose: state.pose,
            feature: pose_feature(&state.pose),
            goal_feature: pose_feature(&state.goal),
            held_by: state.held_by,
        }
    }

    /// Goal loss `g(c̃_n)` (equation `eq:goal`).
    #[must_use]
    pub fn goal_loss(&self) -> f64 {
        goal_loss(&self.feature, &self.goal_feature)
    }
}

/// The measured state of this planner's hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandView {
    /// Measured hand pose `h_i`.
    pub pose: Isometry3<f64>,
    /// Whether the gripper is closed.
    pub gripper_closed: bool,
}

/// Another arm's latest published sub-goal: the only thing an arm knows of
/// its peers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeerSubGoal {
    /// The peer.
    pub arm: ArmId,
    /// The component it works on, if any.
    pub component: Option<ComponentId>,
    /// Its energy `f^(n*)` for that component.
    pub energy: f64,
    /// Whether it holds that component.
    pub holding: bool,
}

/// The sub-goal this hand publishes for its peers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SubGoal {
    /// The selected component `n*`, if any.
    pub component: Option<ComponentId>,
    /// Its energy `f^(n*)`; `0` when idle.
    pub energy: f64,
    /// Whether the hand holds it.
    pub holding: bool,
    /// What the hand does.
    pub phase: Phase,
}

/// The hand target handed to the arm's controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandCommand {
    /// Next hand pose `h_{t+1}`.
    pub target: Isometry3<f64>,
    /// Gripper command.
    pub gripper: Gripper,
}

/// Result of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Published sub-goal.
    pub sub_goal: SubGoal,
    /// Hand target.
    pub command: HandCommand,
}

/// Everything one tick reads.
#[derive(Debug, Clone, Copy)]
pub struct TickInput<'a> {
    /// This hand.
    pub hand: &'a HandView,
    /// All components of the cell.
    pub components: &'a [ComponentView],
    /// The other arms' latest sub-goals (stale ones already dropped).
    pub peers: &'a [PeerSubGoal],
    /// This arm's own latest sub-goal as it was published (what the peers
    /// currently see of it); `None` after a (re)start.
    pub published: Option<&'a PeerSubGoal>,
    /// What this hand remembers of its own work (empty after a (re)start).
    pub memory: &'a WorkMemory,
}

/// A hand's memory of its own work: how many times it has let go of each
/// component. The selection ranks a part at `repeat_cost^k` times its
/// energy after `k` releases (`PlannerParams::repeat_cost`,
/// `docs/method.md`). Only this hand's own outputs go in: nothing is shared.
/// It also notices a carry or a descent that does not move: the ticks in a
/// row on which the hand carrying a part, or descending onto one, was
/// measured within [`STALL_MOTION`] of where it was the tick before.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorkMemory {
    releases: Vec<u32>,
    releasing: Option<ComponentId>,
    moving: Option<(ComponentId, Phase, Feature)>,
    still: u32,
}

/// A carrying hand measured closer than this to its pose of the tick before
/// (feature distance: metres, and about radians of yaw) did not move on that
/// tick.
pub const STALL_MOTION: f64 = 0.0005;

impl WorkMemory {
    /// How many times this hand has let go of `component`: released it, or
    /// lost it from the gripper while carrying it.
    #[must_use]
    pub fn releases(&self, component: ComponentId) -> u32 {
        self.releases
            .get(usize::from(component.0))
            .copied()
            .unwrap_or(0)
    }

    /// Whether this hand's last tick let go of `component` (its release).
    #[must_use]
    pub fn just_released(&self, component: ComponentId) -> bool {
        self.releasing == Some(component)
    }

    /// Ticks in a row the hand carrying `component`, or descending onto
    /// it, has not moved.
    #[must_use]
    pub fn stalled(&self, component: ComponentId) -> u32 {
        match self.moving {
            Some((c, _, _)) if c == component => self.still,
            _ => 0,
        }
    }

    /// Take in one tick of this hand: its measured state and the sub-goal
    /// it published. A release counts once however many ticks the gripper
    /// takes to open; a part lost from the gripper mid-carry counts too; and
    /// a descent onto a part that has not moved for `stall_ticks` ticks (the
    /// gripper's body sits on a neighbour) counts as a failed attempt, once.
    pub fn record(&mut self, hand: &HandView, sub_goal: &SubGoal, stall_ticks: u32) {
        let releasing = match (sub_goal.phase, sub_goal.component) {
            (Phase::Release, Some(c)) => Some(c),
            _ => None,
        };
        let carrying = match (sub_goal.phase, sub_goal.component) {
            (Phase::Carry, Some(c)) => Some(c),
            _ => None,
        };
        let released = releasing.filter(|c| self.releasing != Some(*c));
        let lost = self
            .moving
            .filter(|(_, phase, _)| *phase == Phase::Carry)
            .map(|(c, _, _)| c)
            .filter(|c| carrying != Some(*c) && releasing != Some(*c));
        for c in released.into_iter().chain(lost) {
            self.count_release(c);
        }
        self.releasing = releasing;
        let at = pose_feature(&hand.pose);
        match (sub_goal.phase, sub_goal.component) {
            (phase @ (Phase::Carry | Phase::Descend), Some(c)) => {
                let still = self.moving.is_some_and(|(was, was_phase, from)| {
                    was == c
                        && was_phase == phase
                        && feature_distance_sq(&at, &from) < STALL_MOTION * STALL_MOTION
                });
                self.still = if still {
                    self.still.saturating_add(1)
                } else {
                    0
                };
                self.moving = Some((c, phase, at));
                if phase == Phase::Descend && self.still == stall_ticks {
                    self.count_release(c);
                }
            }
            _ => {
                self.moving = None;
                self.still = 0;
            }
        }
    }

    fn count_release(&mut self, c: ComponentId) {
        let i = usize::from(c.0);
        if self.releases.len() <= i {
            self.releases.resize(i + 1, 0);
        }
        self.releases[i] = self.releases[i].saturating_add(1);
    }
}

/// The BGBG planner of one hand.
#[derive(Debug, Clone, PartialEq)]
pub struct Planner {
    arm: ArmId,
    params: PlannerParams,
    workspace: Workspace,
    home: Isometry3<f64>,
    supports: Vec<Vec<ComponentId>>,
    /// Goal pose and half extents of every part, by id.
    shapes: Vec<(Isometry3<f64>, Vector3<f64>)>,
    /// Where along itself each part can be grasped, by id.
    grasps: Vec<GraspAxis>,
    /// `sim.contact_slop`: the overlap touching parts may have, m.
    slop: f64,
    /// `(sin, cos)` of `params.max_rotation` ([`clamped_turn`]).
    max_turn: (f64, f64),
}

impl Planner {
    /// A planner for `arm` with its assigned workspace `H_i`, knowing no
    /// goal supports (every part may be placed in any order).
    #[must_use]
    pub fn new(arm: &ArmSpec, params: PlannerParams) -> Self {
        Self {
            arm: arm.id,
            params,
            workspace: arm.workspace,
            home: arm.home,
            supports: Vec::new(),
            shapes: Vec::new(),
            grasps: Vec::new(),
            slop: 0.0,
            max_turn: params
                .max_rotation
                .clamp(0.0, std::f64::consts::PI)
                .sin_cos(),
        }
    }

    /// The planner of `arm` in `scenario`: its parameters, which goals rest
    /// on which ([`world_state::goal_supports`] within `sim.contact_slop`),
    /// so a part whose goal rests on others waits until they are placed, and
    /// the parts' shapes, so a part whose goal a loose part lies on waits for
    /// it to go, and a part whose centre is out of reach is grasped along
    /// its length (`docs/method.md`).
    #[must_use]
    pub fn for_scenario(arm: &ArmSpec, scenario: &Scenario) -> Self {
        Self {
            supports: world_state::goal_supports(&scenario.components, scenario.sim.contact_slop),
            shapes: scenario
                .components
                .iter()
                .map(|c| (c.goal, c.half_extents()))
                .collect(),
            grasps: scenario
                .components
                .iter()
                .map(|c| GraspAxis::of(&c.half_extents()))
                .collect(),
            slop: scenario.sim.contact_slop,
            ..Self::new(arm, scenario.planner)
        }
    }

    /// Whether every part the goal of `c` rests on is placed and free (a
    /// part with nothing under its goal always is): only then can `c` be
    /// placed where its goal is, rather than in the air (or, with gravity,
    /// fall). Parts are looked up by id.
    fn supported(&self, c: ComponentId, components: &[ComponentView]) -> bool {
        let Some(under) = self.supports.get(usize::from(c.0)) else {
            return true;
        };
        under.iter().all(|s| {
            let view = components
                .get(usize::from(s.0))
                .filter(|v| v.id == *s)
                .or_else(|| components.iter().find(|v| v.id == *s));
            view.is_some_and(|v| {
                v.held_by.is_none() && !needs_work(v.goal_loss(), self.params.goal_threshold)
            })
        })
    }

    /// This planner's arm.
    #[must_use]
    pub fn arm(&self) -> ArmId {
        self.arm
    }

    /// The parameters in use.
    #[must_use]
    pub fn params(&self) -> &PlannerParams {
        &self.params
    }

    /// The workspace set the hand is constrained to.
    #[must_use]
    pub fn workspace(&self) -> &Workspace {
        &self.workspace
    }

    /// Replace the workspace set (an arm grows into what it can physically
    /// reach when its peers are gone, and shrinks back when they return).
    pub fn set_workspace(&mut self, workspace: Workspace) {
        self.workspace = workspace;
    }

    /// One planner tick.
    #[must_use]
    pub fn tick(&self, input: &TickInput<'_>) -> TickOutput {
        let hand = input.hand;
        if !pose_is_finite(&hand.pose) {
            // Never derive a target from a non-finite measurement: park.
            return self.idle(self.home);
        }
        let held = input
            .components
            .iter()
            .find(|c| hand.gripper_closed && c.held_by == Some(self.arm));
        let slack = self.workspace.min_slack(&hand.pose.translation.vector);
        if slack.is_nan() || slack <= 0.0 {
            return self.restore(hand, held);
        }
        let hand_f = pose_feature(&hand.pose);

        if let Some(held) = held {
            return self.carry(hand, held, input.memory);
        }

        match self.select(&hand_f, input) {
            Some((component, f, grasp)) => self.approach(hand, &hand_f, component, &grasp, f),
            None => {
                let home = pose_feature(&self.home);
                self.idle(self.step_toward(hand, &hand_f, &home))
            }
        }
    }

    fn idle(&self, target: Isometry3<f64>) -> TickOutput {
        TickOutput {
            sub_goal: SubGoal {
                component: None,
                energy: 0.0,
                holding: false,
                phase: Phase::Idle,
            },
            command: HandCommand {
                target,
                gripper: Gripper::Open,
            },
        }
    }

    /// Sub-goal selection `n* = argmin_n { f^(n) | g_n > ε_g }`
    /// (equation `eq:cost`), restricted to components this hand may work
    /// on: not carried by another arm, reachable, improvable inside `H_i`,
    /// and not claimed by a peer with priority (see [`peer_has_priority`]).
    /// The component of my last published sub-goal stays eligible down to
    /// the release threshold (hysteresis, `docs/method.md`).
    fn select<'a>(
        &self,
        hand_f: &Feature,
        input: &TickInput<'a>,
    ) -> Option<(&'a ComponentView, f64, Feature)> {
        let working_on = self.working_on(input);
        if let Some(grasping) = working_on.and_then(|c| self.grasping(hand_f, c, input)) {
            return Some(grasping);
        }
        // Busy: the part of my published sub-goal still needs work from me.
        // Other parts then need more than ε_g to draw me away from it.
        let busy = working_on.is_some();
        // Parts whose goal another loose part lies on wait for it to go;
        // if every candidate waits (they lie on each other's goals), one of
        // them goes first: the one whose placement shoves the part lying
        // on its goal least near the edge of this hand's set.
        match self.best(hand_f, input, busy, true) {
            (None, true) => self.best(hand_f, input, busy, false).0,
            (best, _) => best,
        }
    }

    /// The argmin of [`Self::select`] over the eligible parts; with
    /// `clear_goals`, leaving out a part whose goal is occupied
    /// ([`Self::goal_clear`]). Also says whether one was left out so.
    fn best<'a>(
        &self,
        hand_f: &Feature,
        input: &TickInput<'a>,
        busy: bool,
        clear_goals: bool,
    ) -> (Option<(&'a ComponentView, f64, Feature)>, bool) {
        let p = &self.params;
        // The argmin of the energy; in the fallback (`!clear_goals`), first
        // the fewest times let go of (so one that failed gives way, as the
        // repeat cost does), then the most room for what lies on the goal
        // ([`Self::blocker_slack`]), then the energy.
        let mut best: Option<(&ComponentView, f64, Feature)> = None;
        let mut best_rank = (u32::MAX, f64::INFINITY, f64::INFINITY);
        let mut waiting = false;
        for c in input.components {
            if c.held_by.is_some_and(|arm| arm != self.arm) {
                continue;
            }
            let g = c.goal_loss();
            // Hysteresis: a part I already work on stays mine until it is
            // placed to the release threshold, so a part hovering at `ε_g`
            // (a neighbour's nudge, perception noise) cannot make me flip
            // between it and another part every tick.
            // The hysteresis ends with my release: a part I just let go of
            // is placed, or not, at `ε_g` like any other. Its estimate
            // moves when the hand lets go of it (in a cell perceived by a
            // camera, from the hand's pose to the camera's view of it, a few
            // millimetres off), and a part held to the release threshold
            // was taken again at once and put down again, without end.
            let committed = input
                .published
                .is_some_and(|mine| mine.component == Some(c.id))
                && !input.memory.just_released(c.id);
            let threshold = if committed {
                p.release_threshold
            } else if busy {
                p.reopen_threshold
            } else {
                p.goal_threshold
            };
            if !needs_work(g, threshold) {
                // Placed (or non-finite: never act on a non-finite pose).
                continue;
            }
            if !self.supported(c.id, input.components) {
                // What its goal rests on is not in place yet.
                continue;
            }
            let Some(grasp) = self.grasp_feature(c) else {
                continue;
            };
            let d2 = feature_distance_sq(hand_f, &grasp);
            let touching = in_contact(hand_f, &grasp, p.contact_threshold);
            let repeats = input.memory.releases(c.id).min(MAX_REPEATS);
            let scale = repeat_factor(p.repeat_cost, repeats);
            if let (true, false, Some((_, least, _))) = (clear_goals, touching, best) {
                // Out of contact `f = g·exp(d²/σ²)·r ≥ g·(1 + d²/σ²)·r`: a
                // part whose bound already exceeds the least energy so far
                // loses to it below (the rank is the energy alone here), and
                // needs no `exp`. The margin covers the bound's and `exp`'s
                // rounding (a few ulps) many times over.
                if g * (1.0 + d2 / p.contact_scale) * scale > least * (1.0 + BOUND_MARGIN) {
                    continue;
                }
            }
            let f = energy(g, d2, touching, p.contact_scale) * scale;
            let rank = if clear_goals {
                (0, 0.0, f)
            } else {
                (repeats, -self.blocker_slack(c.id, input.components), f)
            };
            if best.is_some() && best_rank <= rank {
                continue;
            }
            if !self.improvable(g, &self.grasped_goal(c, &grasp), threshold) {
                continue;
            }
            if clear_goals && !self.goal_clear(c.id, input.components) {
                waiting = true;
                continue;
            }
            // My claim on n is what the peers see of me: my published energy
            // if I already published n, else my current energy (a newcomer).
            let claim = match input.published {
                Some(mine) if mine.component == Some(c.id) && mine.energy.is_finite() => {
                    mine.energy
                }
                _ => f,
            };
            if input
                .peers
                .iter()
                .any(|peer| peer.arm != self.arm && peer_has_priority(peer, c.id, claim, self.arm))
            {
                continue;
            }
            best = Some((c, f, grasp));
            best_rank = rank;
        }
        (best, waiting)
    }

    /// Where this hand grasps `c`, in features: at the part's own pose, as
    /// in the paper, when that lies in `H_i`; else at the grasp pose along
    /// its [`GraspAxis`] nearest its centre that lies in `H_i` (by
    /// [`OFFSET_REACH_MARGIN`]): a beam pushed half out of reach is still
    /// taken by the end that is not. `None`: no grasp of it is in reach.
    fn grasp_feature(&self, c: &ComponentView) -> Option<Feature> {
        let centre = Vector3::new(c.feature[0], c.feature[1], c.feature[2]);
        let slack = self.workspace.min_slack(&centre);
        if slack >= REACH_MARGIN {
            return Some(c.feature);
        }
        let axis = self.grasps.get(usize::from(c.id.0))?;
        // Every slack is 1-Lipschitz (box faces, the reach ball), and every
        // grasp pose lies within `half_length` of the centre: a part farther
        // out than that (most parts of the other hands' sets) has none in
        // reach, and costs no search.
        if slack + axis.half_length < OFFSET_REACH_MARGIN || !pose_is_finite(&c.pose) {
            return None;
        }
        (1..=OFFSET_GRASPS)
            .flat_map(|k| {
                let s = axis.half_length * f64::from(k) / f64::from(OFFSET_GRASPS);
                [s, -s]
            })
            .map(|s| axis.pose_at(&c.pose, s))
            .find(|g| {
                self.workspace
                    .contains(&g.translation.vector, OFFSET_REACH_MARGIN)
            })
            .map(|g| pose_feature(&g))
    }

    /// Whether the goal of `c` is free of loose parts: no other part that
    /// is neither placed nor held overlaps the goal's volume grown by
    /// [`GOAL_CLEARANCE`] (more than `sim.contact_slop`). Placing `c` onto
    /// one would shove it along the table, out of every hand's reach in the
    /// worst case (two-arrows seed 11). Without the scenario's shapes
    /// ([`Self::new`]) every goal is clear.
    fn goal_clear(&self, c: ComponentId, components: &[ComponentView]) -> bool {
        self.blockers(c, components).next().is_none()
    }

    /// The loose parts lying on the goal of `c` ([`Self::goal_clear`]).
    fn blockers<'a>(
        &'a self,
        c: ComponentId,
        components: &'a [ComponentView],
    ) -> impl Iterator<Item = &'a ComponentView> + 'a {
        let goal = self.shapes.get(usize::from(c.0)).map(|(goal, half)| {
            (
                goal,
                half + Vector3::new(GOAL_CLEARANCE, GOAL_CLEARANCE, 0.0),
            )
        });
        components.iter().filter(move |m| {
            let Some((goal, grown)) = &goal else {
                return false;
            };
            m.id != c
                && m.held_by.is_none()
                && needs_work(m.goal_loss(), self.params.goal_threshold)
                && self
                    .shapes
                    .get(usize::from(m.id.0))
                    .is_some_and(|(_, m_half)| {
                        uprights_overlap(goal, grown, &m.pose, m_half, self.slop)
                    })
        })
    }

    /// How far inside this hand's set the loose parts on the goal of `c`
    /// lie, the least of them (m; infinite when none): placing `c` shoves
    /// them, and the nearer one lies to the edge, the likelier it ends out
    /// of every hand's reach (two-arrows seed 784: the two front beams lie
    /// on each other's goals; the one lowered first pushed the other past
    /// the set edge at x = 0.2).
    /// Only the constraints that bound the hand across the table count: a
    /// part on the table is as far above the set's floor as any other.
    fn blocker_slack(&self, c: ComponentId, components: &[ComponentView]) -> f64 {
        let mut least = f64::INFINITY;
        for m in self.blockers(c, components) {
            self.workspace
                .for_each_constraint(&m.pose.translation.vector, |slack, normal| {
                    if normal.x != 0.0 || normal.y != 0.0 {
                        least = least.min(slack);
                    }
                });
        }
        least
    }

    /// The part of my published sub-goal while it still needs my work:
    /// held by nobody else, above the release threshold (above `ε_g` on
    /// the tick after I let go of it), and improvable by
    /// this hand (a part left at the boundary of its set for the other arm,
    /// a handover, is not).
    fn working_on<'a>(&self, input: &TickInput<'a>) -> Option<&'a ComponentView> {
        let p = &self.params;
        let mine = input.published?;
        let c = input
            .components
            .iter()
            .find(|c| Some(c.id) == mine.component)?;
        let g = c.goal_loss();
        let goal = self
            .grasp_feature(c)
            .map_or(c.goal_feature, |grasp| self.grasped_goal(c, &grasp));
        // Just let go of: no longer mine below `ε_g` (see `best`).
        let threshold = if input.memory.just_released(c.id) {
            p.goal_threshold
        } else {
            p.release_threshold
        };
        (c.held_by.is_none_or(|arm| arm == self.arm)
            && needs_work(g, threshold)
            && self.improvable(g, &goal, threshold))
        .then_some(c)
    }

    /// The part this hand is descending onto or closing its gripper on, if
    /// it is: the part it works on ([`Self::working_on`]), aligned under the
    /// hand (within `pregrasp_switch`, the descent of [`Self::approach`]) or
    /// in contact (`P = 1`), with no peer's claim before mine. It stays
    /// selected whatever the other parts' energies: a real gripper takes a
    /// while to close (a Robotiq 2F-85 about half a second), and dropping a
    /// grasp midway for a placed part that perception noise lifted over
    /// `ε_g` would make the hand flip between the two and never close on
    /// either; and a hand that turned away mid-descent whenever its
    /// neighbour's work nudged a placed part never reached the part that
    /// was in the way (`docs/method.md`).
    fn grasping<'a>(
        &self,
        hand_f: &Feature,
        c: &'a ComponentView,
        input: &TickInput<'_>,
    ) -> Option<(&'a ComponentView, f64, Feature)> {
        let p = &self.params;
        if input.memory.just_released(c.id) || input.memory.stalled(c.id) >= p.stall_ticks {
            // Just let go of it (placed, handed over, or blocked), or its
            // descent is blocked: no commitment; selection decides, at its
            // repeat cost.
            return None;
        }
        let grasp = self.grasp_feature(c)?;
        let touching = in_contact(hand_f, &grasp, p.contact_threshold);
        let descending = horizontal_distance_sq(hand_f, &grasp) < p.pregrasp_switch;
        if !touching && !descending {
            return None;
        }
        let g = c.goal_loss();
        let claim = input
            .published
            .map(|mine| mine.energy)
            .filter(|e| e.is_finite())
            .unwrap_or(g);
        let outranked = input
            .peers
            .iter()
            .any(|peer| peer.arm != self.arm && peer_has_priority(peer, c.id, claim, self.arm));
        let f = energy(
            g,
            feature_distance_sq(hand_f, &grasp),
            touching,
            p.contact_scale,
        );
        (!outranked).then_some((c, f, grasp))
    }

    /// Where a hand grasping `c` at `grasp` (features) will be when `c`
    /// sits at its goal ([`Self::hand_goal`]).
    fn grasped_goal(&self, c: &ComponentView, grasp: &Feature) -> Feature {
        if grasp == &c.feature {
            return c.goal_feature;
        }
        let offset = c.pose.inverse() * feature_pose(grasp, &c.pose);
        shifted(&c.goal_feature, &self.grasp_shift(&offset))
    }

    /// How far along the part a hand holding it with `offset` (the hand's
    /// pose in the part's frame) holds it, in the part's frame: the
    /// offset's horizontal part for a grasp along the part ([`GraspAxis`]),
    /// zero for one at its centre (within the contact distance `√ε`, as
    /// every grasp of the paper). With the part at its goal, the hand is at
    /// the goal shifted by this ([`shifted`]); it is the hand that `H_i`
    /// bounds, so that is what [`Self::improvable`] and the carry weigh.
    /// The incidental offset of a centred grasp (a few mm below or beside
    /// the centre) must not count: a goal 1 mm inside the set's margin
    /// would turn into a handover, and the part be let go and taken again
    /// forever (three-arms seed 635).
    fn grasp_shift(&self, offset: &Isometry3<f64>) -> Vector3<f64> {
        let shift = Vector3::new(offset.translation.x, offset.translation.y, 0.0);
        if shift.norm_squared() <= self.params.contact_threshold {
            Vector3::zeros()
        } else {
            shift
        }
    }

    /// Whether this hand can still improve a free component with goal loss
    /// `g`. With the goal inside `H_i`: whenever it is above `threshold`
    /// (`ε_g`, or the release threshold for a part I work on). With the
    /// goal outside: only when the component is more than
    /// `handover_tolerance` (m) farther from its goal than this hand can bring
    /// it, so a part left at the boundary for the other arm is not picked
    /// up again for a marginal gain (that would fight the other arm).
    fn improvable(&self, g: f64, goal: &Feature, threshold: f64) -> bool {
        let p = &self.params;
        let achievable = achievable_goal_loss(&self.workspace, goal, p.workspace_margin);
        if achievable <= 0.0 {
            return g > threshold;
        }
        g.sqrt() - achievable.sqrt() > p.handover_tolerance
    }

    /// Not holding: ascend the contact surrogate toward the pre-grasp, then
    /// the grasp `grasp` ([`Self::grasp_feature`]); close the gripper on
    /// contact (`P = 1`).
    fn approach(
        &self,
        hand: &HandView,
        hand_f: &Feature,
        c: &ComponentView,
        grasp: &Feature,
        f: f64,
    ) -> TickOutput {
        let p = &self.params;
        let mut sub_goal = SubGoal {
            component: Some(c.id),
            energy: f,
            holding: false,
            phase: Phase::Approach,
        };
        if in_contact(hand_f, grasp, p.contact_threshold) {
            sub_goal.phase = Phase::Grasp;
            return TickOutput {
                sub_goal,
                command: HandCommand {
                    target: hand.pose,
                    gripper: Gripper::Closed,
                },
            };
        }
        let aligned = horizontal_distance_sq(hand_f, grasp) < p.pregrasp_switch;
        let attractor = if aligned {
            sub_goal.phase = Phase::Descend;
            *grasp
        } else {
            let mut pre = *grasp;
            pre[2] += p.pregrasp_height;
            pre
        };
        let target = self.step_toward(hand, hand_f, &attractor);
        TickOutput {
            sub_goal,
            command: HandCommand {
                target,
                gripper: Gripper::Open,
            },
        }
    }

    /// Holding: the component follows `−t_s ∇_c ‖c̃ − ã‖²` (the `P ∇_c g`
    /// term of the per-hand gradient with `P = 1`), carried rigidly by the
    /// hand. The attractor `ã` is the goal as far as `H_i` lets this hand
    /// bring it, lifted by the pre-place height until the component is
    /// aligned above it (the mirror of the pre-grasp; a part still low rises
    /// in place first, without turning), so carried parts pass over the
    /// others instead of bulldozing them. Once aligned over a goal
    /// inside the set, `ã = c̃*` and the step is exactly `−t_s ∇_c g`.
    /// Release when placed, or when this set allows no further improvement.
    fn carry(&self, hand: &HandView, c: &ComponentView, memory: &WorkMemory) -> TickOutput {
        let p = &self.params;
        let g = c.goal_loss();
        // Rigid grasp: the hand keeps its pose relative to the component,
        // and it is the hand that `H_i` bounds. With the part at its goal the
        // hand is at `hand_goal`; what this set lets the hand reach of that
        // bounds the part (the same as the part's own goal for a grasp at
        // its centre; a part grasped along its length may get less far).
        let grasp = c.pose.inverse() * hand.pose;
        let shift = self.grasp_shift(&grasp);
        let hand_goal = shifted(&c.goal_feature, &shift);
        let achievable = achievable_goal_loss(&self.workspace, &hand_goal, p.workspace_margin);
        let mut sub_goal = SubGoal {
            component: Some(c.id),
            energy: g,
            holding: true,
            phase: Phase::Carry,
        };
        // Done with it. Goal inside `H_i`: placed to the release threshold
        // (tighter than `ε_g`, so noise cannot unplace it at once). Goal
        // outside: placed, or within √ε_g (in distance) of the best this
        // set allows (a handover).
        let done = if achievable <= 0.0 {
            !needs_work(g, p.release_threshold)
        } else {
            !needs_work(g, p.goal_threshold)
                || g.sqrt() <= achievable.sqrt() + p.goal_threshold.sqrt()
        };
        // Blocked: the hand has not moved for `stall_ticks` ticks (the part
        // pressed onto one lying under its goal, or wedged): let it go there
        // rather than push forever; the part then ranks at `repeat_cost`
        // times its energy and the one in the way gets its turn.
        let done = done || memory.stalled(c.id) >= p.stall_ticks;
        if done {
            sub_goal.phase = Phase::Release;
            return TickOutput {
                sub_goal,
                command: HandCommand {
                    target: hand.pose,
                    gripper: Gripper::Open,
                },
            };
        }
        let hand_attractor = reachable_goal(&self.workspace, &hand_goal, p.workspace_margin);
        let mut attractor = shifted(&hand_attractor, &-shift);
        let rise_to = if aligned_to_place(&c.feature, &attractor, p) {
            // Aligned: straight onto the place, unless the part is below it
            // (a pin taken from the table beside the beam its goal rests
            // on): then up first, or it cuts through that beam's end and
            // shoves the beam off its goal (four-squares seed 555, gravity).
            attractor[2] - RISE_TOLERANCE
        } else {
            // Not aligned over the goal: travel at the pre-place height, and
            // while still low, rise in place first so the part leaves its
            // neighbours vertically.
            attractor[2] += p.preplace_height;
            attractor[2] - RISE_FRACTION * p.preplace_height
        };
        if c.feature[2] < rise_to {
            // Nor does it turn down there: a long beam turning at table
            // height sweeps its neighbours off their goals.
            attractor[0] = c.feature[0];
            attractor[1] = c.feature[1];
            attractor[3] = c.feature[3];
            attractor[4] = c.feature[4];
        }
        let next_c_f = c.feature - p.step_size * goal_loss_gradient(&c.feature, &attractor);
        let next_c = feature_pose(&next_c_f, &c.pose);
        let desired = next_c * grasp;
        let target = self.constrained_step(hand, &desired);
        TickOutput {
            sub_goal,
            command: HandCommand {
                target,
                gripper: Gripper::Closed,
            },
        }
    }

    /// The hand update of equation `eq:gradient_update` toward an attractor
    /// `a` in features: `h̃ + t_s σ² ∇_h log P̃ = h̃ − 2 t_s (h̃ − a)`. The
    /// `σ²` preconditioner makes `t_s` alone set the rate, as in the
    /// authors' code. Then the barrier-constrained step.
    fn step_toward(
        &self,
        hand: &HandView,
        hand_f: &Feature,
        attractor: &Feature,
    ) -> Isometry3<f64> {
        let p = &self.params;
        let ascent = contact_log_gradient(hand_f, attractor, p.contact_scale) * p.contact_scale;
        let desired = feature_pose(&(hand_f + p.step_size * ascent), &hand.pose);
        self.constrained_step(hand, &desired)
    }

    /// Interior-point step: add the log-barrier descent direction
    /// `−t_s ∇B` to the desired translation, clip to the trust region, then
    /// apply the fraction-to-boundary rule so the hand stays inside `H_i`.
    fn constrained_step(&self, hand: &HandView, desired: &Isometry3<f64>) -> Isometry3<f64> {
        let p = &self.params;
        let from = hand.pose.translation.vector;
        let at_hand = self.workspace.constraints(&from);
        let mut delta = desired.translation.vector
            - from
            - p.step_size * barrier_gradient_of(&at_hand, p.barrier_weight);
        let len = delta.norm();
        if len > p.max_translation {
            delta *= p.max_translation / len;
        }
        let alpha = fraction_to_boundary_of(
            &self.workspace,
            &at_hand,
            &from,
            &delta,
            FRACTION_TO_BOUNDARY,
        );
        let to = from + delta * alpha;
        let (sin, cos) = clamped_turn(&hand.pose, desired, self.max_turn);
        table_pose_sin_cos(to.x, to.y, to.z, sin, cos)
    }

    /// Feasibility restoration: a hand found outside its set (a workspace
    /// change, or a measurement) moves straight back in before planning.
    /// A part in the gripper stays there and stays claimed: the sub-goal
    /// says so, so no peer takes it meanwhile.
    fn restore(&self, hand: &HandView, held: Option<&ComponentView>) -> TickOutput {
        let from = hand.pose.translation.vector;
        let inside = self.workspace.project(&from, RESTORE_MARGIN);
        let mut delta = inside - from;
        let len = delta.norm();
        if len > self.params.max_translation {
            delta *= self.params.max_translation / len;
        }
        let to = from + delta;
        TickOutput {
            sub_goal: SubGoal {
                component: held.map(|c| c.id),
                energy: held.map_or(0.0, ComponentView::goal_loss),
                holding: held.is_some(),
                phase: Phase::Recover,
            },
            command: HandCommand {
                target: world_state::table_pose(to.x, to.y, to.z, yaw_of(&hand.pose)),
                gripper: if hand.gripper_closed {
                    Gripper::Closed
                } else {
                    Gripper::Open
                },
            },
        }
    }
}

/// The workspace set of an arm some of whose peers have stopped (killed,
/// hung, cut off): its assigned set `H_i` grown to cover the assigned sets
/// of the `gone` arms, as far as it can physically reach, so the survivors
/// take over the work of the dead. The set stays convex, as the barrier
/// needs: the bounding box of the assigned boxes, cut to the reachable box,
/// with the reachable set's reach ball. Several survivors may grow over the
/// same region; the conflict rule shares it. With no peer gone it is `H_i`;
/// an arm with no peer left at all works in its whole reachable set (the
/// caller's choice, `docs/method.md`). Falls back to the reachable set if
/// the grown box does not meet the reach ball.
#[must_use]
pub fn takeover_workspace(arm: &ArmSpec, gone: &[&ArmSpec]) -> Workspace {
    if gone.is_empty() {
        return arm.workspace;
    }
    let (mut lo, mut hi) = (arm.workspace.min, arm.workspace.max);
    for peer in gone {
        lo = lo.inf(&peer.workspace.min);
        hi = hi.sup(&peer.workspace.max);
    }
    let grown = Workspace {
        min: lo.sup(&arm.reachable.min),
        max: hi.inf(&arm.reachable.max),
        reach: arm.reachable.reach,
    };
    if grown.validate().is_ok() {
        grown
    } else {
        arm.reachable
    }
}

/// The decentralised conflict rule, from published values alone: a peer
/// keeps component `n` over me when it holds `n`, or when it targets `n`
/// with a lower energy than my claim, or an equal energy and a lower arm id.
/// My claim is my own published energy for `n` when I published `n` (so two
/// incumbents compare the same pair of published numbers and agree), else
/// my current energy (a newcomer must beat the incumbent's published value).
#[must_use]
pub fn peer_has_priority(
    peer: &PeerSubGoal,
    component: ComponentId,
    my_energy: f64,
    me: ArmId,
) -> bool {
    if peer.component != Some(component) {
        return false;
    }
    if peer.holding {
        return true;
    }
    if !peer.energy.is_finite() {
        return false;
    }
    peer.energy < my_energy || (peer.energy == my_energy && peer.arm < me)
}

/// Whether a carried part is aligned over the place it goes to, ready to be
/// lowered: its position within `preplace_switch` (squared, m²) of it in the
/// table plane, its yaw within `pregrasp_switch` (squared feature distance
/// of `(sin ψ, cos ψ)`, about 5.7° at the default). The yaw keeps the looser
/// bound the hand's descent has: a real arm tracks the hand's yaw to a
/// degree or two, and the last degrees turn on the way down.
fn aligned_to_place(part: &Feature, place: &Feature, p: &PlannerParams) -> bool {
    let d = part - place;
    let position = d[0] * d[0] + d[1] * d[1];
    let yaw = horizontal_distance_sq(part, place) - position;
    position < p.preplace_switch && yaw < p.pregrasp_switch
}

/// `(sin, cos)` of the yaw a hand at `from` turns to on its way to `to`:
/// `to`'s, unless that is more than `max_rotation` away (given as its
/// `(sin m, cos m)`, `m ∈ [0, π]`), then `m` from `from`'s toward it, the
/// shorter way round (a half turn counts as positive, as `wrap_angle` has
/// it). The same as clamping `wrap_angle(ψ_to − ψ_from)` to `±m`, in sines
/// and cosines: the turn `(sin Δ, cos Δ)` is the complex quotient of the
/// two headings, and `|Δ| ≤ m` exactly when `cos Δ ≥ cos m`.
fn clamped_turn(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    (m_sin, m_cos): (f64, f64),
) -> (f64, f64) {
    let (s0, c0) = yaw_sin_cos(from);
    let (s1, c1) = yaw_sin_cos(to);
    let (turn_sin, turn_cos) = (s1 * c0 - c1 * s0, c1 * c0 + s1 * s0);
    if turn_cos >= m_cos {
        return (s1, c1);
    }
    let m_sin = if turn_sin >= 0.0 { m_sin } else { -m_sin };
    (s0 * m_cos + c0 * m_sin, c0 * m_cos - s0 * m_sin)
}

/// Relative margin by which the selection's lower bound of a part's energy
/// must exceed the least energy so far before the part is skipped without
/// its `exp` ([`Planner::best`]). A part so skipped would have lost to the
/// least anyway, so the selection is the same; the margin only has to exceed
/// the rounding of the bound and of `exp`, about 1e-15 relative.
const BOUND_MARGIN: f64 = 1e-9;

/// The repeat cost `ρ^r` of a part let go of `r` times; `r = 0`, nearly
/// every part every tick, without a call to `powf`.
fn repeat_factor(repeat_cost: f64, repeats: u32) -> f64 {
    if repeats == 0 {
        1.0
    } else {
        repeat_cost.powf(f64::from(repeats))
    }
}

/// The pose `f` (features) moved by `shift` in its own frame.
fn shifted(f: &Feature, shift: &Vector3<f64>) -> Feature {
    if shift == &Vector3::zeros() {
        return *f;
    }
    pose_feature(&(feature_pose(f, &Isometry3::identity()) * Translation3::from(*shift)))
}

/// Whether a goal loss says "not placed yet": finite and above `ε_g`. A
/// non-finite loss (from a non-finite pose) never asks for work.
fn needs_work(goal_loss: f64, goal_threshold: f64) -> bool {
    goal_loss.is_finite() && goal_loss > goal_threshold
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::energy::barrier_gradient;
    use proptest::prelude::*;
    use world_state::{table_pose, ArmSpec};

    fn arm(id: u16, min: [f64; 3], max: [f64; 3]) -> ArmSpec {
        let ws = Workspace::boxed(Vector3::from(min), Vector3::from(max));
        ArmSpec {
            id: ArmId(id),
            name: format!("arm{id}"),
            home: table_pose(0.0, 0.0, 0.3, 0.0),
            workspace: ws,
            reachable: ws,
            mount: None,
        }
    }

    fn planner() -> Planner {
        Planner::new(
            &arm(0, [-1.0, -1.0, 0.0], [1.0, 1.0, 0.6]),
            PlannerParams::default(),
        )
    }

    fn view(
        id: u16,
        pose: Isometry3<f64>,
        goal: Isometry3<f64>,
        held_by: Option<ArmId>,
    ) -> ComponentView {
        ComponentView::new(&ComponentState {
            id: ComponentId(id),
            pose,
            goal,
            held_by,
        })
    }

    fn hand(x: f64, y: f64, z: f64) -> HandView {
        HandView {
            pose: table_pose(x, y, z, 0.0),
            gripper_closed: false,
        }
    }

    fn tick(
        p: &Planner,
        hand: &HandView,
        comps: &[ComponentView],
        peers: &[PeerSubGoal],
    ) -> TickOutput {
        p.tick(&TickInput {
            hand,
            components: comps,
            peers,
            published: None,
            memory: &WorkMemory::default(),
        })
    }

    #[test]
    fn survivors_grow_over_the_assigned_sets_of_the_gone_as_far_as_they_reach() {
        // Three slices of a table along x; every arm reaches all of it.
        let reach = Workspace::boxed(Vector3::new(-1.3, -0.9, 0.0), Vector3::new(1.3, 0.9, 0.5));
        let slice = |id: u16, x0: f64, x1: f64| ArmSpec {
            reachable: reach,
            ..arm(id, [x0, -0.9, 0.0], [x1, 0.9, 0.5])
        };
        let (west, middle, east) = (
            slice(0, -1.3, -0.25),
            slice(1, -0.55, 0.55),
            slice(2, 0.25, 1.3),
        );
        assert_eq!(takeover_workspace(&west, &[]), west.workspace);
        let grown = takeover_workspace(&west, &[&middle]);
        assert_eq!(grown.min, Vector3::new(-1.3, -0.9, 0.0));
        assert_eq!(grown.max, Vector3::new(0.55, 0.9, 0.5));
        let grown = takeover_workspace(&east, &[&middle]);
        assert_eq!(grown.min, Vector3::new(-0.55, -0.9, 0.0));
        // Cut to what the arm reaches.
        let short = ArmSpec {
            reachable: Workspace::boxed(Vector3::new(-1.3, -0.9, 0.0), Vector3::new(0.1, 0.9, 0.5)),
            ..west.clone()
        };
        assert_eq!(takeover_workspace(&short, &[&middle, &east]).max.x, 0.1);
    }

    /// A scenario of `parts` (`name, size, goal` lines of TOML) and one arm
    /// over the whole table.
    fn scenario(parts: &[(&str, [f64; 3], [f64; 4])]) -> Scenario {
        let mut text = String::from("[scenario]\nname = \"t\"\nsteps = 10\n");
        for (name, size, goal) in parts {
            text += &format!(
                "[[component]]\nname = \"{name}\"\nkind = \"beam\"\nsize = {size:?}\ngoal = {goal:?}\n"
            );
        }
        text += "[[arm]]\nname = \"a\"\nhome = [0.0, 0.0, 0.3, 0.0]\n[arm.workspace]\nmin = [-1.0, -1.0, 0.0]\nmax = [1.0, 1.0, 0.6]\n";
        Scenario::parse(&text, "<test>").expect("test scenario")
    }

    fn spec_view(s: &Scenario, id: u16, pose: Isometry3<f64>) -> ComponentView {
        view(id, pose, s.components[usize::from(id)].goal, None)
    }

    /// Tick `p` with the hand going wherever it is sent, the parts in
    /// `comps` carried rigidly by it while it holds one, until the phase is
    /// `until` (or 300 ticks); the last output, hand and parts.
    fn drive(
        p: &Planner,
        mut h: HandView,
        mut comps: Vec<ComponentView>,
        until: Phase,
    ) -> (TickOutput, HandView, Vec<ComponentView>) {
        for _ in 0..300 {
            let out = tick(p, &h, &comps, &[]);
            if out.sub_goal.phase == until {
                return (out, h, comps);
            }
            let moved = out.command.target;
            for c in comps.iter_mut().filter(|c| c.held_by == Some(p.arm())) {
                *c = ComponentView {
                    pose: moved * h.pose.inverse() * c.pose,
                    ..*c
                };
                c.feature = pose_feature(&c.pose);
            }
            h.pose = moved;
        }
        panic!("never reached {until:?}");
    }

    #[test]
    fn a_beam_whose_centre_is_out_of_reach_is_grasped_along_its_length_a_cube_is_not() {
        // The set ends at x = 0.2 (two-arrows' front edge); both parts lie
        // with their centres 1 cm past it.
        let mut s = scenario(&[
            ("beam", [0.3, 0.042, 0.042], [0.5, 0.0, 0.021, 0.0]),
            ("cube", [0.042, 0.042, 0.042], [0.5, 0.3, 0.021, 0.0]),
        ]);
        s.arms[0].workspace =
            Workspace::boxed(Vector3::new(0.2, -1.0, 0.0), Vector3::new(1.0, 1.0, 0.6));
        let p = Planner::for_scenario(&s.arms[0], &s);
        let beam = spec_view(&s, 0, table_pose(0.19, 0.0, 0.021, 0.0));
        let cube = spec_view(&s, 1, table_pose(0.19, 0.3, 0.021, 0.0));
        let h = hand(0.5, 0.0, 0.2);
        assert_eq!(tick(&p, &h, &[cube], &[]).sub_goal.component, None);
        // Knowing no shapes, the beam is out of reach too.
        let plain = Planner::new(&s.arms[0], s.planner);
        assert_eq!(tick(&plain, &h, &[beam], &[]).sub_goal.component, None);
        // Knowing them, the hand descends onto the beam's end inside the set
        // and closes there, on the beam's axis.
        let (out, at, _) = drive(&p, h, vec![beam, cube], Phase::Grasp);
        assert_eq!(out.sub_goal.component, Some(ComponentId(0)));
        let x = at.pose.translation.vector.x;
        assert!((0.21..=0.19 + 0.12).contains(&x), "grasped at x = {x}");
        let axis = GraspAxis::of(&s.components[0].half_extents());
        assert!(axis.distance_sq(&beam.pose, &at.pose) < s.planner.contact_threshold);
    }

    #[test]
    fn a_part_grasped_off_centre_goes_as_far_as_the_hand_may_and_is_let_go_there() {
        // The set ends at x = 0.5; the beam's goal (centre x = 0.45) lies
        // inside it, but held 0.1 m ahead of its centre the hand would be
        // at 0.55 with the beam placed. It is let go once the hand is at the
        // boundary shrunk by the margin: centre at 0.5 − 0.02 − 0.1.
        let mut s = scenario(&[("beam", [0.3, 0.042, 0.042], [0.45, 0.0, 0.021, 0.0])]);
        s.arms[0].workspace =
            Workspace::boxed(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(0.5, 1.0, 0.6));
        let p = Planner::for_scenario(&s.arms[0], &s);
        let start = table_pose(0.0, 0.0, 0.021, 0.0);
        let held = ComponentView {
            held_by: Some(ArmId(0)),
            ..spec_view(&s, 0, start)
        };
        let h = HandView {
            pose: table_pose(0.1, 0.0, 0.021, 0.0),
            gripper_closed: true,
        };
        let (_, at, comps) = drive(&p, h, vec![held], Phase::Release);
        // Within √ε_g of the 0.07 m that is the best the hand allows, as
        // any handover ([`Planner::carry`]), and never beyond that.
        let centre = comps[0].pose.translation.vector;
        let to_goal = (centre - Vector3::new(0.45, 0.0, 0.021)).norm();
        assert!(
            to_goal <= 0.07 + s.planner.goal_threshold.sqrt() + 1e-3,
            "{centre:?}"
        );
        assert!(centre.x <= 0.38 + 1e-3, "{centre:?}");
        assert!(at.pose.translation.vector.x <= 0.5);
    }

    #[test]
    fn a_part_whose_goal_rests_on_another_waits_until_that_one_is_placed() {
        // The square's beam1 and the pin on its end.
        let s = scenario(&[
            ("beam1", [0.66, 0.042, 0.042], [0.0, 0.0, 0.04, 0.0]),
            ("pinA", [0.042, 0.042, 0.042], [0.316, 0.0, 0.08, 0.0]),
        ]);
        let informed = Planner::for_scenario(&s.arms[0], &s);
        let beam_away = spec_view(&s, 0, table_pose(0.0, 0.5, 0.021, 0.0));
        let pin_near = spec_view(&s, 1, table_pose(0.316, 0.05, 0.08, 0.0));
        let h = hand(0.3, 0.1, 0.2);
        let pick =
            |p: &Planner, comps: &[ComponentView]| tick(p, &h, comps, &[]).sub_goal.component;
        // Not knowing the scenario, the pin near its goal goes first, into
        // the air; knowing it rests on beam1, beam1 first.
        let both = [beam_away, pin_near];
        assert_eq!(pick(&planner(), &both), Some(ComponentId(1)));
        assert_eq!(pick(&informed, &both), Some(ComponentId(0)));
        // Beam1 placed: the pin. Beam1 placed but held: still waiting.
        let beam_placed = spec_view(&s, 0, s.components[0].goal);
        assert_eq!(
            pick(&informed, &[beam_placed, pin_near]),
            Some(ComponentId(1))
        );
        let beam_held = ComponentView {
            held_by: Some(ArmId(1)),
            ..beam_placed
        };
        assert_eq!(pick(&informed, &[beam_held, pin_near]), None);
    }

    #[test]
    fn a_part_whose_goal_a_loose_part_lies_on_waits_for_it_unless_all_wait() {
        // Two-arrows seed 11: front-left lies across front-right's goal.
        let s = scenario(&[
            (
                "front-left",
                [0.3, 0.042, 0.042],
                [0.3509, 0.1044, 0.021, 145.0],
            ),
            (
                "front-right",
                [0.3, 0.042, 0.042],
                [0.3509, -0.1044, 0.021, 215.0],
            ),
        ]);
        let informed = Planner::for_scenario(&s.arms[0], &s);
        let across = spec_view(&s, 0, table_pose(0.279, -0.141, 0.021, 107f64.to_radians()));
        // Front-right 3 cm from its goal: by energy alone, it goes first.
        let near = spec_view(
            &s,
            1,
            table_pose(0.3509, -0.0744, 0.15, 215f64.to_radians()),
        );
        let h = hand(0.35, -0.07, 0.2);
        let pick =
            |p: &Planner, comps: &[ComponentView]| tick(p, &h, comps, &[]).sub_goal.component;
        assert_eq!(pick(&planner(), &[across, near]), Some(ComponentId(1)));
        assert_eq!(pick(&informed, &[across, near]), Some(ComponentId(0)));
        // Carried over the goal, the other part is no obstacle.
        let lifted = ComponentView::new(&ComponentState {
            id: ComponentId(0),
            pose: table_pose(0.279, -0.141, 0.2, 107f64.to_radians()),
            goal: s.components[0].goal,
            held_by: Some(ArmId(1)),
        });
        assert_eq!(pick(&informed, &[lifted, near]), Some(ComponentId(1)));
        // Each lying on the other's goal: nobody would move; the argmin goes.
        let on_right_goal = spec_view(&s, 0, s.components[1].goal);
        let on_left_goal = spec_view(&s, 1, s.components[0].goal);
        let h2 = hand(0.35, -0.1, 0.2);
        let out = tick(&informed, &h2, &[on_right_goal, on_left_goal], &[]);
        assert_eq!(out.sub_goal.component, Some(ComponentId(0)));
    }

    #[test]
    fn a_part_held_below_its_place_rises_in_place_before_it_moves_across() {
        // A pin taken from the table 2.9 cm beside its goal on a beam's end
        // (aligned in the table plane, 4.2 cm below it): it goes straight up
        // to the goal's height, then across, then it is at its goal.
        let s = scenario(&[("pin", [0.042, 0.042, 0.042], [-0.484, 0.177, 0.063, 0.0])]);
        let p = Planner::for_scenario(&s.arms[0], &s);
        let start = table_pose(-0.455, 0.177, 0.021, 0.0);
        let held = ComponentView {
            held_by: Some(ArmId(0)),
            ..spec_view(&s, 0, start)
        };
        let mut h = HandView {
            pose: start,
            gripper_closed: true,
        };
        let mut c = held;
        let mut path = Vec::new();
        for _ in 0..60 {
            let out = tick(&p, &h, &[c], &[]);
            if out.sub_goal.phase == Phase::Release {
                break;
            }
            h.pose = out.command.target;
            c.pose = h.pose;
            c.feature = pose_feature(&c.pose);
            path.push(c.pose.translation.vector);
        }
        for q in &path {
            if q.z < 0.063 - RISE_TOLERANCE {
                assert!((q.x - -0.455).abs() < 1e-4, "moved across while low: {q:?}");
            }
        }
        let end = path.last().copied().unwrap_or_default();
        assert!(
            (end - Vector3::new(-0.484, 0.177, 0.063)).norm() < 0.006,
            "{end:?}"
        );
    }

    #[test]
    fn of_two_parts_lying_on_each_others_goals_the_one_whose_blocker_has_more_room_goes_first() {
        // Two-arrows seed 784: the front beams lie on each other's goals.
        // The set ends at x = 0.2. Placing front-left shoves front-right
        // (its centre 0.118 m from that edge); placing front-right shoves
        // front-left (0.265 m from it): front-right first, though
        // front-left has the smaller energy.
        let mut s = scenario(&[
            (
                "front-left",
                [0.3, 0.042, 0.042],
                [0.3509, 0.1044, 0.021, 145.0],
            ),
            (
                "front-right",
                [0.3, 0.042, 0.042],
                [0.3509, -0.1044, 0.021, 215.0],
            ),
        ]);
        s.arms[0].workspace =
            Workspace::boxed(Vector3::new(0.2, -1.0, 0.0), Vector3::new(1.0, 1.0, 0.5));
        let d = std::f64::consts::PI / 180.0;
        let fl = spec_view(&s, 0, table_pose(0.465, 0.040, 0.021, 46.0 * d));
        let fr = spec_view(&s, 1, table_pose(0.3181, 0.092, 0.021, 84.0 * d));
        let h = hand(0.383, 0.262, 0.266);
        let pick = |p: &Planner| tick(p, &h, &[fl, fr], &[]).sub_goal.component;
        let plain = Planner::new(&s.arms[0], s.planner);
        assert_eq!(pick(&plain), Some(ComponentId(0)), "the argmin");
        let informed = Planner::for_scenario(&s.arms[0], &s);
        assert!(!informed.goal_clear(ComponentId(0), &[fl, fr]));
        assert!(!informed.goal_clear(ComponentId(1), &[fl, fr]));
        assert_eq!(pick(&informed), Some(ComponentId(1)));
    }

    #[test]
    fn a_carry_that_has_not_moved_for_stall_ticks_lets_go() {
        let p = planner();
        let part = view(
            0,
            table_pose(0.3, 0.0, 0.06, 0.0),
            table_pose(0.3, 0.0, 0.021, 0.0),
            Some(ArmId(0)),
        );
        let holding = HandView {
            pose: table_pose(0.3, 0.0, 0.06, 0.0),
            gripper_closed: true,
        };
        let mut memory = WorkMemory::default();
        let carry = |memory: &WorkMemory| {
            p.tick(&TickInput {
                hand: &holding,
                components: &[part],
                peers: &[],
                published: None,
                memory,
            })
        };
        let stall_ticks = p.params().stall_ticks;
        for k in 0..=stall_ticks {
            let out = carry(&memory);
            assert_eq!(out.sub_goal.phase, Phase::Carry, "tick {k}");
            assert_eq!(out.command.gripper, Gripper::Closed);
            memory.record(&holding, &out.sub_goal, stall_ticks);
        }
        assert_eq!(memory.stalled(ComponentId(0)), stall_ticks);
        let out = carry(&memory);
        assert_eq!(out.sub_goal.phase, Phase::Release);
        assert_eq!(out.command.gripper, Gripper::Open);
        // Released and still touching it, with it as my published sub-goal:
        // no grasp again at once (the grasp commitment would otherwise
        // close on it the next tick, forever).
        let mut after = memory.clone();
        after.record(&holding, &out.sub_goal, stall_ticks);
        assert!(after.just_released(ComponentId(0)));
        let let_go = view(
            0,
            table_pose(0.3, 0.0, 0.06, 0.0),
            table_pose(0.3, 0.0, 0.021, 0.0),
            None,
        );
        // Another part 2 cm off its goal: cheaper than the one let go of
        // (which now costs repeat_cost times its energy).
        let other = view(
            1,
            table_pose(-0.3, 0.0, 0.021, 0.0),
            table_pose(-0.3, 0.02, 0.021, 0.0),
            None,
        );
        let open_hand = HandView {
            gripper_closed: false,
            ..holding
        };
        let mine = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(0)),
            energy: let_go.goal_loss(),
            holding: true,
        };
        let next = p.tick(&TickInput {
            hand: &open_hand,
            components: &[let_go, other],
            peers: &[],
            published: Some(&mine),
            memory: &after,
        });
        assert_eq!(next.sub_goal.component, Some(ComponentId(1)));
        // A hand that moved (or turned) starts the count again.
        let moved = HandView {
            pose: table_pose(0.3, 0.0, 0.059, 0.0),
            ..holding
        };
        memory.record(&moved, &carry(&WorkMemory::default()).sub_goal, stall_ticks);
        assert_eq!(memory.stalled(ComponentId(0)), 0);
        let turned = HandView {
            pose: table_pose(0.3, 0.0, 0.059, 0.01),
            ..holding
        };
        memory.record(
            &turned,
            &carry(&WorkMemory::default()).sub_goal,
            stall_ticks,
        );
        assert_eq!(memory.stalled(ComponentId(0)), 0);
    }

    #[test]
    fn selection_ignores_placed_components_and_follows_the_smallest_energy() {
        let p = planner();
        let goal = table_pose(0.0, 0.0, 0.021, 0.0);
        let placed = view(0, goal, goal, None);
        let near_goal = view(
            1,
            table_pose(0.3, 0.0, 0.021, 0.0),
            table_pose(0.2, 0.0, 0.021, 0.0),
            None,
        );
        let far_from_goal = view(
            2,
            table_pose(0.3, 0.1, 0.021, 0.0),
            table_pose(-0.5, 0.5, 0.021, 0.0),
            None,
        );
        let h = hand(0.0, 0.0, 0.021);
        let out = tick(&p, &h, &[placed, near_goal, far_from_goal], &[]);
        assert_eq!(out.sub_goal.component, Some(ComponentId(1)));
        // The hand sits on the placed component: it still ignores it.
        assert!(!out.sub_goal.holding);
        // Once component 1 is placed too, component 2 is next.
        let now_placed = view(
            1,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(0.2, 0.0, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &h, &[placed, now_placed, far_from_goal], &[]);
        assert_eq!(out.sub_goal.component, Some(ComponentId(2)));
        // Nothing left: idle, heading home.
        let out = tick(&p, &h, &[placed, now_placed], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Idle);
        assert!(out.command.target.translation.vector.z > h.pose.translation.vector.z);
    }

    #[test]
    fn selection_weighs_goal_loss_against_hand_distance_as_g_over_p() {
        // f = g · exp(d²/σ²) with σ² = 1 m² (energy::energy): neither the
        // smallest goal loss nor the nearest part wins on its own.
        let p = planner();
        let h = hand(-0.8, -0.8, 0.021);
        // 10 cm from its goal but 2.3 m from the hand: f = 0.01 · e^5.12 ≈ 1.7.
        let near_goal_far_from_hand = view(
            0,
            table_pose(0.8, 0.8, 0.021, 0.0),
            table_pose(0.9, 0.8, 0.021, 0.0),
            None,
        );
        // 30 cm from its goal, 10 cm from the hand: f = 0.09 · e^0.01 ≈ 0.091.
        let far_goal_near_hand = view(
            1,
            table_pose(-0.7, -0.8, 0.021, 0.0),
            table_pose(-0.7, -0.5, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &h, &[near_goal_far_from_hand, far_goal_near_hand], &[]);
        assert_eq!(
            out.sub_goal.component,
            Some(ComponentId(1)),
            "not the smallest g"
        );
        assert!((out.sub_goal.energy - 0.09 * 0.01f64.exp()).abs() < 1e-9);

        // 50 cm from its goal, 5 cm from the hand: f = 0.25 · e^0.0025 ≈ 0.25.
        let nearest = view(
            2,
            table_pose(-0.75, -0.8, 0.021, 0.0),
            table_pose(-0.25, -0.8, 0.021, 0.0),
            None,
        );
        // 20 cm from its goal, 50 cm from the hand: f = 0.04 · e^0.25 ≈ 0.051.
        let closer_to_goal = view(
            3,
            table_pose(-0.3, -0.8, 0.021, 0.0),
            table_pose(-0.3, -0.6, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &h, &[nearest, closer_to_goal], &[]);
        assert_eq!(
            out.sub_goal.component,
            Some(ComponentId(3)),
            "not the nearest part"
        );
        assert!((out.sub_goal.energy - 0.04 * 0.25f64.exp()).abs() < 1e-9);
    }

    #[test]
    fn a_part_hovering_at_the_placed_threshold_stays_mine_once_chosen() {
        let p = planner();
        let goal = table_pose(0.0, 0.0, 0.021, 0.0);
        // 8 mm off: g = 6.4e-5, placed by ε_g = 1e-4, above the release
        // threshold (2.5e-5).
        let hovering = view(0, table_pose(0.008, 0.0, 0.021, 0.0), goal, None);
        let far = view(
            1,
            table_pose(0.3, 0.1, 0.021, 0.0),
            table_pose(-0.5, 0.5, 0.021, 0.0),
            None,
        );
        let h = hand(0.1, 0.0, 0.2);
        let fresh = tick(&p, &h, &[hovering, far], &[]);
        assert_eq!(
            fresh.sub_goal.component,
            Some(ComponentId(1)),
            "placed: not chosen afresh"
        );
        let mine = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(0)),
            energy: 0.01,
            holding: false,
        };
        let committed = p.tick(&TickInput {
            hand: &h,
            components: &[hovering, far],
            peers: &[],
            published: Some(&mine),
            memory: &WorkMemory::default(),
        });
        assert_eq!(
            committed.sub_goal.component,
            Some(ComponentId(0)),
            "mine until released"
        );
        // Placed to the release threshold: done with it.
        let precise = view(0, table_pose(0.004, 0.0, 0.021, 0.0), goal, None);
        let done = p.tick(&TickInput {
            hand: &h,
            components: &[precise, far],
            peers: &[],
            published: Some(&mine),
            memory: &WorkMemory::default(),
        });
        assert_eq!(done.sub_goal.component, Some(ComponentId(1)));
    }

    #[test]
    fn a_part_just_let_go_of_is_placed_at_eps_g_not_taken_again_for_the_release_threshold() {
        // The hand released part 0 at its goal (the release threshold, from
        // its own pose); with the gripper open the part's estimate is the
        // camera's, 8 mm off: placed by ε_g, above the release threshold.
        // The hand must not close on it again (the camera cell re-placed one
        // part this way a hundred times), in contact or not.
        let p = planner();
        let goal = table_pose(0.0, 0.0, 0.021, 0.0);
        let seen = view(0, table_pose(0.008, 0.0, 0.021, 0.0), goal, None);
        let far = view(
            1,
            table_pose(0.3, 0.1, 0.021, 0.0),
            table_pose(-0.5, 0.5, 0.021, 0.0),
            None,
        );
        let mine = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(0)),
            energy: 2e-5,
            holding: true,
        };
        let mut memory = WorkMemory::default();
        let touching = hand(0.008, 0.0, 0.021);
        memory.record(
            &HandView {
                gripper_closed: true,
                ..touching
            },
            &SubGoal {
                component: Some(ComponentId(0)),
                energy: 2e-5,
                holding: true,
                phase: Phase::Release,
            },
            PlannerParams::default().stall_ticks,
        );
        for h in [touching, hand(0.1, 0.0, 0.2)] {
            let out = p.tick(&TickInput {
                hand: &h,
                components: &[seen, far],
                peers: &[],
                published: Some(&mine),
                memory: &memory,
            });
            assert_eq!(out.sub_goal.component, Some(ComponentId(1)), "{h:?}");
            assert_eq!(out.command.gripper, Gripper::Open);
        }
        // Seen off its goal by more than ε_g after the release, it is
        // taken again, as any part is.
        let off = view(0, table_pose(0.02, 0.0, 0.021, 0.0), goal, None);
        let out = p.tick(&TickInput {
            hand: &touching,
            components: &[off, far],
            peers: &[],
            published: Some(&mine),
            memory: &memory,
        });
        assert_eq!(out.sub_goal.component, Some(ComponentId(0)));
    }

    #[test]
    fn a_hand_descending_or_closing_on_its_part_keeps_it_when_a_placed_part_turns_eligible() {
        let p = planner();
        let goal = table_pose(0.0, 0.0, 0.021, 0.0);
        // A placed part that noise has just lifted over ε_g (1.2 cm off):
        // the smallest energy by far, in contact or not.
        let hovering = view(0, table_pose(0.012, 0.0, 0.021, 0.0), goal, None);
        // The part this hand is closing on, far from its goal.
        let far = view(
            1,
            table_pose(0.4, 0.3, 0.021, 0.0),
            table_pose(-0.4, -0.3, 0.021, 0.0),
            None,
        );
        let h = hand(0.4, 0.3, 0.021);
        let mine = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(1)),
            energy: far.goal_loss(),
            holding: false,
        };
        let both = [hovering, far];
        let memory = WorkMemory::default();
        let input = |published| TickInput {
            hand: &h,
            components: &both,
            peers: &[],
            published,
            memory: &memory,
        };
        let closing = p.tick(&input(Some(&mine)));
        assert_eq!(closing.sub_goal.component, Some(ComponentId(1)));
        assert_eq!(closing.sub_goal.phase, Phase::Grasp);
        assert_eq!(closing.command.gripper, Gripper::Closed);
        // Not mine yet (first contact after a restart): selection as ever.
        assert_eq!(
            p.tick(&input(None)).sub_goal.component,
            Some(ComponentId(0))
        );
        // A peer holding it, or out of contact: no commitment.
        let held = view(
            1,
            table_pose(0.4, 0.3, 0.021, 0.0),
            table_pose(-0.4, -0.3, 0.021, 0.0),
            Some(ArmId(1)),
        );
        let with_held = [hovering, held];
        let taken = p.tick(&TickInput {
            components: &with_held,
            ..input(Some(&mine))
        });
        assert_eq!(taken.sub_goal.component, Some(ComponentId(0)));
        // Neither touching it nor aligned over it, the hand commits nothing:
        // a part knocked 3 cm off (over the reopen threshold too) wins;
        // descending onto its part (aligned above it) or in contact it does
        // not.
        let knocked = view(0, table_pose(0.03, 0.0, 0.021, 0.0), goal, None);
        let with_knocked = [knocked, far];
        let aside = hand(0.25, 0.3, 0.2);
        let drawn_away = p.tick(&TickInput {
            hand: &aside,
            components: &with_knocked,
            ..input(Some(&mine))
        });
        assert_eq!(drawn_away.sub_goal.component, Some(ComponentId(0)));
        let above = hand(0.4, 0.3, 0.2);
        let descending = p.tick(&TickInput {
            hand: &above,
            components: &with_knocked,
            ..input(Some(&mine))
        });
        assert_eq!(descending.sub_goal.component, Some(ComponentId(1)));
        assert_eq!(descending.sub_goal.phase, Phase::Descend);
        let still_closing = p.tick(&TickInput {
            components: &with_knocked,
            ..input(Some(&mine))
        });
        assert_eq!(still_closing.sub_goal.component, Some(ComponentId(1)));
        // A part just left at the edge of my set for the other arm, its goal
        // beyond: still touching it, the hand does not take it back.
        let narrow = Planner::new(
            &arm(0, [-1.0, -1.0, 0.0], [0.1, 1.0, 0.6]),
            PlannerParams::default(),
        );
        let handed = view(
            1,
            table_pose(0.06, 0.0, 0.021, 0.0),
            table_pose(0.8, 0.0, 0.021, 0.0),
            None,
        );
        let at_edge = hand(0.06, 0.0, 0.021);
        let left_it = narrow.tick(&TickInput {
            hand: &at_edge,
            components: &[handed],
            peers: &[],
            published: Some(&PeerSubGoal {
                energy: handed.goal_loss(),
                ..mine
            }),
            memory: &WorkMemory::default(),
        });
        assert_ne!(left_it.sub_goal.component, Some(ComponentId(1)));
    }

    #[test]
    fn a_release_counts_once_and_a_part_let_go_of_often_gives_way() {
        let mut memory = WorkMemory::default();
        let h0 = hand(0.0, 0.0, 0.2);
        let release = |c: u16| SubGoal {
            component: Some(ComponentId(c)),
            energy: 0.0,
            holding: true,
            phase: Phase::Release,
        };
        let carry = SubGoal {
            phase: Phase::Carry,
            ..release(3)
        };
        // Three ticks while the gripper opens: one release.
        for sub in [carry, release(3), release(3), release(3)] {
            memory.record(&h0, &sub, 5);
        }
        assert_eq!(memory.releases(ComponentId(3)), 1);
        memory.record(&h0, &carry, 5);
        memory.record(&h0, &release(3), 5);
        assert_eq!(memory.releases(ComponentId(3)), 2);
        // Lost mid-carry (it slipped out of the gripper): let go of too.
        memory.record(&h0, &carry, 5);
        memory.record(
            &h0,
            &SubGoal {
                phase: Phase::Approach,
                holding: false,
                ..carry
            },
            5,
        );
        assert_eq!(memory.releases(ComponentId(3)), 3);
        assert_eq!(memory.releases(ComponentId(0)), 0);
        assert_eq!(memory.releases(ComponentId(900)), 0);

        // A placed part nudged 1.5 cm off beats a part 4 cm off while
        // neither was let go of before; once the hand has let go of the
        // nudged one three times (repeat_cost 4: 64 times its energy) the other
        // goes first. Still eligible: alone, it is taken.
        let p = planner();
        let nudged = view(
            3,
            table_pose(0.015, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            None,
        );
        let off = view(
            1,
            table_pose(0.3, 0.1, 0.021, 0.0),
            table_pose(0.3, 0.14, 0.021, 0.0),
            None,
        );
        let h = hand(0.1, 0.0, 0.2);
        let pick = |comps: &[ComponentView], memory: &WorkMemory| {
            p.tick(&TickInput {
                hand: &h,
                components: comps,
                peers: &[],
                published: None,
                memory,
            })
            .sub_goal
            .component
        };
        assert_eq!(
            pick(&[nudged, off], &WorkMemory::default()),
            Some(ComponentId(3))
        );
        assert_eq!(pick(&[nudged, off], &memory), Some(ComponentId(1)));
        assert_eq!(pick(&[nudged], &memory), Some(ComponentId(3)));
    }

    #[test]
    fn a_busy_hand_leaves_a_part_just_over_eps_g_until_it_is_free() {
        let p = planner();
        let goal = table_pose(0.0, 0.0, 0.021, 0.0);
        // 1.2 cm off: over ε_g (1 cm²), under the reopen threshold (2 cm²).
        let hovering = view(0, table_pose(0.012, 0.0, 0.021, 0.0), goal, None);
        let nudged = view(0, table_pose(0.03, 0.0, 0.021, 0.0), goal, None);
        let mine = view(
            1,
            table_pose(0.4, 0.3, 0.021, 0.0),
            table_pose(-0.4, -0.3, 0.021, 0.0),
            None,
        );
        // On its way to part 1, not touching it yet.
        let h = hand(0.3, 0.2, 0.2);
        let working = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(1)),
            energy: 1.0,
            holding: false,
        };
        let pick = |comps: &[ComponentView], published| {
            p.tick(&TickInput {
                hand: &h,
                components: comps,
                peers: &[],
                published,
                memory: &WorkMemory::default(),
            })
            .sub_goal
            .component
        };
        assert_eq!(
            pick(&[hovering, mine], Some(&working)),
            Some(ComponentId(1))
        );
        // Free (a restart, or part 1 done): the hovering part is fixed first.
        assert_eq!(pick(&[hovering, mine], None), Some(ComponentId(0)));
        // Knocked 3 cm off: over the reopen threshold, it wins even now.
        assert_eq!(pick(&[nudged, mine], Some(&working)), Some(ComponentId(0)));
    }

    #[test]
    fn selected_energy_is_the_minimum_over_candidates() {
        let p = planner();
        let h = hand(0.1, -0.2, 0.2);
        let comps: Vec<ComponentView> = (0..6)
            .map(|i| {
                let t = f64::from(i);
                view(
                    i,
                    table_pose(0.1 * t, 0.05 * t, 0.021, 0.3 * t),
                    table_pose(-0.2, 0.1 * t, 0.021, 0.0),
                    None,
                )
            })
            .collect();
        let out = tick(&p, &h, &comps, &[]);
        let hand_f = pose_feature(&h.pose);
        let best = comps
            .iter()
            .map(|c| {
                energy(
                    c.goal_loss(),
                    feature_distance_sq(&hand_f, &c.feature),
                    false,
                    1.0,
                )
            })
            .fold(f64::INFINITY, f64::min);
        assert!((out.sub_goal.energy - best).abs() < 1e-12);
    }

    #[test]
    fn never_picks_a_component_another_arm_holds() {
        let p = planner();
        let c = view(
            0,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            Some(ArmId(1)),
        );
        let out = tick(&p, &hand(0.2, 0.0, 0.021), &[c], &[]);
        assert_eq!(out.sub_goal.component, None);
        assert_eq!(out.command.gripper, Gripper::Open);
    }

    #[test]
    fn conflict_rule_is_decided_by_published_values() {
        let p = planner();
        let a = view(
            0,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            None,
        );
        let b = view(
            1,
            table_pose(-0.6, 0.6, 0.021, 0.0),
            table_pose(-0.2, 0.4, 0.021, 0.0),
            None,
        );
        let h = hand(0.2, 0.0, 0.2);
        let alone = tick(&p, &h, &[a, b], &[]);
        assert_eq!(alone.sub_goal.component, Some(ComponentId(0)));
        let mine = alone.sub_goal.energy;
        let peer = |energy: f64, holding: bool, arm: u16| PeerSubGoal {
            arm: ArmId(arm),
            component: Some(ComponentId(0)),
            energy,
            holding,
        };
        // A peer with a lower energy keeps it; with a higher one it yields.
        assert_eq!(
            tick(&p, &h, &[a, b], &[peer(mine * 0.5, false, 1)])
                .sub_goal
                .component,
            Some(ComponentId(1))
        );
        assert_eq!(
            tick(&p, &h, &[a, b], &[peer(mine * 2.0, false, 1)])
                .sub_goal
                .component,
            Some(ComponentId(0))
        );
        // A holding peer always keeps it.
        assert_eq!(
            tick(&p, &h, &[a, b], &[peer(mine * 2.0, true, 1)])
                .sub_goal
                .component,
            Some(ComponentId(1))
        );
        // Exact tie: the lower arm id wins, on both sides.
        assert!(peer_has_priority(
            &peer(mine, false, 0),
            ComponentId(0),
            mine,
            ArmId(1)
        ));
        assert!(!peer_has_priority(
            &peer(mine, false, 1),
            ComponentId(0),
            mine,
            ArmId(0)
        ));
        // Two incumbents compare their published values: my published claim counts.
        let my_published = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(0)),
            energy: mine * 3.0,
            holding: false,
        };
        let out = p.tick(&TickInput {
            hand: &h,
            components: &[a, b],
            peers: &[peer(mine * 2.0, false, 1)],
            published: Some(&my_published),
            memory: &WorkMemory::default(),
        });
        assert_eq!(out.sub_goal.component, Some(ComponentId(1)));
    }

    #[test]
    fn contact_closes_the_gripper_and_carry_descends_the_goal_loss() {
        let p = planner();
        let start = table_pose(0.3, 0.2, 0.021, 0.4);
        // Aligned over the goal (12 mm off), 4 mm below it (within
        // RISE_TOLERANCE; 14 mm below, it rises in place first, below).
        let goal = table_pose(0.312, 0.2, 0.025, 0.4);
        let c = view(0, start, goal, None);
        let h = HandView {
            pose: start,
            gripper_closed: false,
        };
        let out = tick(&p, &h, &[c], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Grasp);
        assert_eq!(out.command.gripper, Gripper::Closed);
        // Held and aligned over the goal: one step is −t_s (∇_c g + ∇B).
        let held = view(0, start, goal, Some(ArmId(0)));
        let h = HandView {
            pose: start,
            gripper_closed: true,
        };
        let out = tick(&p, &h, &[held], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Carry);
        assert!(out.sub_goal.holding);
        let moved = out.command.target.translation.vector - start.translation.vector;
        let from = start.translation.vector;
        let expected = -0.2 * 2.0 * (from - goal.translation.vector)
            - 0.2 * barrier_gradient(p.workspace(), &from, p.params().barrier_weight);
        assert!(
            (moved - expected).norm() < 1e-9,
            "{moved:?} vs {expected:?}"
        );
        // Aligned but 14 mm below its goal: straight up first.
        let high_goal = table_pose(0.306, 0.2, 0.035, 0.4);
        let below = view(0, start, high_goal, Some(ArmId(0)));
        let out = tick(&p, &h, &[below], &[]);
        let moved = out.command.target.translation.vector - start.translation.vector;
        assert!(moved.z > 0.002 && moved.xy().norm() < 1e-5, "{moved:?}");
        // 5 cm off (beyond preplace_switch): it rises in place first, it does
        // not slide along the table.
        let far_goal = table_pose(0.35, 0.2, 0.021, 0.4);
        let off = view(0, start, far_goal, Some(ArmId(0)));
        let out = tick(&p, &h, &[off], &[]);
        let moved = out.command.target.translation.vector - start.translation.vector;
        assert!(moved.z > 0.01 && moved.xy().norm() < 1e-5, "{moved:?}");
        // At the goal: release.
        let at_goal = view(0, goal, goal, Some(ArmId(0)));
        let out = tick(
            &p,
            &HandView {
                pose: goal,
                gripper_closed: true,
            },
            &[at_goal],
            &[],
        );
        assert_eq!(out.sub_goal.phase, Phase::Release);
        assert_eq!(out.command.gripper, Gripper::Open);
    }

    #[test]
    fn approach_goes_through_the_pregrasp_then_descends() {
        let p = planner();
        let c = view(
            0,
            table_pose(0.5, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            None,
        );
        let far = tick(&p, &hand(-0.5, 0.0, 0.021), &[c], &[]);
        assert_eq!(far.sub_goal.phase, Phase::Approach);
        assert!(
            far.command.target.translation.vector.z > 0.021,
            "rises toward the pre-grasp"
        );
        let above = tick(&p, &hand(0.5, 0.0, 0.181), &[c], &[]);
        assert_eq!(above.sub_goal.phase, Phase::Descend);
        assert!(above.command.target.translation.vector.z < 0.181);
    }

    #[test]
    fn a_part_whose_goal_is_outside_the_set_is_released_at_the_boundary() {
        // Workspace x ≤ 0.15; goal at x = 0.8.
        let p = Planner::new(
            &arm(0, [-1.0, -1.0, 0.0], [0.15, 1.0, 0.6]),
            PlannerParams::default(),
        );
        let goal = table_pose(0.8, 0.0, 0.021, 0.0);
        let far = view(0, table_pose(-0.5, 0.0, 0.021, 0.0), goal, None);
        assert_eq!(
            tick(&p, &hand(-0.5, 0.0, 0.2), &[far], &[])
                .sub_goal
                .component,
            Some(ComponentId(0))
        );
        // Carried to the shrunk boundary x = 0.13: done with it.
        let edge = table_pose(0.13, 0.0, 0.021, 0.0);
        let held = view(0, edge, goal, Some(ArmId(0)));
        let out = tick(
            &p,
            &HandView {
                pose: edge,
                gripper_closed: true,
            },
            &[held],
            &[],
        );
        assert_eq!(out.sub_goal.phase, Phase::Release);
        // Left there, it is not picked up again for a marginal gain...
        let left_there = view(0, table_pose(0.11, 0.0, 0.021, 0.0), goal, None);
        assert_eq!(
            tick(&p, &hand(0.0, 0.0, 0.2), &[left_there], &[])
                .sub_goal
                .component,
            None
        );
        // ...and a hand carrying it never leaves the set.
        let mut h = HandView {
            pose: table_pose(0.0, 0.0, 0.121, 0.0),
            gripper_closed: true,
        };
        for _ in 0..100 {
            let c = view(
                0,
                h.pose * table_pose(0.0, 0.0, -0.1, 0.0),
                goal,
                Some(ArmId(0)),
            );
            let out = tick(&p, &h, &[c], &[]);
            if out.sub_goal.phase == Phase::Release {
                break;
            }
            h.pose = out.command.target;
            assert!(p.workspace().min_slack(&h.pose.translation.vector) > 0.0);
        }
    }

    #[test]
    fn non_finite_inputs_never_produce_non_finite_targets() {
        let p = planner();
        let bad = HandView {
            pose: table_pose(f64::NAN, 0.0, 0.2, 0.0),
            gripper_closed: false,
        };
        let c = view(
            0,
            table_pose(0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &bad, &[c], &[]);
        assert!(world_state::pose_is_finite(&out.command.target));
        let nan_comp = view(
            1,
            table_pose(f64::NAN, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            None,
        );
        let out = tick(&p, &hand(0.0, 0.0, 0.2), &[nan_comp], &[]);
        assert_eq!(out.sub_goal.component, None);
        assert!(world_state::pose_is_finite(&out.command.target));
    }

    #[test]
    fn a_hand_outside_its_set_moves_back_in() {
        let p = planner();
        let out = tick(&p, &hand(1.5, 0.0, 0.2), &[], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Recover);
        assert!(out.command.target.translation.vector.x < 1.5);
        assert!(!out.sub_goal.holding);
        assert_eq!(out.command.gripper, Gripper::Open);
    }

    #[test]
    fn a_hand_carrying_a_part_outside_its_set_moves_back_in_and_keeps_its_claim() {
        let p = planner();
        let carrying = HandView {
            pose: table_pose(1.5, 0.0, 0.1, 0.0),
            gripper_closed: true,
        };
        let held = view(
            3,
            table_pose(1.5, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.0, 0.021, 0.0),
            Some(ArmId(0)),
        );
        let out = tick(&p, &carrying, &[held], &[]);
        assert_eq!(out.sub_goal.phase, Phase::Recover);
        assert!(out.sub_goal.holding);
        assert_eq!(out.sub_goal.component, Some(ComponentId(3)));
        assert!(out.sub_goal.energy > 0.0);
        assert_eq!(out.command.gripper, Gripper::Closed);
        assert!(out.command.target.translation.vector.x < 1.5);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// The selection's lower bound (`BOUND_MARGIN`) skips only parts
        /// that lose anyway: the part chosen is the argmin of the energy
        /// `f = g·exp(d²/σ²)` (`g` in contact) over the parts that need work,
        /// in whatever order the parts come.
        #[test]
        fn selection_is_the_energy_argmin_in_any_order(
            parts in prop::collection::vec(
                (prop::array::uniform2(-0.8..0.8f64), -3.0..3.0f64, prop::array::uniform2(-0.8..0.8f64)),
                2..40,
            ),
            at in prop::array::uniform3(-0.8..0.8f64),
            on_part in prop::option::of(0usize..40),
        ) {
            let p = planner();
            let params = PlannerParams::default();
            let comps: Vec<ComponentView> = parts
                .iter()
                .enumerate()
                .map(|(i, (xy, yaw, goal))| {
                    view(
                        u16::try_from(i).unwrap_or(u16::MAX),
                        table_pose(xy[0], xy[1], 0.021, *yaw),
                        table_pose(goal[0], goal[1], 0.021, 0.0),
                        None,
                    )
                })
                .collect();
            let h = match on_part.filter(|k| *k < comps.len()) {
                Some(k) => HandView { pose: comps[k].pose, gripper_closed: false },
                None => hand(at[0], at[1], 0.05 + 0.5 * at[2].abs()),
            };
            let hand_f = pose_feature(&h.pose);
            let expected = comps
                .iter()
                .filter(|c| needs_work(c.goal_loss(), params.goal_threshold))
                .map(|c| {
                    let d2 = feature_distance_sq(&hand_f, &c.feature);
                    let touching = in_contact(&hand_f, &c.feature, params.contact_threshold);
                    (c.id, energy(c.goal_loss(), d2, touching, params.contact_scale))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(id, _)| id);
            let mut reversed = comps.clone();
            reversed.reverse();
            for order in [&comps, &reversed] {
                let out = tick(&p, &h, order, &[]);
                prop_assert_eq!(out.sub_goal.component, expected);
            }
        }

        /// The log barrier with the fraction-to-boundary rule keeps a hand
        /// inside its set whatever it is drawn toward.
        #[test]
        fn barrier_keeps_random_hands_inside_their_sets(
            lo in prop::array::uniform3(-1.0..-0.05f64),
            size in prop::array::uniform3(0.2..1.5f64),
            start in prop::array::uniform3(0.05..0.95f64),
            targets in prop::collection::vec((prop::array::uniform3(-3.0..3.0f64), -3.0..3.0f64, any::<bool>()), 1..6),
            reach in prop::option::of(0.3..2.0f64),
        ) {
            let min = Vector3::from(lo);
            let max = min + Vector3::from(size);
            let mut ws = Workspace::boxed(min, max);
            let centre = (min + max) / 2.0;
            if let Some(r) = reach {
                ws.reach = Some(world_state::Reach { base: centre, radius: r });
            }
            let spec = ArmSpec { id: ArmId(0), name: "a".into(), home: table_pose(centre.x, centre.y, centre.z, 0.0), workspace: ws, reachable: ws, mount: None };
            let p = Planner::new(&spec, PlannerParams::default());
            let s = Vector3::from(start);
            let mut pos = min + (max - min).component_mul(&s);
            if !ws.contains(&pos, 1e-6) {
                pos = ws.project(&pos, 0.01);
            }
            let mut h = HandView { pose: table_pose(pos.x, pos.y, pos.z, 0.0), gripper_closed: false };
            for (k, (t, yaw, held)) in targets.iter().enumerate() {
                let goal = table_pose(t[0], t[1], t[2].abs(), *yaw);
                for _ in 0..40 {
                    let comp = if *held {
                        h.gripper_closed = true;
                        view(0, h.pose, goal, Some(ArmId(0)))
                    } else {
                        h.gripper_closed = false;
                        view(u16::try_from(k).unwrap_or(0), table_pose(t[0], t[1], t[2].abs(), *yaw), table_pose(0.0, 0.0, 0.02, 0.0), None)
                    };
                    let out = tick(&p, &h, &[comp], &[]);
                    let next = out.command.target.translation.vector;
                    prop_assert!(ws.min_slack(&next) > 0.0, "left the set: slack {}", ws.min_slack(&next));
                    h.pose = out.command.target;
                }
            }
        }
    }
}
