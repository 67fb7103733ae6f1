//! The `world-state` process: the shared picture of the components (poses
//! from tag-filter, goals, goal loss, placed flags, who holds what),
//! published as one consistent snapshot with a sequence number, plus
//! assembly progress. It also holds a latch of the cell's e-stop
//! ([`bus::EStopLatch`]), so the e-stop outlives any one arm.

use std::collections::VecDeque;
use std::path::PathBuf;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{
    ComponentPoses, EStopLatch, HandStateMsg, Node, Progress, Queue, Role, SnapshotComponent,
    WirePose, WorldSnapshot,
};
use clap::Parser;
use nalgebra::Isometry3;

use crate::feature::{goal_loss, pose_feature};
use crate::grasp::GraspAxis;
use crate::model::ArmId;
use crate::scenario::Scenario;

/// world-state: the shared picture of the components.
#[derive(Debug, Parser)]
#[command(name = "world-state", version, about)]
pub struct Args {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// A recorded goal set (`bgbg goals record`) replacing the scenario's goals.
    #[arg(long)]
    pub goals: Option<PathBuf>,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// How long measured hand poses are kept to line perception up with the
/// hand that produced it, µs (perception lags the hand by its latency plus
/// filtering: tens of milliseconds).
const HAND_HISTORY_US: u64 = 2_000_000;
/// Upper bound on the hand poses kept per arm, whatever their rate.
const HAND_HISTORY_MAX: usize = 8192;

/// A perceived component: filtered pose, stale flag, and the stamp of the
/// detection it comes from, µs.
#[derive(Debug, Clone, Copy)]
struct Perceived {
    pose: Isometry3<f64>,
    stale: bool,
    seen_us: u64,
}

/// The world picture, free of I/O.
#[derive(Debug, Clone)]
pub struct WorldModel {
    scenario: Scenario,
    poses: Vec<Option<Perceived>>,
    hands: Vec<Option<(Isometry3<f64>, bool)>>,
    /// Recent measured hand poses per arm, stamped, oldest first.
    hand_history: Vec<VecDeque<(u64, Isometry3<f64>)>>,
    held_by: Vec<Option<ArmId>>,
    /// Pose of a held component in its hand's frame, taken from perception
    /// at the grasp (hand and part still, so the estimate is unbiased).
    grasp_offset: Vec<Option<Isometry3<f64>>>,
    /// Stamp of the hand state that inferred each grasp, µs.
    grasped_at_us: Vec<u64>,
    /// Where a part was let go of (its hand's pose times the grasp offset)
    /// and the stamp of the hand state that opened, µs: its estimate until
    /// the camera has seen it since (see [`WorldModel::estimate`]).
    released: Vec<Option<(Isometry3<f64>, u64)>>,
    /// Per arm: its gripper is closed and may hold a part this model has
    /// not matched yet (see [`WorldModel::on_hand`]).
    grasp_unresolved: Vec<bool>,
    placed_by: Vec<u32>,
    max_total: f64,
    grasp_threshold: f64,
}

impl WorldModel {
    /// An empty picture of `scenario` (nothing seen yet).
    #[must_use]
    pub fn new(scenario: Scenario) -> Self {
        let n = scenario.components.len();
        let arms = scenario.arms.len();
        // Perceived poses are noisy: accept a grasp a little farther out
        // than the simulated gripper does.
        let grasp_threshold = scenario.sim.grasp_threshold * 4.0;
        Self {
            scenario,
            poses: vec![None; n],
            hands: vec![None; arms],
            hand_history: vec![VecDeque::new(); arms],
            held_by: vec![None; n],
            grasp_offset: vec![None; n],
            grasped_at_us: vec![0; n],
            released: vec![None; n],
            grasp_unresolved: vec![false; arms],
            placed_by: vec![0; arms],
            max_total: 0.0,
            grasp_threshold,
        }
    }

