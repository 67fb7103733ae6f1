//! Sub-goal selection, `n* = argmin_n { f^(n) | g_n > ε_g }` (equation
//! `eq:cost`), over the parts this hand may work on, with the energy
//! `f = g / P̃` (`g` in contact, [`energy`]) times the repeat cost: the grasp
//! commitment, the hystereses (release threshold, reopen threshold), the goal
//! supports, the occupied-goal wait, and where along a part the hand grasps
//! it (`docs/method.md`, *Per-hand energy, and selection*).

use nalgebra::{Isometry3, Vector3};
use world_state::{
    feature_distance_sq, feature_pose, horizontal_distance_sq, pose_feature, pose_is_finite,
    uprights_overlap, ComponentId, Feature,
};

use super::motion::shifted;
use super::{ComponentView, Planner, TickInput, WorkMemory};
use crate::energy::{energy, in_contact};

/// A component is reachable when its grasp point is this far inside the set.
const REACH_MARGIN: f64 = 0.002;
/// A grasp off a part's centre ([`GraspAxis`](world_state::GraspAxis)) is
/// taken this far inside the set, so the barrier's fraction-to-boundary step
/// still reaches it.
const OFFSET_REACH_MARGIN: f64 = 0.01;
/// Grasp poses tried on each side of a part's centre when the centre is out
/// of reach, evenly spaced to the end of its grasp axis.
const OFFSET_GRASPS: u32 = 8;
/// A goal counts as occupied when a loose part comes within this of its
/// footprint (m): a part lowered onto its goal brushes what lies closer.
const GOAL_CLEARANCE: f64 = 0.01;

/// Relative margin by which the selection's lower bound of a part's energy
/// must exceed the least energy so far before the part is skipped without
/// its `exp` ([`Planner::best`]). A part so skipped would have lost to the
/// least anyway, so the selection is the same; the margin only has to exceed
/// the rounding of the bound and of `exp`, about 1e-15 relative.
const BOUND_MARGIN: f64 = 1e-9;

impl Planner {
    /// Whether every part the goal of `c` rests on is placed and free (a
    /// part with nothing under its goal always is): only then can `c` be
    /// placed where its goal is, rather than in the air (or, with gravity,
    /// fall). Parts are looked up by id.
    pub(super) fn supported(&self, c: ComponentId, components: &[ComponentView]) -> bool {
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

    /// Sub-goal selection `n* = argmin_n { f^(n) | g_n > ε_g }`
    /// (equation `eq:cost`), restricted to components this hand may work
    /// on: not carried by another arm, reachable, improvable inside `H_i`,
    /// and not claimed by a peer with priority (see
    /// [`peer_has_priority`](super::peer_has_priority)).
    /// The component of my last published sub-goal stays eligible down to
    /// the release threshold (hysteresis, `docs/method.md`).
    pub(super) fn select<'a>(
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
    pub(super) fn best<'a>(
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
            let (repeats, scale) = input.memory.repeat_cost(c.id, p.repeat_cost);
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
            let f = self.sub_goal_energy(c.id, g, d2, touching, input.memory);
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
            // My claim on n is what the peers see of me (`Self::claim`).
            let claim = self.claim(c.id, f, input.published);
            if self.outranked(c.id, claim, input.peers) {
                continue;
            }
            best = Some((c, f, grasp));
            best_rank = rank;
        }
        (best, waiting)
    }

    /// Where this hand grasps `c`, in features: at the part's own pose, as
    /// in the paper, when that lies in `H_i`; else at the grasp pose along
    /// its [`GraspAxis`](world_state::GraspAxis) nearest its centre that lies in `H_i` (by
    /// [`OFFSET_REACH_MARGIN`]): a beam pushed half out of reach is still
    /// taken by the end that is not. `None`: no grasp of it is in reach.
    pub(super) fn grasp_feature(&self, c: &ComponentView) -> Option<Feature> {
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
    pub(super) fn goal_clear(&self, c: ComponentId, components: &[ComponentView]) -> bool {
        self.blockers(c, components).next().is_none()
    }

    /// The loose parts lying on the goal of `c` ([`Self::goal_clear`]).
    pub(super) fn blockers<'a>(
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
    pub(super) fn blocker_slack(&self, c: ComponentId, components: &[ComponentView]) -> f64 {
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
    pub(super) fn working_on<'a>(&self, input: &TickInput<'a>) -> Option<&'a ComponentView> {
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
    pub(super) fn grasping<'a>(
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
        // Published as selection would: with the repeat cost.
        let f = self.sub_goal_energy(
            c.id,
            c.goal_loss(),
            feature_distance_sq(hand_f, &grasp),
            touching,
            input.memory,
        );
        let claim = self.claim(c.id, f, input.published);
        (!self.outranked(c.id, claim, input.peers)).then_some((c, f, grasp))
    }

    /// The energy a sub-goal on `c` is ranked and published at, whichever
    /// path chose it (selection, the grasp commitment, the carry): the
    /// per-hand energy `f^(n)` of equation `eq:cost` ([`energy`]: `g` in
    /// contact, `g·exp(d²/σ²)` otherwise, with `d²` the squared feature
    /// distance from the hand to the grasp) times the repeat cost
    /// `repeat_cost^k` of a part this hand let go of `k` times
    /// ([`WorkMemory::repeat_cost`]). The peers compare these numbers
    /// ([`super::peer_has_priority`]): they must be alike.
    pub(super) fn sub_goal_energy(
        &self,
        c: ComponentId,
        g: f64,
        d2: f64,
        touching: bool,
        memory: &WorkMemory,
    ) -> f64 {
        let (_, scale) = memory.repeat_cost(c, self.params.repeat_cost);
        energy(g, d2, touching, self.params.contact_scale) * scale
    }

    /// Where a hand grasping `c` at `grasp` (features) will be when `c`
    /// sits at its goal ([`Self::grasp_shift`]).
    pub(super) fn grasped_goal(&self, c: &ComponentView, grasp: &Feature) -> Feature {
        if grasp == &c.feature {
            return c.goal_feature;
        }
        let offset = c.pose.inverse() * feature_pose(grasp, &c.pose);
        shifted(&c.goal_feature, &self.grasp_shift(&offset))
    }

    /// How far along the part a hand holding it with `offset` (the hand's
    /// pose in the part's frame) holds it, in the part's frame: the
    /// offset's horizontal part for a grasp along the part
    /// ([`GraspAxis`](world_state::GraspAxis)), zero for one at its centre
    /// (within the contact distance `√ε`, as every grasp of the paper).
    /// With the part at its goal, the hand is at the goal shifted by this
    /// ([`shifted`]); it is the hand that `H_i` bounds, so that is what
    /// [`Self::improvable`] and the carry weigh.
    /// The incidental offset of a centred grasp (a few mm below or beside
    /// the centre) must not count: a goal 1 mm inside the set's margin
    /// would turn into a handover, and the part be let go and taken again
    /// forever (three-arms seed 635).
    pub(super) fn grasp_shift(&self, offset: &Isometry3<f64>) -> Vector3<f64> {
        let shift = Vector3::new(offset.translation.x, offset.translation.y, 0.0);
        if shift.norm_squared() <= self.params.contact_threshold {
            Vector3::zeros()
        } else {
            shift
        }
    }
}

