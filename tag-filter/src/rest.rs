//! Which parts rest, and at what heights they can: the support prior
//! ([`TablePrior::Supported`]) for parts no hand holds.
//!
//! A 20-pixel tag's depth is its weakest coordinate: in the simulated
//! square seen from 1.5 m the flat solution put resting parts 1-7 mm too
//! deep (too low on the table), and a hand descending to a pin's perceived
//! centre closed beside it; world-state, whose grasp test allows for
//! perception noise, took the empty gripper for a grasp, and the arm
//! "carried" a part that never moved, over and over (`docs/perception.md`).
//! A part at rest lies on the table or on another part (with gravity), or
//! where it was put (without: the simulator's default), so its height is
//! known up to which support; a carried part is anywhere. tag-filter cannot
//! tell the two apart from one image, but world-state knows what is held:
//! its snapshots say so, and this module keeps what they said.

use bus::WorldSnapshot;
use nalgebra::Isometry3;
use world_state::ComponentSpec;

use crate::bundle::TablePrior;

/// A part counts as held in a frame when a snapshot up to this long before
/// the frame's stamp said it was held, µs: snapshots come at the cell's
/// tick, and world-state infers a grasp from the gripper's closing, a
/// hand-state period or two after it.
pub const HELD_MARGIN_US: u64 = 200_000;

/// Largest distance of the flat solution's height from a support's for the
/// support to be taken, m (the flat solution's depth error on 20-pixel tags
/// is up to 7 mm; a carried part passes supports by more, and the prior's
/// image test rejects a height the corners disagree with).
pub const SUPPORT_WITHIN: f64 = 0.015;

/// The last time world-state said each part was held.
#[derive(Debug, Clone, Default)]
pub struct Holds {
    /// Per component id: the newest snapshot stamp at which it was held,
    /// µs; `None` if never.
    last_held_us: Vec<Option<u64>>,
    /// Snapshot stamps seen, newest, µs; `None` before the first.
    newest_us: Option<u64>,
    /// Per component id: its pose in the newest snapshot if a hand held it
    /// there (world-state's, from the hand), else `None`.
    carried: Vec<Option<Isometry3<f64>>>,
}

impl Holds {
    /// Take in one snapshot. Ids beyond `components` are ignored (a
    /// snapshot of another scenario is the caller's to reject).
    pub fn on_snapshot(&mut self, snapshot: &WorldSnapshot, components: usize) {
        if self.last_held_us.len() < components {
            self.last_held_us.resize(components, None);
            self.carried.resize(components, None);
        }
        if self.newest_us.is_none_or(|t| snapshot.stamp_us >= t) {
            self.carried.fill(None);
            for c in snapshot.components.iter().filter(|c| c.held_by.is_some()) {
                if let Some(slot) = self.carried.get_mut(usize::from(c.id)) {
                    *slot = c.pose.to_isometry("pose").ok();
                }
            }
        }
        for c in &snapshot.components {
            if c.held_by.is_some() {
                if let Some(slot) = self.last_held_us.get_mut(usize::from(c.id)) {
                    *slot = Some(slot.map_or(snapshot.stamp_us, |t| t.max(snapshot.stamp_us)));
                }
            }
        }
        self.newest_us = Some(
            self.newest_us
                .map_or(snapshot.stamp_us, |t| t.max(snapshot.stamp_us)),
        );
    }

    /// Where world-state's newest snapshot has part `id` if a hand holds it
    /// there: where tracking looks for a carried part (`crate::track`).
    #[must_use]
    pub fn carried(&self, id: usize) -> Option<Isometry3<f64>> {
        self.carried.get(id).copied().flatten()
    }

    /// Whether a snapshot said part `id` was held at or after `since_us −
    /// HELD_MARGIN_US`: a hand may have moved it since then, so the filter
    /// does not gate its next estimate (`crate::filter::Gate`). `false`
    /// without snapshots (nothing moves a part then but a push).
    #[must_use]
    pub fn held_since(&self, id: usize, since_us: u64) -> bool {
        self.last_held_us
            .get(id)
            .copied()
            .flatten()
            .is_some_and(|held| held.saturating_add(HELD_MARGIN_US) >= since_us)
    }

    /// Whether part `id` rested from shortly before `frame_us` until the
    /// newest snapshot: no snapshot since `frame_us − HELD_MARGIN_US` said
    /// it was held. Unknown (no snapshot yet, or none since the frame) is
    /// not resting: the support prior is an assumption, and without
    /// world-state's word tag-filter does not make it.
    #[must_use]
    pub fn rested(&self, id: usize, frame_us: u64) -> bool {
        let Some(newest) = self.newest_us else {
            return false;
        };
        if newest < frame_us {
            return false;
        }
        match self.last_held_us.get(id).copied().flatten() {
            Some(held) => held.saturating_add(HELD_MARGIN_US) < frame_us,
            None => true,
        }
    }
}