    /// Filtered poses from tag-filter. Unknown ids are ignored and counted
    /// by the caller. A held part the camera sees away from where its hand
    /// had it *when the camera saw it* slipped out: farther than twice
    /// `sim.slip_distance` from it.
    pub fn on_components(&mut self, msg: &ComponentPoses) -> usize {
        let mut unknown = 0;
        for c in &msg.components {
            let Some(slot) = self.poses.get_mut(usize::from(c.id)) else {
                unknown += 1;
                continue;
            };
            if let Ok(pose) = c.pose.to_isometry("component") {
                *slot = Some(Perceived {
                    pose,
                    stale: c.stale,
                    seen_us: c.last_seen_us,
                });
                let i = usize::from(c.id);
                if self.released[i].is_some_and(|(_, at)| c.last_seen_us >= at) {
                    self.released[i] = None;
                }
            }
        }
        for i in 0..self.held_by.len() {
            if self.slipped(i) {
                self.held_by[i] = None;
                self.grasp_offset[i] = None;
            }
        }
        unknown
    }

    /// Whether held component `i` no longer moves with its closed gripper:
    /// the camera sees it more than twice `sim.slip_distance` from where
    /// the hand carried it at the detection's stamp. Comparing against the
    /// hand *now* instead would read perception latency as a slip: at
    /// 0.5 m/s and `--speed 10`, 20 ms of lag on a loaded machine is 0.1 m,
    /// and carried parts were dropped in mid-air. Undecided (false) for a
    /// detection from before the grasp, or when the hand history does not
    /// reach back to it.
    fn slipped(&self, i: usize) -> bool {
        let (Some(arm), Some(offset), Some(seen)) =
            (self.held_by[i], self.grasp_offset[i], self.poses[i])
        else {
            return false;
        };
        if seen.seen_us < self.grasped_at_us[i] {
            // Seen before the grasp: says nothing about the carry.
            return false;
        }
        let Some(hand) = self.hand_at(arm, seen.seen_us) else {
            return false;
        };
        let carried = hand * offset;
        (seen.pose.translation.vector - carried.translation.vector).norm()
            > 2.0 * self.scenario.sim.slip_distance
    }

    /// The measured pose of `arm`'s hand at `stamp_us`: the last one
    /// measured at or before it (the newest if the stamp is newer than all);
    /// `None` when the history does not reach back that far.
    fn hand_at(&self, arm: ArmId, stamp_us: u64) -> Option<Isometry3<f64>> {
        let history = self.hand_history.get(usize::from(arm.0))?;
        history
            .iter()
            .rev()
            .find(|(t, _)| *t <= stamp_us)
            .map(|(_, pose)| *pose)
    }

    /// The best estimate of component `i`'s pose and whether its
    /// perception is stale. A held part moves rigidly with its hand, so its
    /// pose is the hand's measured pose times the grasp offset: fresh at the
    /// hand-state rate, where the camera path lags by frames and filtering.
    /// Planning a carry on a lagging pose is a delayed feedback loop that
    /// went unstable on a loaded machine (parts spun and were flung off the
    /// table); the hand-derived pose removes the delay from the loop.
    /// Free parts: the filtered perceived pose; for a part just let go of,
    /// the pose it had in the hand until the camera has seen it since the
    /// release. What the camera saw before then is where the carry was a
    /// perception delay ago (half a second in a cell perceiving from
    /// rendered frames): switching to it at once moved a part placed to the
    /// release threshold centimetres off its goal, and its arm took it and
    /// placed it again, over and over.
    fn estimate(&self, i: usize) -> Option<(Isometry3<f64>, bool)> {
        let Perceived {
            pose: perceived,
            stale,
            seen_us,
        } = self.poses[i]?;
        let held = self.held_by[i]
            .and_then(|arm| self.hands.get(usize::from(arm.0)).copied().flatten())
            .zip(self.grasp_offset[i])
            .map(|((hand, _), offset)| hand * offset);
        let let_go = self.released[i]
            .filter(|(_, at)| seen_us < *at)
            .map(|(pose, _)| pose);
        Some((held.or(let_go).unwrap_or(perceived), stale))
    }