/// Whether a goal loss says "not placed yet": finite and above `ε_g`. A
/// non-finite loss (from a non-finite pose) never asks for work.
pub(super) fn needs_work(goal_loss: f64, goal_threshold: f64) -> bool {
    goal_loss.is_finite() && goal_loss > goal_threshold
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::test_support::*;
    use crate::planner::{Gripper, HandView, PeerSubGoal, Phase, SubGoal, WorkMemory};
    use proptest::prelude::*;
    use world_state::{table_pose, ArmId, ComponentState, GraspAxis, PlannerParams, Workspace};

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
    fn every_sub_goal_publishes_its_energy_with_the_repeat_cost_whichever_path_chose_it() {
        // A part 1 m from its goal (0.8 m in x, 0.6 m in y, the same yaw):
        // g = 0.8² + 0.6² = 1 (eq:goal). The hand 0.179 m above it, aligned
        // (descending): d² = 0.179² = 0.032041, out of contact, so
        // f = g·exp(d²/σ²) with σ² = 1 m²; the hand has let go of it once,
        // so it ranks, and is published, at repeat_cost¹ = 4 times that.
        // Chosen by selection or kept by the grasp commitment, the peers
        // must see the same number.
        let p = planner();
        let part = view(
            1,
            table_pose(0.4, 0.3, 0.021, 0.0),
            table_pose(-0.4, -0.3, 0.021, 0.0),
            None,
        );
        let above = hand(0.4, 0.3, 0.2);
        let mut memory = WorkMemory::default();
        let lost = SubGoal {
            component: Some(ComponentId(1)),
            energy: 1.0,
            holding: true,
            phase: Phase::Carry,
        };
        memory.record(&above, &lost, 5);
        memory.record(
            &above,
            &SubGoal {
                holding: false,
                phase: Phase::Approach,
                ..lost
            },
            5,
        );
        assert_eq!(memory.releases(ComponentId(1)), 1);
        let descending = 4.0 * 0.032_041_f64.exp();
        let input = |h, published| TickInput {
            hand: h,
            components: std::slice::from_ref(&part),
            peers: &[],
            published,
            memory: &memory,
        };
        let chosen = p.tick(&input(&above, None));
        assert_eq!(chosen.sub_goal.phase, Phase::Descend);
        assert!((chosen.sub_goal.energy - descending).abs() < 1e-12);
        let mine = PeerSubGoal {
            arm: ArmId(0),
            component: Some(ComponentId(1)),
            energy: chosen.sub_goal.energy,
            holding: false,
        };
        let kept = p.tick(&input(&above, Some(&mine)));
        assert_eq!(kept.sub_goal.phase, Phase::Descend);
        assert!(
            (kept.sub_goal.energy - descending).abs() < 1e-12,
            "committed: {} vs {descending}",
            kept.sub_goal.energy
        );
        // Closing on it (P = 1): f = g, times the repeat cost.
        let touching = hand(0.4, 0.3, 0.021);
        let closing = p.tick(&input(&touching, Some(&mine)));
        assert_eq!(closing.sub_goal.phase, Phase::Grasp);
        assert!(
            (closing.sub_goal.energy - 4.0).abs() < 1e-12,
            "{}",
            closing.sub_goal.energy
        );
        assert!((p.tick(&input(&touching, None)).sub_goal.energy - 4.0).abs() < 1e-12);
        // Carrying it (in contact): the same, g times the repeat cost.
        let held = ComponentView {
            held_by: Some(ArmId(0)),
            ..part
        };
        let carrying = p.tick(&TickInput {
            hand: &HandView {
                gripper_closed: true,
                ..touching
            },
            components: std::slice::from_ref(&held),
            ..input(&touching, Some(&mine))
        });
        assert_eq!(carrying.sub_goal.phase, Phase::Carry);
        assert!(
            (carrying.sub_goal.energy - 4.0).abs() < 1e-12,
            "{}",
            carrying.sub_goal.energy
        );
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
    fn selected_energy_is_the_least_of_the_candidates_worked_by_hand() {
        // Part t (t = 0..5) at (0.1t, 0.05t, 0.021) with yaw 0.3t, its goal
        // at (−0.2, 0.1t, 0.021) with yaw 0; the hand at (0.1, −0.2, 0.2),
        // yaw 0. Features (x, y, z, sin ψ, cos ψ); g = ‖c̃ − c̃*‖²
        // (eq:goal), d² = ‖h̃ − c̃‖², f = g·exp(d²/σ²), σ² = 1 m²:
        //   t = 0: g = 0.2² = 0.04,
        //          d² = 0.1² + 0.2² + 0.179² = 0.082041, f = 0.04342;
        //   t = 1: g = 0.3² + 0.05² + 2(1 − cos 0.3) = 0.18183,
        //          d² = 0.25² + 0.179² + 2(1 − cos 0.3) = 0.18387, f = 0.2185;
        //   t = 2..5: f = 0.840, 2.66, 7.95, 22.9.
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
        assert_eq!(out.sub_goal.component, Some(ComponentId(0)));
        let least = 0.04 * 0.082_041_f64.exp();
        assert!((least - 0.043_420_012_577).abs() < 1e-11);
        assert!((out.sub_goal.energy - least).abs() < 1e-12);
        // Part 0 placed: part 1 is next, at its own energy.
        let placed = view(
            0,
            table_pose(-0.2, 0.0, 0.021, 0.0),
            table_pose(-0.2, 0.0, 0.021, 0.0),
            None,
        );
        let mut rest = comps.clone();
        rest[0] = placed;
        let out = tick(&p, &h, &rest, &[]);
        assert_eq!(out.sub_goal.component, Some(ComponentId(1)));
        let one_minus_cos = 1.0 - 0.3f64.cos();
        let g1 = 0.09 + 0.0025 + 2.0 * one_minus_cos;
        let d1 = 0.0625 + 0.032_041 + 2.0 * one_minus_cos;
        assert!((g1 * d1.exp() - 0.218_530_114).abs() < 1e-9);
        assert!((out.sub_goal.energy - g1 * d1.exp()).abs() < 1e-12);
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
            // The paper's energy worked from the raw poses, not through the
            // planner's functions: features (x, y, z, sin ψ, cos ψ), every
            // part and goal at z = 0.021, every goal at yaw 0, so
            // g = Δx² + Δy² + sin²ψ + (cos ψ − 1)² (eq:goal); out of
            // contact f = g·exp(d²/σ²), in contact (d² < ε) f = g; only parts
            // with g > ε_g are candidates (eq:cost).
            let (hx, hy, hz) = (h.pose.translation.x, h.pose.translation.y, h.pose.translation.z);
            let hyaw = h.pose.rotation.euler_angles().2;
            let expected = parts
                .iter()
                .enumerate()
                .filter_map(|(i, (xy, yaw, goal))| {
                    let g = (xy[0] - goal[0]).powi(2)
                        + (xy[1] - goal[1]).powi(2)
                        + yaw.sin().powi(2)
                        + (yaw.cos() - 1.0).powi(2);
                    let d2 = (hx - xy[0]).powi(2)
                        + (hy - xy[1]).powi(2)
                        + (hz - 0.021).powi(2)
                        + (hyaw.sin() - yaw.sin()).powi(2)
                        + (hyaw.cos() - yaw.cos()).powi(2);
                    let f = if d2 < params.contact_threshold {
                        g
                    } else {
                        g * (d2 / params.contact_scale).exp()
                    };
                    (g > params.goal_threshold)
                        .then(|| (ComponentId(u16::try_from(i).unwrap_or(u16::MAX)), f))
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
    }
}