/// The support prior of part `id` at rest: its origin's height at its own
/// goal, and with `gravity` also on the table or on top of every other part
/// where it is now (`poses`, by id; parts not perceived yet left out).
/// Without gravity (the simulator's default, as in the paper) a part stays
/// at the height it was put at, and every part starts and is put down at
/// its goal's height: the square's goals float 2 cm above the table, and a
/// "resting on the table" height 19 mm under a beam seen by one tag was the
/// nearer to its flat solution and was taken (a 1-tag depth is that poor).
/// A real table has gravity: its scenario says `sim.gravity = true`.
#[must_use]
pub fn support_prior(
    id: usize,
    components: &[ComponentSpec],
    poses: &[Option<Isometry3<f64>>],
    table_height: f64,
    gravity: bool,
) -> TablePrior {
    let Some(me) = components.get(id) else {
        return TablePrior::Flat;
    };
    let half = me.size.z / 2.0;
    let mut heights = vec![me.goal.translation.vector.z];
    if gravity {
        heights.push(table_height + half);
        heights.extend(
            components
                .iter()
                .enumerate()
                .filter(|(other, _)| *other != id)
                .filter_map(|(other, spec)| {
                    let pose = poses.get(other).copied().flatten()?;
                    Some(pose.translation.vector.z + spec.size.z / 2.0 + half)
                }),
        );
    }
    heights.retain(|h| h.is_finite());
    TablePrior::Supported {
        heights,
        within: SUPPORT_WITHIN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{SnapshotComponent, WirePose};
    use world_state::table_pose;

    fn snapshot(stamp_us: u64, held: &[Option<u16>]) -> WorldSnapshot {
        WorldSnapshot {
            seq: 1,
            stamp_us,
            components: held
                .iter()
                .enumerate()
                .map(|(i, h)| SnapshotComponent {
                    id: u16::try_from(i).expect("small"),
                    pose: WirePose::from_isometry(&Isometry3::identity()),
                    goal: WirePose::from_isometry(&Isometry3::identity()),
                    goal_loss: 0.0,
                    placed: false,
                    held_by: *h,
                    stale: false,
                })
                .collect(),
        }
    }

    #[test]
    fn a_carried_part_is_where_the_newest_snapshot_has_it_and_nowhere_once_let_go() {
        let mut holds = Holds::default();
        assert_eq!(holds.carried(1), None, "no word from world-state yet");
        let mut held = snapshot(2_000_000, &[None, Some(0)]);
        let at = table_pose(0.3, -0.1, 0.2, 0.5);
        held.components[1].pose = WirePose::from_isometry(&at);
        holds.on_snapshot(&held, 2);
        let got = holds.carried(1).expect("carried");
        assert!((got.to_homogeneous() - at.to_homogeneous()).norm() < 1e-9);
        assert_eq!(holds.carried(0), None, "not held");
        // An older snapshot arriving late changes nothing; a newer one
        // that has it let go clears it.
        holds.on_snapshot(&snapshot(1_000_000, &[None, None]), 2);
        assert!(holds.carried(1).is_some());
        holds.on_snapshot(&snapshot(3_000_000, &[None, None]), 2);
        assert_eq!(holds.carried(1), None);
        assert_eq!(holds.carried(7), None, "unknown id");
    }

    #[test]
    fn a_part_rests_in_a_frame_only_when_no_snapshot_around_or_after_it_said_held() {
        let mut holds = Holds::default();
        assert!(!holds.rested(0, 1_000_000), "no word from world-state yet");
        holds.on_snapshot(&snapshot(1_000_000, &[None, Some(1)]), 2);
        assert!(holds.rested(0, 900_000));
        assert!(!holds.rested(1, 900_000), "held");
        assert!(
            !holds.rested(0, 1_100_000),
            "a frame newer than every snapshot"
        );
        // Let go of at 1.0 s: frames from within the margin after it may
        // still show it in the hand.
        holds.on_snapshot(&snapshot(2_000_000, &[None, None]), 2);
        assert!(!holds.rested(1, 1_150_000));
        assert!(holds.rested(1, 1_250_000));
        // A snapshot out of order does not move the last hold back.
        holds.on_snapshot(&snapshot(500_000, &[None, Some(1)]), 2);
        assert!(holds.rested(1, 1_250_000));
        // Ids beyond the scenario are ignored.
        holds.on_snapshot(&snapshot(2_100_000, &[None, None, Some(0)]), 2);
        assert!(holds.rested(2, 2_000_000));
    }

    #[test]
    fn a_resting_part_lies_at_its_goals_height_and_with_gravity_on_the_table_or_another_part() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/square.toml");
        let s = world_state::Scenario::load(std::path::Path::new(path)).expect("square");
        let beam = table_pose(0.1, 0.2, 0.021, 0.0);
        let mut poses = vec![None; s.components.len()];
        poses[0] = Some(beam);
        let TablePrior::Supported { heights, within } =
            support_prior(1, &s.components, &poses, 0.0, true)
        else {
            panic!("supported");
        };
        assert_eq!(within, SUPPORT_WITHIN);
        let pin_half = s.components[1].size.z / 2.0;
        let beam_top = 0.021 + s.components[0].size.z / 2.0;
        for expected in [
            pin_half,
            s.components[1].goal.translation.vector.z,
            beam_top + pin_half,
        ] {
            assert!(
                heights.iter().any(|h| (h - expected).abs() < 1e-12),
                "{expected} in {heights:?}"
            );
        }
        assert_eq!(heights.len(), 3, "unperceived parts support nothing");
        assert_eq!(
            support_prior(99, &s.components, &poses, 0.0, true),
            TablePrior::Flat
        );
        // Without gravity a part stays where it was put: at its goal's
        // height, where every part starts.
        assert_eq!(
            support_prior(1, &s.components, &poses, 0.0, false),
            TablePrior::Supported {
                heights: vec![s.components[1].goal.translation.vector.z],
                within: SUPPORT_WITHIN,
            }
        );
    }
}