    fn goal_loss_of(&self, i: usize) -> Option<f64> {
        let (pose, _) = self.estimate(i)?;
        Some(goal_loss(
            &pose_feature(&pose),
            &self.scenario.components[i].goal_feature(),
        ))
    }

    /// Mark the free component nearest to `arm`'s closed gripper (within
    /// the grasp threshold) as held by it, grasped at `stamp_us`; whether
    /// one was. `deferred`: the closing happened earlier, so each part is
    /// compared with the hand where it was when the camera saw the part,
    /// and the grasp dates from that detection.
    fn infer_grasp(&mut self, arm: ArmId, stamp_us: u64, deferred: bool) -> bool {
        let Some((now, _)) = self.hands[usize::from(arm.0)] else {
            return false;
        };
        let hand_when = |p: &Perceived| {
            if deferred {
                self.hand_at(arm, p.seen_us).unwrap_or(now)
            } else {
                now
            }
        };
        let nearest = (0..self.poses.len())
            .filter(|&i| self.held_by[i].is_none())
            .filter_map(|i| {
                let p = self.poses[i]?;
                let hand = hand_when(&p);
                // Anywhere along the part's grasp axis, as the gripper closes.
                let axis = GraspAxis::of(&self.scenario.components[i].half_extents());
                let d2 = axis.distance_sq(&p.pose, &hand);
                (d2 < self.grasp_threshold).then_some((i, d2, hand.inverse() * p.pose, p.seen_us))
            })
            .min_by(|x, y| x.1.total_cmp(&y.1));
        let Some((i, _, offset, seen_us)) = nearest else {
            return false;
        };
        self.held_by[i] = Some(arm);
        self.grasp_offset[i] = Some(offset);
        self.released[i] = None;
        self.grasped_at_us[i] = if deferred { seen_us } else { stamp_us };
        true
    }

    /// A hand state from a bridge, measured at `stamp_us`: infers grasps
    /// (gripper closing next to a free component) and releases (gripper
    /// opening).
    pub fn on_hand(&mut self, arm: ArmId, pose: Isometry3<f64>, closed: bool, stamp_us: u64) {
        let a = usize::from(arm.0);
        if a >= self.hands.len() {
            return;
        }
        let history = &mut self.hand_history[a];
        if history.back().is_some_and(|(t, _)| *t > stamp_us) {
            // A bridge restarted or its clock stepped back: start over.
            history.clear();
        }
        history.push_back((stamp_us, pose));
        while history.len() > HAND_HISTORY_MAX
            || history
                .front()
                .is_some_and(|(t, _)| stamp_us - t > HAND_HISTORY_US)
        {
            history.pop_front();
        }
        let seen_before = self.hands[a].is_some();
        let was_closed = self.hands[a].is_some_and(|(_, c)| c);
        self.hands[a] = Some((pose, closed));
        if closed && !was_closed {
            let grasped = self.infer_grasp(arm, stamp_us, false);
            // A closing this model did not witness (it started, or
            // restarted, with the gripper already closed), or one it saw
            // with nothing perceived yet: the gripper may hold a part, and
            // the grasp is inferred once perception shows one in it.
            // Without this, a world-state restarted while an arm carried a
            // part left that arm closed on a part nobody knew it held, in
            // the grasp phase for good.
            self.grasp_unresolved[a] =
                !grasped && (!seen_before || self.poses.iter().all(Option::is_none));
        } else if closed && self.grasp_unresolved[a] {
            self.grasp_unresolved[a] = !self.infer_grasp(arm, stamp_us, true);
        } else if !closed {
            self.grasp_unresolved[a] = false;
            for i in 0..self.held_by.len() {
                if self.held_by[i] == Some(arm) {
                    if self
                        .goal_loss_of(i)
                        .is_some_and(|g| g <= self.scenario.planner.goal_threshold)
                    {
                        self.placed_by[a] += 1;
                    }
                    self.released[i] = self.grasp_offset[i].map(|offset| (pose * offset, stamp_us));
                    self.held_by[i] = None;
                    self.grasp_offset[i] = None;
                }
            }
        }
    }

    /// The consistent snapshot. Components never seen are reported at their
    /// goal pose but stale, so agents hold still until perception reports.
    pub fn snapshot(&mut self, seq: u64, stamp_us: u64) -> WorldSnapshot {
        let eps_g = self.scenario.planner.goal_threshold;
        let components: Vec<SnapshotComponent> = self
            .scenario
            .components
            .iter()
            .enumerate()
            .map(|(i, spec)| {
                let (pose, stale) = self.estimate(i).unwrap_or((spec.goal, true));
                let g = goal_loss(&pose_feature(&pose), &spec.goal_feature());
                SnapshotComponent {
                    id: spec.id.0,
                    pose: WirePose::from_isometry(&pose),
                    goal: WirePose::from_isometry(&spec.goal),
                    goal_loss: g,
                    placed: g <= eps_g,
                    held_by: self.held_by[i].map(|a| a.0),
                    stale,
                }
            })
            .collect();
        let total: f64 = components
            .iter()
            .filter(|c| !c.stale)
            .map(|c| c.goal_loss)
            .sum();
        self.max_total = self.max_total.max(total);
        WorldSnapshot {
            seq,
            stamp_us,
            components,
        }
    }

    /// Progress of the last snapshot.
    #[must_use]
    pub fn progress(&self, snapshot: &WorldSnapshot) -> Progress {
        let total: f64 = snapshot.components.iter().map(|c| c.goal_loss).sum();
        let placed = snapshot
            .components
            .iter()
            .filter(|c| c.placed && !c.stale)
            .count();
        let all = snapshot.components.len();
        Progress {
            seq: snapshot.seq,
            stamp_us: snapshot.stamp_us,
            placed: u32::try_from(placed).unwrap_or(u32::MAX),
            total: u32::try_from(all).unwrap_or(u32::MAX),
            normalised_loss: crate::normalised_loss(total, self.max_total),
            assembled: placed == all && snapshot.components.iter().all(|c| c.held_by.is_none()),
        }
    }

    /// Components each arm released at their goal.
    #[must_use]
    pub fn placed_by(&self) -> &[u32] {
        &self.placed_by
    }

    /// Current pose estimates (for recording goal sets).
    #[must_use]
    pub fn poses(&self) -> Vec<(usize, Isometry3<f64>)> {
        self.poses
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.map(|p| (i, p.pose)))
            .collect()
    }
}

/// Run the world-state process.
///
/// # Errors
/// Bad scenario or goal set, or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(goals) = &args.goals {
        let n = crate::goals::apply(goals, &mut scenario)?;
        tracing::info!("loaded {n} goals from {}", goals.display());
    }
    let arm_names: Vec<String> = scenario.arms.iter().map(|a| a.name.clone()).collect();
    let mut model = WorldModel::new(scenario.clone());
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::WorldState, "main")
        .await
        .context("joining the bus")?;
    // The cell's speed, for tools that turn stamps into simulated time (`bgbg view`).
    node.set_field("speed", serde_json::json!(args.bus.speed));
    // The cell's e-stop, held here too so that it outlives any one arm (an
    // agent restarted while it is engaged starts engaged); the status field
    // `estop` shows it. world-state itself moves nothing: it goes on
    // publishing its picture.
    let _estop = EStopLatch::open(&node)
        .await
        .context("latching the e-stop")?;
    let poses_sub = node
        .subscriber::<ComponentPoses>(keys.tags_components(), Queue::Latest(1))
        .await?;
    let hands_sub = node
        .subscriber::<HandStateMsg>(keys.all_arm_states(), Queue::Fifo(1024))
        .await?;
    let snapshot_pub = node
        .publisher::<WorldSnapshot>(keys.world_snapshot())
        .await?;
    let progress_pub = node.publisher::<Progress>(keys.world_progress()).await?;
    let mut interval = tokio::time::interval(args.bus.period(scenario.runtime.snapshot_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let input_stale_us = scenario.runtime.input_stale_ms * 1000;
    let mut last_poses_us = 0u64;
    let mut seq = 0u64;
    tracing::info!(
        components = scenario.components.len(),
        "world state running"
    );
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = interval.tick() => {}
        }
        for state in hands_sub.drain() {
            let Ok(pose) = state.pose.to_isometry("hand") else {
                continue;
            };
            if usize::from(state.arm) >= arm_names.len() {
                node.count("unknown_arm");
                continue;
            }
            model.on_hand(ArmId(state.arm), pose, state.gripper_closed, state.stamp_us);
        }
        if let Some(msg) = poses_sub.try_recv() {
            last_poses_us = msg.stamp_us;
            for _ in 0..model.on_components(&msg) {
                node.count("unknown_component");
            }
        }
        seq += 1;
        let now = bus::now_us();
        let mut snapshot = model.snapshot(seq, now);
        if now.saturating_sub(last_poses_us) > input_stale_us {
            // Perception is silent: everything is stale, agents hold.
            for c in &mut snapshot.components {
                c.stale = true;
            }
        }
        let progress = model.progress(&snapshot);
        if let Err(e) = snapshot_pub.put(&snapshot).await {
            node.set_error(format!("publish snapshot: {e}"));
        }
        if let Err(e) = progress_pub.put(&progress).await {
            node.set_error(format!("publish progress: {e}"));
        }
        node.set_field("seq", serde_json::json!(seq));
        node.set_field("placed", serde_json::json!(progress.placed));
        node.set_field(
            "normalised_loss",
            serde_json::json!(progress.normalised_loss),
        );
        node.set_field("assembled", serde_json::json!(progress.assembled));
        let per_arm: serde_json::Map<String, serde_json::Value> = arm_names
            .iter()
            .zip(model.placed_by())
            .map(|(n, c)| (n.clone(), serde_json::json!(c)))
            .collect();
        node.set_field("placed_by_arm", serde_json::Value::Object(per_arm));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::feature::table_pose;
    use bus::ComponentPose;
    use nalgebra::Translation3;

    fn scenario() -> Scenario {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/handover.toml");
        Scenario::load(std::path::Path::new(path)).expect("shipped scenario")
    }

    /// Perception of the parts in `at`, detected at `seen_us`.
    fn poses(model: &mut WorldModel, at: &[(u16, Isometry3<f64>)], seen_us: u64) {
        let msg = ComponentPoses {
            seq: 1,
            stamp_us: seen_us,
            components: at
                .iter()
                .map(|(id, p)| ComponentPose {
                    id: *id,
                    pose: WirePose::from_isometry(p),
                    last_seen_us: seen_us,
                    stale: false,
                })
                .collect(),
        };
        model.on_components(&msg);
    }

    #[test]
    fn a_gripper_closing_along_a_beam_away_from_its_centre_is_inferred_to_hold_it() {
        let s = scenario();
        let axis = crate::grasp::GraspAxis::of(&s.components[0].half_extents());
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        poses(
            &mut m,
            &[(0, beam), (1, table_pose(0.7, -0.4, 0.021, 0.0))],
            10,
        );
        // Past the end of its grasp axis by 8 cm: nothing.
        let past = axis.half_length + 0.08;
        m.on_hand(ArmId(0), beam * Translation3::new(past, 0.0, 0.0), true, 20);
        assert_eq!(m.snapshot(1, 1).components[0].held_by, None);
        m.on_hand(ArmId(0), beam, false, 30);
        // Near its end, on the axis: held, with that offset, so carrying it
        // is no slip.
        let near_end = beam * Translation3::new(axis.half_length - 0.01, 0.0, 0.0);
        m.on_hand(ArmId(0), near_end, true, 40);
        assert_eq!(m.snapshot(2, 2).components[0].held_by, Some(0));
        let moved = table_pose(-0.5, 0.1, 0.2, 0.0);
        m.on_hand(ArmId(0), moved, true, 50);
        poses(&mut m, &[(0, moved * near_end.inverse() * beam)], 50);
        assert_eq!(m.snapshot(3, 3).components[0].held_by, Some(0));
    }

    #[test]
    fn grasps_are_inferred_from_a_gripper_closing_next_to_a_part_and_releases_count_placements() {
        let s = scenario();
        let goal = s.components[0].goal;
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        poses(
            &mut m,
            &[(0, beam), (1, table_pose(0.7, -0.4, 0.021, 0.0))],
            10,
        );
        // Closing far away grasps nothing.
        m.on_hand(ArmId(0), table_pose(0.0, 0.0, 0.3, 0.0), true, 20);
        assert!(m
            .snapshot(1, 1)
            .components
            .iter()
            .all(|c| c.held_by.is_none()));
        m.on_hand(ArmId(0), table_pose(0.0, 0.0, 0.3, 0.0), false, 30);
        // Closing on the beam grasps it.
        m.on_hand(ArmId(0), beam, true, 40);
        assert_eq!(m.snapshot(2, 2).components[0].held_by, Some(0));
        // Carried to its goal and let go: placed, counted for the arm.
        m.on_hand(ArmId(0), goal, true, 50);
        poses(&mut m, &[(0, goal)], 50);
        m.on_hand(ArmId(0), goal, false, 60);
        let snap = m.snapshot(3, 3);
        assert!(snap.components[0].placed && snap.components[0].held_by.is_none());
        assert_eq!(m.placed_by(), &[1, 0]);
    }

    #[test]
    fn a_held_part_follows_its_hand_not_the_lagging_camera() {
        let s = scenario();
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        poses(&mut m, &[(0, beam)], 10);
        let hand = table_pose(-0.8, 0.2, 0.03, 0.5);
        m.on_hand(ArmId(0), hand, true, 20);
        // The hand carries it 2 cm and turns it; the camera has not caught up.
        let moved = table_pose(-0.78, 0.2, 0.03, 0.6);
        m.on_hand(ArmId(0), moved, true, 30);
        let snap = m.snapshot(1, 1);
        let c = &snap.components[0];
        assert_eq!(c.held_by, Some(0));
        let expected = moved * (hand.inverse() * beam);
        let got = c.pose.to_isometry("pose").expect("finite");
        assert!((got.translation.vector - expected.translation.vector).norm() < 1e-9);
        assert!(got.rotation.angle_to(&expected.rotation) < 1e-9);
        // Let go of: where the hand had it, while the camera still shows
        // the carry from before the release (the last detection is from
        // stamp 10, the gripper opened at 40) ...
        m.on_hand(ArmId(0), moved, false, 40);
        let pose_of = |m: &mut WorldModel| {
            m.snapshot(2, 2).components[0]
                .pose
                .to_isometry("pose")
                .expect("finite")
        };
        let got = pose_of(&mut m);
        assert!((got.translation.vector - expected.translation.vector).norm() < 1e-9);
        poses(&mut m, &[(0, beam)], 39);
        let got = pose_of(&mut m);
        assert!((got.translation.vector - expected.translation.vector).norm() < 1e-9);
        // ... then perception rules again, from its first detection at or
        // after the release.
        let settled = table_pose(-0.781, 0.2, 0.021, 0.6);
        poses(&mut m, &[(0, settled)], 40);
        let got = pose_of(&mut m);
        assert!((got.translation.vector - settled.translation.vector).norm() < 1e-9);
        poses(&mut m, &[(0, beam)], 30);
        let got = pose_of(&mut m);
        assert!(
            (got.translation.vector - beam.translation.vector).norm() < 1e-9,
            "once perception has seen it, it is perception's"
        );
    }

    #[test]
    fn a_part_left_behind_by_a_closed_gripper_is_no_longer_held() {
        let s = scenario();
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        poses(&mut m, &[(0, beam)], 10);
        m.on_hand(ArmId(0), beam, true, 20);
        assert_eq!(m.snapshot(1, 1).components[0].held_by, Some(0));
        // The hand moved on 0.4 m; the camera, after the move, still sees
        // the part where it was.
        m.on_hand(ArmId(0), table_pose(-0.4, 0.2, 0.021, 0.5), true, 30);
        poses(&mut m, &[(0, beam)], 35);
        assert_eq!(m.snapshot(2, 2).components[0].held_by, None, "slipped");
    }

    #[test]
    fn a_carried_part_seen_late_by_the_camera_has_not_slipped() {
        // A 0.5 m/s carry seen through 0.3 s of perception latency: the
        // camera's pose is 0.15 m behind the hand now, but exactly where the
        // hand had it when the camera saw it.
        let s = scenario();
        let slip = s.sim.slip_distance;
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        poses(&mut m, &[(0, beam)], 0);
        m.on_hand(ArmId(0), beam, true, 1_000);
        let offset = beam.inverse() * beam;
        let at = |t_us: u64| {
            let x = -0.8 + 0.5 * (t_us.saturating_sub(1_000) as f64 / 1e6);
            table_pose(x, 0.2, 0.021, 0.5)
        };
        for k in 1..=100u64 {
            let now = 1_000 + k * 10_000;
            m.on_hand(ArmId(0), at(now), true, now);
            if now >= 301_000 {
                let seen = now - 300_000;
                poses(&mut m, &[(0, at(seen) * offset)], seen);
                let lag = (at(now).translation.vector - at(seen).translation.vector).norm();
                assert!(
                    lag > 2.0 * slip,
                    "the test must lag more than the slip distance"
                );
                assert_eq!(
                    m.snapshot(k, now).components[0].held_by,
                    Some(0),
                    "at {now} µs"
                );
            }
        }
        // Seen late *and* away from where the hand had it: a slip.
        let now = 1_000 + 101 * 10_000;
        m.on_hand(ArmId(0), at(now), true, now);
        let seen = now - 300_000;
        poses(&mut m, &[(0, table_pose(-0.8, 0.5, 0.021, 0.5))], seen);
        assert_eq!(m.snapshot(200, now).components[0].held_by, None);
    }

    #[test]
    fn a_grasp_this_model_did_not_see_is_inferred_once_perception_shows_the_part_in_the_hand() {
        // world-state (re)started while the arm carried a part: the first
        // hand state is already closed, and no pose is known yet.
        let s = scenario();
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        m.on_hand(ArmId(0), beam, true, 10);
        assert_eq!(m.snapshot(1, 1).components[0].held_by, None);
        poses(
            &mut m,
            &[(0, beam), (1, table_pose(0.7, -0.4, 0.021, 0.0))],
            15,
        );
        m.on_hand(ArmId(0), beam, true, 20);
        assert_eq!(m.snapshot(2, 2).components[0].held_by, Some(0));
        assert_eq!(m.snapshot(3, 3).components[1].held_by, None);
    }

    #[test]
    fn a_gripper_seen_closing_on_nothing_does_not_pick_parts_up_later() {
        let s = scenario();
        let mut m = WorldModel::new(s);
        let beam = table_pose(-0.8, 0.2, 0.021, 0.5);
        poses(&mut m, &[(0, beam)], 5);
        m.on_hand(ArmId(0), table_pose(0.0, 0.0, 0.3, 0.0), false, 10);
        // A missed grasp: closed far from the beam, then passing over it.
        m.on_hand(ArmId(0), table_pose(0.0, 0.0, 0.3, 0.0), true, 20);
        m.on_hand(ArmId(0), beam, true, 30);
        assert_eq!(m.snapshot(1, 1).components[0].held_by, None);
    }

    #[test]
    fn unseen_components_are_stale_and_unknown_ids_are_reported() {
        let mut m = WorldModel::new(scenario());
        let snap = m.snapshot(1, 1);
        assert!(snap.components.iter().all(|c| c.stale));
        assert!(!m.progress(&snap).assembled);
        let unknown = m.on_components(&ComponentPoses {
            seq: 1,
            stamp_us: 1,
            components: vec![ComponentPose {
                id: 99,
                pose: WirePose::from_isometry(&table_pose(0.0, 0.0, 0.0, 0.0)),
                last_seen_us: 1,
                stale: false,
            }],
        });
        assert_eq!(unknown, 1);
    }
}
