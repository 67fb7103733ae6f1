//! The simulated table: cuboid components on a table plane, hands with
//! grippers, rigid carrying, and quasi-static pushing resolved with parry
//! contact queries.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use parry3d_f64::query;
use parry3d_f64::shape::Cuboid;
use world_state::{
    pose_feature, pose_is_finite, ArmId, ComponentId, ComponentSpec, ComponentState, GraspAxis,
    Scenario, SimParams,
};

/// Pushing iterations per sub-step before a motion counts as blocked.
const MAX_PUSH_ROUNDS: usize = 16;
/// Increments tried per direction when a part slides off sideways (each
/// `contact_slop`, at least 2 mm, so up to 0.6 m by default); a part that
/// cannot clear that way stays and the pushing motion is blocked.
const SIDEWAYS_STEPS: usize = 200;
/// Directions in the table plane tried for a sideways slide.
const SIDEWAYS_DIRECTIONS: usize = 16;

/// Sub-step `k` of `steps` from `start` to `target`: the position
/// interpolated, the rotation turned by slerp and renormalised (hand poses
/// are built on the last one sub-step after sub-step, and a quaternion that
/// drifted off unit length would read as a malformed pose); the last is
/// `target` itself.
fn between(
    start: &Isometry3<f64>,
    target: &Isometry3<f64>,
    k: usize,
    steps: usize,
) -> Isometry3<f64> {
    if k >= steps {
        return *target;
    }
    #[allow(clippy::cast_precision_loss)]
    let t = k as f64 / steps as f64;
    let mut rotation: UnitQuaternion<f64> = start.rotation.slerp(&target.rotation, t);
    rotation.renormalize();
    Isometry3::from_parts(
        start
            .translation
            .vector
            .lerp(&target.translation.vector, t)
            .into(),
        rotation,
    )
}

/// What the simulation refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// An arm id the table does not have.
    #[error("unknown arm {0}")]
    UnknownArm(ArmId),
    /// A component id the table does not have.
    #[error("unknown component {0}")]
    UnknownComponent(ComponentId),
    /// A pose with NaN, infinite or non-unit parts.
    #[error("pose is not finite")]
    NonFinitePose,
    /// The number of initial poses does not match the components.
    #[error("expected {expected} initial poses, got {got}")]
    PoseCount {
        /// Components in the scenario.
        expected: usize,
        /// Poses given.
        got: usize,
    },
    /// Two components overlap more than the contact slop.
    #[error("components {a} and {b} interpenetrate by {depth:.4} m")]
    Interpenetration {
        /// First component.
        a: String,
        /// Second component.
        b: String,
        /// Penetration depth, m.
        depth: f64,
    },
    /// The assembly itself is impossible: two goal poses overlap.
    #[error("the goal poses of `{a}` and `{b}` interpenetrate by {depth:.4} m (more than sim.contact_slop)")]
    GoalsOverlap {
        /// First component.
        a: String,
        /// Second component.
        b: String,
        /// Penetration depth, m.
        depth: f64,
    },
    /// No collision-free reachable initial pose was found.
    #[error("no collision-free, reachable initial pose for `{component}` after {tries} tries")]
    NoInitialPose {
        /// The component.
        component: String,
        /// Attempts made.
        tries: u32,
    },
    /// A disturbance could not be placed without unresolvable overlap.
    #[error("cannot put component {0} there: the overlap cannot be pushed apart")]
    Blocked(ComponentId),
}

/// One simulated hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimHand {
    /// Hand pose.
    pub pose: Isometry3<f64>,
    /// Gripper closed.
    pub gripper_closed: bool,
    /// The carried component and its pose in the hand frame.
    pub holding: Option<(ComponentId, Isometry3<f64>)>,
}

/// What happened to a hand in one [`Table::command`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotionReport {
    /// The gripper closed on a component this step.
    pub grasped: Option<ComponentId>,
    /// The gripper opened and let a component go this step.
    pub released: Option<ComponentId>,
    /// Components pushed by the carried one.
    pub pushes: u32,
    /// The motion stopped early against something that could not be pushed.
    pub blocked: bool,
    /// The carried part was held back more than `sim.slip_distance` and
    /// slipped out of the gripper.
    pub slipped: Option<ComponentId>,
    /// The gripper closed on a component another hand already holds: the
    /// simulator grants it (the part is then held by both, and moves with
    /// either hand), as a real gripper would. Planners must never cause it;
    /// the assembly and cell tests count it and require zero.
    pub contested: Option<ComponentId>,
}

/// The simulated world.
#[derive(Debug, Clone)]
pub struct Table {
    params: SimParams,
    specs: Vec<ComponentSpec>,
    shapes: Vec<Cuboid>,
    radii: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
    held_by: Vec<Option<ArmId>>,
    hands: Vec<SimHand>,
}

impl Table {
    /// A table with the scenario's components at `initial` poses and every
    /// hand at its home pose with the gripper open.
    ///
    /// # Errors
    /// When the poses are malformed or interpenetrate.
    pub fn new(scenario: &Scenario, initial: &[Isometry3<f64>]) -> Result<Self, SimError> {
        if initial.len() != scenario.components.len() {
            return Err(SimError::PoseCount {
                expected: scenario.components.len(),
                got: initial.len(),
            });
        }
        if !initial.iter().all(pose_is_finite) {
            return Err(SimError::NonFinitePose);
        }
        let shapes: Vec<Cuboid> = scenario
            .components
            .iter()
            .map(|c| Cuboid::new(c.half_extents()))
            .collect();
        let radii = shapes.iter().map(|s| s.half_extents.norm()).collect();
        let table = Self {
            params: scenario.sim,
            specs: scenario.components.clone(),
            shapes,
            radii,
            poses: initial.to_vec(),
            held_by: vec![None; initial.len()],
            hands: scenario
                .arms
                .iter()
                .map(|a| SimHand {
                    pose: a.home,
                    gripper_closed: false,
                    holding: None,
                })
                .collect(),
        };
        table.check_no_interpenetration()?;
        let mut table = table;
        table.settle();
        Ok(table)
    }

    /// Simulation parameters.
    #[must_use]
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// Component specs, indexed by id.
    #[must_use]
    pub fn specs(&self) -> &[ComponentSpec] {
        &self.specs
    }

    /// Current component poses, indexed by id.
    #[must_use]
    pub fn poses(&self) -> &[Isometry3<f64>] {
        &self.poses
    }

    /// Who holds what, indexed by component id.
    #[must_use]
    pub fn held_by(&self) -> &[Option<ArmId>] {
        &self.held_by
    }

    /// The hands, indexed by arm id.
    #[must_use]
    pub fn hands(&self) -> &[SimHand] {
        &self.hands
    }

    /// One hand.
    ///
    /// # Errors
    /// [`SimError::UnknownArm`].
    pub fn hand(&self, arm: ArmId) -> Result<&SimHand, SimError> {
        self.hands
            .get(usize::from(arm.0))
            .ok_or(SimError::UnknownArm(arm))
    }

    /// Live state of every component, written into `out` (reused buffer).
    pub fn component_states_into(&self, out: &mut Vec<ComponentState>) {
        out.clear();
        out.extend(self.specs.iter().map(|s| ComponentState {
            id: s.id,
            pose: self.poses[usize::from(s.id.0)],
            goal: s.goal,
            held_by: self.held_by[usize::from(s.id.0)],
        }));
    }

    /// Sum of the goal losses of all components, `Σ_n g(c̃_n)`.
    #[must_use]
    pub fn total_goal_loss(&self) -> f64 {
        self.specs
            .iter()
            .zip(&self.poses)
            .map(|(s, p)| world_state::goal_loss(&pose_feature(p), &s.goal_feature()))
            .sum()
    }

    /// Deepest overlap between any two components, m (0 when apart).
    #[must_use]
    pub fn max_penetration(&self) -> f64 {
        let mut worst: f64 = 0.0;
        for a in 0..self.poses.len() {
            for b in (a + 1)..self.poses.len() {
                worst = worst.max(self.penetration(a, b).map_or(0.0, |(d, _)| d));
            }
        }
        worst
    }

    fn check_no_interpenetration(&self) -> Result<(), SimError> {
        for a in 0..self.poses.len() {
            for b in (a + 1)..self.poses.len() {
                if let Some((depth, _)) = self.penetration(a, b) {
                    if depth > self.params.contact_slop + 1e-9 {
                        return Err(SimError::Interpenetration {
                            a: self.specs[a].name.clone(),
                            b: self.specs[b].name.clone(),
                            depth,
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Penetration depth of `a` and `b` (positive when overlapping) and the
    /// unit normal pointing from `a` toward `b`.
    fn penetration(&self, a: usize, b: usize) -> Option<(f64, Vector3<f64>)> {
        self.penetration_between(a, &self.poses[a], b, &self.poses[b])
    }

    fn penetration_between(
        &self,
        a: usize,
        pa: &Isometry3<f64>,
        b: usize,
        pb: &Isometry3<f64>,
    ) -> Option<(f64, Vector3<f64>)> {
        if (pa.translation.vector - pb.translation.vector).norm() > self.radii[a] + self.radii[b] {
            return None;
        }
        match query::contact(pa, &self.shapes[a], pb, &self.shapes[b], 0.0) {
            Ok(Some(c)) if c.dist < 0.0 => Some((-c.dist, c.normal1.into_inner())),
            _ => None,
        }
    }

    /// Lowest allowed height of a component's centre: resting on the table.
    fn rest_height(&self, i: usize, pose: &Isometry3<f64>) -> f64 {
        let he = self.shapes[i].half_extents;
        let r = pose.rotation.to_rotation_matrix();
        let m = r.matrix();
        let depth = he.x * m[(2, 0)].abs() + he.y * m[(2, 1)].abs() + he.z * m[(2, 2)].abs();
        self.params.table_height + depth
    }

    /// Apply a gripper command and move the hand to `target`, carrying and
    /// pushing as it goes.
    ///
    /// # Errors
    /// An unknown arm or a non-finite target (nothing is changed).
    pub fn command(
        &mut self,
        arm: ArmId,
        target: &Isometry3<f64>,
        close: bool,
    ) -> Result<MotionReport, SimError> {
        let h = usize::from(arm.0);
        if h >= self.hands.len() {
            return Err(SimError::UnknownArm(arm));
        }
        if !pose_is_finite(target) {
            return Err(SimError::NonFinitePose);
        }
        let mut report = MotionReport::default();
        self.apply_gripper(h, arm, close, &mut report);
        self.move_hand(h, target, &mut report);
        self.settle();
        if report.blocked {
            // The arm went on (it is compliant, the part is not): beyond the
            // slip distance the part slips out of the gripper, which stays
            // closed on nothing, and the hand is where the arm put it.
            let lag = (self.hands[h].pose.translation.vector - target.translation.vector).norm();
            if lag > self.params.slip_distance {
                report.slipped = self.let_go(h);
                self.hands[h].pose = *target;
            }
        }
        Ok(report)
    }

    fn apply_gripper(&mut self, h: usize, arm: ArmId, close: bool, report: &mut MotionReport) {
        let hand = self.hands[h];
        if close && !hand.gripper_closed {
            // The nearest part within reach of the fingers, held or not: a real gripper closes
            // on whatever is there, and a part another hand already holds is then held by two.
            let nearest = (0..self.poses.len())
                .filter_map(|i| {
                    // Anywhere along the part's grasp axis (`world_state::grasp`).
                    let axis = GraspAxis::of(&self.shapes[i].half_extents);
                    let d2 = grasp_distance_sq(&axis, &self.poses[i], &hand.pose, &self.params);
                    (d2 < self.params.grasp_threshold).then_some((i, d2))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let pose = hand.pose;
            self.hands[h].gripper_closed = true;
            if let Some((i, _)) = nearest {
                let id = self.specs[i].id;
                self.hands[h].holding = Some((id, pose.inverse() * self.poses[i]));
                report.grasped = Some(id);
                match self.held_by[i] {
                    None => self.held_by[i] = Some(arm),
                    Some(_) => report.contested = Some(id),
                }
            }
        } else if !close && hand.gripper_closed {
            self.hands[h].gripper_closed = false;
            report.released = self.let_go(h);
        }
    }

    /// Hand `h` lets go of what it holds. A part another hand also holds
    /// (a contested grasp) stays held by that hand.
    fn let_go(&mut self, h: usize) -> Option<ComponentId> {
        let (id, _) = self.hands[h].holding.take()?;
        let c = usize::from(id.0);
        self.held_by[c] = self
            .hands
            .iter()
            .position(|other| other.holding.is_some_and(|(o, _)| o == id))
            .and_then(|other| u16::try_from(other).ok())
            .map(ArmId);
        Some(id)
    }

    fn move_hand(&mut self, h: usize, target: &Isometry3<f64>, report: &mut MotionReport) {
        let start = self.hands[h].pose;
        let Some((held, grasp)) = self.hands[h].holding else {
            if self.params.hand_collider {
                self.sweep_free_hand(h, target, report);
            } else {
                self.hands[h].pose = *target;
            }
            return;
        };
        let c = usize::from(held.0);
        // Sub-steps short enough that no point of the carried component moves
        // more than `substep_length`, so nothing tunnels through a neighbour.
        let lever = self.radii[c] + grasp.translation.vector.norm();
        let steps = self.substeps(&start, target, lever);
        for k in 1..=steps {
            let mut hand_pose = between(&start, target, k, steps);
            let mut comp_pose = hand_pose * grasp;
            // The table supports the carried component: lift hand and part.
            let floor = self.rest_height(c, &comp_pose) - self.params.contact_slop;
            let sink = floor - comp_pose.translation.vector.z;
            if sink > 0.0 {
                hand_pose.translation.vector.z += sink;
                comp_pose.translation.vector.z += sink;
            }
            let saved = self.poses.clone();
            self.poses[c] = comp_pose;
            let pushed = self.resolve_pushes(c, Some(h)).and_then(|pushes| {
                if self.params.hand_collider {
                    self.push_with_hand(h, &hand_pose, Some(c))
                        .map(|more| pushes + more)
                } else {
                    Some(pushes)
                }
            });
            match pushed {
                Some(pushes) => {
                    report.pushes += pushes;
                    self.hands[h].pose = hand_pose;
                }
                None => {
                    self.poses = saved;
                    report.blocked = true;
                    break;
                }
            }
        }
    }

    /// A hand holding nothing moves to `target` with its gripper body as a
    /// collider (`sim.hand_collider`), in sub-steps no longer than
    /// `substep_length`: the parts the body meets are pushed aside; when
    /// they cannot be, the hand stops there (`blocked`), and an arm that
    /// went on beyond `slip_distance` is where it was sent (compliant arm,
    /// rigid parts: the part is not pushed through).
    fn sweep_free_hand(&mut self, h: usize, target: &Isometry3<f64>, report: &mut MotionReport) {
        let start = self.hands[h].pose;
        let lever = 0.5 * Vector3::from(self.params.hand_size).norm();
        let steps = self.substeps(&start, target, lever);
        for k in 1..=steps {
            let pose = between(&start, target, k, steps);
            let saved = self.poses.clone();
            match self.push_with_hand(h, &pose, None) {
                Some(pushes) => {
                    report.pushes += pushes;
                    self.hands[h].pose = pose;
                }
                None => {
                    self.poses = saved;
                    report.blocked = true;
                    break;
                }
            }
        }
        if report.blocked {
            let lag = (self.hands[h].pose.translation.vector - target.translation.vector).norm();
            if lag > self.params.slip_distance {
                self.hands[h].pose = *target;
            }
        }
    }

    /// The gripper body of hand `h` at `hand_pose`: its centre and half
    /// extents (`sim.hand_size`, bottom `sim.hand_clearance` above the grasp
    /// point).
    fn hand_body(&self, hand_pose: &Isometry3<f64>) -> (Isometry3<f64>, Cuboid) {
        let half = Vector3::from(self.params.hand_size) / 2.0;
        let lift = Vector3::new(0.0, 0.0, self.params.hand_clearance + half.z);
        let centre = Isometry3::from_parts(
            (hand_pose.translation.vector + hand_pose.rotation * lift).into(),
            hand_pose.rotation,
        );
        (centre, Cuboid::new(half))
    }

    /// Push every part the body of hand `h` at `hand_pose` overlaps (other
    /// than `carried`, and parts held by any hand) out of it, with the
    /// pushes they pass on; `None` when that cannot be resolved.
    fn push_with_hand(
        &mut self,
        h: usize,
        hand_pose: &Isometry3<f64>,
        carried: Option<usize>,
    ) -> Option<u32> {
        let (body, shape) = self.hand_body(hand_pose);
        let reach = shape.half_extents.norm();
        let slop = self.params.contact_slop;
        let mut pushes = 0;
        for b in 0..self.poses.len() {
            if Some(b) == carried || self.held_by[b].is_some() {
                continue;
            }
            let apart = (body.translation.vector - self.poses[b].translation.vector).norm();
            if apart > reach + self.radii[b] {
                continue;
            }
            let contact = query::contact(&body, &shape, &self.poses[b], &self.shapes[b], 0.0);
            let Ok(Some(c)) = contact else { continue };
            if -c.dist <= slop {
                continue;
            }
            let normal = c.normal1.into_inner();
            self.poses[b] = self.pushed_by(&body, b, normal, -c.dist - 0.5 * slop);
            pushes += 1 + self.resolve_pushes(b, Some(h))?;
            let still = query::contact(&body, &shape, &self.poses[b], &self.shapes[b], 0.0);
            if matches!(still, Ok(Some(c)) if -c.dist > slop) {
                return None;
            }
        }
        Some(pushes)
    }

    /// Where part `b` goes when the hand body at `body` presses it by
    /// `distance` along `normal`: along a mostly horizontal normal if that
    /// keeps it on or above the table, else sideways in the table plane.
    fn pushed_by(
        &self,
        body: &Isometry3<f64>,
        b: usize,
        normal: Vector3<f64>,
        distance: f64,
    ) -> Isometry3<f64> {
        if normal.z.abs() <= 0.5 {
            if let Some(pose) = self.pushed_along(b, normal, distance) {
                return pose;
            }
        }
        let mut pose = self.poses[b];
        // Pressed from above, or from below by a rising body (nothing holds
        // a part on a palm: lifted along, it rode up with the hand, 0.7 m
        // over the table in square-four-hands seed 349): it slides out of
        // the body's way in the table plane, along the contact normal (or
        // away from the body's centre), as far as it takes to clear the
        // body's footprint.
        let mut side = Vector3::new(normal.x, normal.y, 0.0);
        let apart = pose.translation.vector - body.translation.vector;
        if side.norm() < 0.1 {
            side = Vector3::new(apart.x, apart.y, 0.0);
        }
        if side.norm() < 1e-9 {
            side = Vector3::x();
        }
        let u = side.normalize();
        let radius = |p: &Isometry3<f64>, half: &Vector3<f64>| {
            let (ax, ay) = (p.rotation * Vector3::x(), p.rotation * Vector3::y());
            half.x * ax.dot(&u).abs() + half.y * ay.dot(&u).abs()
        };
        let body_half = Vector3::from(self.params.hand_size) / 2.0;
        let clear = radius(body, &body_half) + radius(&pose, &self.shapes[b].half_extents)
            - apart.dot(&u)
            + 0.5 * self.params.contact_slop;
        pose.translation.vector += u * clear.max(distance).max(self.params.contact_slop);
        pose
    }

    /// Quasi-static gravity (`sim.gravity`): every part no hand holds, the
    /// lowest first, drops straight down until it rests on the table or on
    /// the top of a part its footprint overlaps (held ones included). Parts
    /// do not tip: one resting on an edge stays level. Nothing rises.
    fn settle(&mut self) {
        if !self.params.gravity {
            return;
        }
        let slop = self.params.contact_slop;
        let half = |i: usize| self.shapes[i].half_extents;
        let mut order: Vec<usize> = (0..self.poses.len())
            .filter(|&i| self.held_by[i].is_none())
            .collect();
        let bottom =
            |t: &Self, i: usize| t.poses[i].translation.vector.z - t.shapes[i].half_extents.z;
        order.sort_by(|&a, &b| bottom(self, a).total_cmp(&bottom(self, b)));
        for i in order {
            let pose = self.poses[i];
            let own_bottom = pose.translation.vector.z - half(i).z;
            let mut rest = self.rest_height(i, &pose);
            if pose.translation.vector.z <= rest {
                // On the table already.
                continue;
            }
            for j in 0..self.poses.len() {
                if j == i {
                    continue;
                }
                let top = self.poses[j].translation.vector.z + half(j).z;
                if top <= own_bottom + slop
                    && world_state::footprints_overlap(
                        &pose,
                        &half(i),
                        &self.poses[j],
                        &half(j),
                        slop,
                    )
                {
                    rest = rest.max(top + half(i).z);
                }
            }
            if pose.translation.vector.z > rest {
                self.poses[i].translation.vector.z = rest;
            }
        }
    }

    /// Sub-steps for a motion from `start` to `target` in which no point at
    /// most `lever` from the moving frame travels more than
    /// `sim.substep_length` per sub-step, so nothing tunnels through a part.
    fn substeps(&self, start: &Isometry3<f64>, target: &Isometry3<f64>, lever: f64) -> usize {
        let dp = (target.translation.vector - start.translation.vector).norm();
        let sweep = dp + start.rotation.angle_to(&target.rotation) * lever;
        let steps = (sweep / self.params.substep_length)
            .ceil()
            .clamp(1.0, 10_000.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        {
            steps as usize
        }
    }

    /// Quasi-static resolution after component `moved` changed pose: every
    /// free component it overlaps by more than the slop is pushed out along
    /// the contact normal, and may push others in turn. Returns the number
    /// of pushes, or `None` when the overlap cannot be resolved (the chain
    /// pushes back into the moving component, or parts are pinned against
    /// the table).
    fn resolve_pushes(&mut self, moved: usize, mover: Option<usize>) -> Option<u32> {
        let slop = self.params.contact_slop;
        let n = self.poses.len();
        let mut active = vec![moved];
        let mut pushes = 0;
        for _ in 0..MAX_PUSH_ROUNDS {
            let mut next = Vec::new();
            for &a in &active {
                for b in 0..n {
                    if b == a {
                        continue;
                    }
                    let Some((depth, normal)) = self.penetration(a, b) else {
                        continue;
                    };
                    if depth <= slop {
                        continue;
                    }
                    if b == moved {
                        return None;
                    }
                    self.poses[b] = self.pushed_pose(a, b, normal, depth - 0.5 * slop);
                    pushes += 1;
                    if !next.contains(&b) {
                        next.push(b);
                    }
                }
            }
            if next.is_empty() {
                self.sync_held_hands(mover);
                return Some(pushes);
            }
            active = next;
        }
        let clear = (0..n)
            .all(|a| ((a + 1)..n).all(|b| self.penetration(a, b).is_none_or(|(d, _)| d <= slop)));
        if clear {
            self.sync_held_hands(mover);
        }
        clear.then_some(pushes)
    }

    /// `b` pushed by `distance` along `normal`, if that keeps it on or above
    /// the table; `None` when it is pressed from above or into the table.
    fn pushed_along(
        &self,
        b: usize,
        normal: Vector3<f64>,
        distance: f64,
    ) -> Option<Isometry3<f64>> {
        let mut pose = self.poses[b];
        let rest = self.rest_height(b, &pose);
        let z = pose.translation.vector.z;
        (normal.z > -0.5 && z + normal.z * distance >= rest).then(|| {
            pose.translation.vector += normal * distance;
            pose.translation.vector.z = pose.translation.vector.z.max(rest);
            pose
        })
    }

    /// Where `b` goes when `a` pushes it by `distance` along `normal`. The
    /// table supports components: a part pressed from above (or into the
    /// table) slides off sideways instead, as far as it must to clear `a`.
    fn pushed_pose(
        &self,
        a: usize,
        b: usize,
        normal: Vector3<f64>,
        distance: f64,
    ) -> Isometry3<f64> {
        if let Some(pose) = self.pushed_along(b, normal, distance) {
            return pose;
        }
        let pose = self.poses[b];
        // Slide sideways, trying a fixed fan of directions starting at the
        // contact normal (ties: the first), as a pressed part escapes the
        // narrow way.
        let mut side = Vector3::new(normal.x, normal.y, 0.0);
        if side.norm() < 0.1 {
            let apart = pose.translation.vector - self.poses[a].translation.vector;
            side = Vector3::new(apart.x, apart.y, 0.0);
        }
        let base_angle = if side.norm() > 1e-9 {
            side.y.atan2(side.x)
        } else {
            0.0
        };
        let step = self.params.contact_slop.max(0.002);
        let slop = self.params.contact_slop;
        let start = pose;
        // Prefer the shortest slide into free space (clear of every part);
        // failing that, the shortest slide that clears `a` (the pushed part
        // then pushes whatever it meets).
        let mut into_free: Option<(usize, Isometry3<f64>)> = None;
        let mut clear_of_a: Option<(usize, Isometry3<f64>)> = None;
        for fan in 0..SIDEWAYS_DIRECTIONS {
            #[allow(clippy::cast_precision_loss)]
            let angle =
                base_angle + std::f64::consts::TAU * fan as f64 / SIDEWAYS_DIRECTIONS as f64;
            let dir = Vector3::new(angle.cos(), angle.sin(), 0.0);
            let limit = into_free.map_or(SIDEWAYS_STEPS, |(k, _)| k - 1);
            for k in 1..=limit {
                #[allow(clippy::cast_precision_loss)]
                let offset = dir * (step * k as f64);
                let mut candidate = start;
                candidate.translation.vector += offset;
                let overlaps = |other: usize| {
                    self.penetration_between(other, &self.poses[other], b, &candidate)
                        .is_some_and(|(d, _)| d > slop)
                };
                if overlaps(a) {
                    continue;
                }
                if clear_of_a.is_none_or(|(best, _)| k < best) {
                    clear_of_a = Some((k, candidate));
                }
                if (0..self.poses.len()).all(|o| o == b || o == a || !overlaps(o)) {
                    into_free = Some((k, candidate));
                    break;
                }
            }
        }
        into_free.or(clear_of_a).map_or(start, |(_, p)| p)
    }

    /// A component held by another hand that was pushed moves that hand with
    /// it: the arms are compliant (impedance control), so a carried part
    /// shoved by another carried part deflects the hand holding it.
    fn sync_held_hands(&mut self, mover: Option<usize>) {
        for (i, hand) in self.hands.iter_mut().enumerate() {
            if Some(i) == mover {
                continue;
            }
            if let Some((id, grasp)) = hand.holding {
                hand.pose = self.poses[usize::from(id.0)] * grasp.inverse();
            }
        }
    }

    /// A disturbance: a person puts component `id` at `pose` (taking it out
    /// of a gripper if one held it); overlapped neighbours are pushed aside.
    ///
    /// # Errors
    /// Unknown component, non-finite pose, or an overlap that cannot be
    /// pushed apart (then nothing changes).
    pub fn disturb(&mut self, id: ComponentId, pose: &Isometry3<f64>) -> Result<(), SimError> {
        let c = usize::from(id.0);
        if c >= self.poses.len() {
            return Err(SimError::UnknownComponent(id));
        }
        if !pose_is_finite(pose) {
            return Err(SimError::NonFinitePose);
        }
        let saved = (self.poses.clone(), self.held_by.clone(), self.hands.clone());
        self.held_by[c] = None;
        for hand in &mut self.hands {
            if hand.holding.is_some_and(|(held, _)| held == id) {
                hand.holding = None;
            }
        }
        let mut pose = *pose;
        let rest = self.rest_height(c, &pose);
        pose.translation.vector.z = pose.translation.vector.z.max(rest);
        self.poses[c] = pose;
        if self.resolve_pushes(c, None).is_none() {
            (self.poses, self.held_by, self.hands) = saved;
            return Err(SimError::Blocked(id));
        }
        self.settle();
        Ok(())
    }

    /// Put a hand somewhere without physics (tests and resets).
    ///
    /// # Errors
    /// [`SimError::UnknownArm`] or a non-finite pose.
    pub fn place_hand(&mut self, arm: ArmId, pose: &Isometry3<f64>) -> Result<(), SimError> {
        if !pose_is_finite(pose) {
            return Err(SimError::NonFinitePose);
        }
        let hand = self
            .hands
            .get_mut(usize::from(arm.0))
            .ok_or(SimError::UnknownArm(arm))?;
        hand.pose = *pose;
        if let Some((id, grasp)) = hand.holding {
            self.poses[usize::from(id.0)] = *pose * grasp;
        }
        Ok(())
    }
}

/// What a closing gripper at `hand` compares with `sim.grasp_threshold` for
/// a part at `part`: the squared feature distance to its nearest grasp pose
/// (the paper's contact test), or with `sim.grasp_yaw_tolerance_deg` the
/// squared distance of the positions alone, infinite when the yaws differ
/// by more than the tolerance.
fn grasp_distance_sq(
    axis: &GraspAxis,
    part: &Isometry3<f64>,
    hand: &Isometry3<f64>,
    params: &SimParams,
) -> f64 {
    if params.grasp_yaw_tolerance_deg <= 0.0 {
        return axis.distance_sq(part, hand);
    }
    let grasp = axis.nearest(part, &hand.translation.vector);
    let turn = world_state::wrap_angle(world_state::yaw_of(&grasp) - world_state::yaw_of(hand));
    if turn.abs().to_degrees() > params.grasp_yaw_tolerance_deg {
        return f64::INFINITY;
    }
    (grasp.translation.vector - hand.translation.vector).norm_squared()
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::{table_pose, Scenario};

    const TWO_BEAMS: &str = r#"
[scenario]
name = "t"
steps = 10
[[component]]
name = "a"
kind = "beam"
size = [0.3, 0.042, 0.042]
goal = [0.0, 0.0, 0.021, 0.0]
[[component]]
name = "b"
kind = "beam"
size = [0.3, 0.042, 0.042]
goal = [0.0, 0.5, 0.021, 0.0]
[[arm]]
name = "left"
home = [0.0, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.0, -1.0, 0.0]
max = [1.0, 1.0, 0.6]
[[arm]]
name = "right"
home = [0.5, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.0, -1.0, 0.0]
max = [1.0, 1.0, 0.6]
"#;

    fn scenario() -> Scenario {
        Scenario::parse(TWO_BEAMS, "<test>").expect("valid")
    }

    fn table(a: Isometry3<f64>, b: Isometry3<f64>) -> Table {
        Table::new(&scenario(), &[a, b]).expect("valid table")
    }

    /// A beam on the table and a pin whose goal rests on its end, with the
    /// simulator's gravity and hand collider set as asked.
    fn beam_and_pin(gravity: bool, hand_collider: bool, pin: Isometry3<f64>) -> Table {
        let text = format!(
            "[scenario]\nname = \"t\"\nsteps = 10\n[sim]\ngravity = {gravity}\nhand_collider = {hand_collider}\n\
             [[component]]\nname = \"beam\"\nkind = \"beam\"\nsize = [0.3, 0.042, 0.042]\ngoal = [0.0, 0.0, 0.021, 0.0]\n\
             [[component]]\nname = \"pin\"\nkind = \"pin\"\nsize = [0.042, 0.042, 0.042]\ngoal = [0.129, 0.0, 0.063, 0.0]\n\
             [[arm]]\nname = \"a\"\nhome = [0.0, 0.0, 0.3, 0.0]\n[arm.workspace]\nmin = [-1.0, -1.0, 0.0]\nmax = [1.0, 1.0, 0.6]\n"
        );
        let s = Scenario::parse(&text, "<test>").expect("valid");
        Table::new(&s, &[table_pose(0.0, 0.0, 0.021, 0.0), pin]).expect("valid table")
    }

    fn z(t: &Table, i: usize) -> f64 {
        t.poses()[i].translation.vector.z
    }

    #[test]
    fn with_gravity_a_part_let_go_settles_on_what_is_under_it() {
        // Mid-air over the table: it drops to the table at once, and
        // without gravity it stays where it is.
        let over_table = table_pose(0.5, 0.3, 0.2, 0.3);
        assert!((z(&beam_and_pin(true, false, over_table), 1) - 0.021).abs() < 1e-12);
        assert!((z(&beam_and_pin(false, false, over_table), 1) - 0.2).abs() < 1e-12);
        // Over the beam's end: it lands on the beam's top.
        let over_end = table_pose(0.129, 0.0, 0.2, 0.0);
        let mut t = beam_and_pin(true, false, over_end);
        assert!((z(&t, 1) - 0.063).abs() < 1e-12, "{}", z(&t, 1));
        // Carried away from the beam and let go: it falls to the table.
        let arm = ArmId(0);
        t.place_hand(arm, &table_pose(0.129, 0.0, 0.063, 0.0))
            .expect("hand");
        assert_eq!(
            t.command(arm, &table_pose(0.129, 0.0, 0.063, 0.0), true)
                .expect("grasp")
                .grasped,
            Some(ComponentId(1))
        );
        t.command(arm, &table_pose(0.129, 0.0, 0.15, 0.0), true)
            .expect("lift");
        t.command(arm, &table_pose(0.4, 0.0, 0.15, 0.0), true)
            .expect("carry");
        assert!((z(&t, 1) - 0.15).abs() < 1e-9, "held parts do not fall");
        t.command(arm, &table_pose(0.4, 0.0, 0.15, 0.0), false)
            .expect("release");
        assert!((z(&t, 1) - 0.021).abs() < 1e-12, "{}", z(&t, 1));
        // A part beside another, touching within the slop, is not held up
        // by it.
        let beside = table_pose(0.0, 0.043, 0.1, 0.0);
        assert!((z(&beam_and_pin(true, false, beside), 1) - 0.021).abs() < 1e-12);
    }

    #[test]
    fn with_a_hand_collider_a_body_rising_under_a_part_does_not_lift_it() {
        // No gravity: the pin floats at 0.2 m. The empty hand rises from
        // below it, its body (bottom 4.5 cm over the grasp point) meeting
        // the pin's underside: the pin slides aside, it does not ride up.
        let floating = table_pose(0.4, 0.0, 0.2, 0.0);
        let mut t = beam_and_pin(false, true, floating);
        let arm = ArmId(0);
        t.place_hand(arm, &table_pose(0.4, 0.0, 0.05, 0.0))
            .expect("hand");
        let report = t
            .command(arm, &table_pose(0.4, 0.0, 0.4, 0.0), false)
            .expect("rise");
        let pin = t.poses()[1].translation.vector;
        assert!(report.pushes > 0, "{report:?}");
        assert!((pin.z - 0.2).abs() < 1e-9, "lifted to {pin:?}");
        let moved = (pin - floating.translation.vector).norm();
        assert!(moved > 0.03, "slid aside: {pin:?}");
    }

    #[test]
    fn with_a_hand_collider_a_hand_moving_through_a_part_pushes_it() {
        // A pin on the beam's end; an empty hand moved across it low
        // enough that its gripper body (bottom 4.5 cm over the grasp point)
        // meets the pin's upper part.
        let on_end = table_pose(0.129, 0.0, 0.063, 0.0);
        let sweep = |collider: bool| {
            let mut t = beam_and_pin(true, collider, on_end);
            let arm = ArmId(0);
            t.place_hand(arm, &table_pose(0.129, -0.3, 0.03, 0.0))
                .expect("hand");
            let report = t
                .command(arm, &table_pose(0.129, 0.3, 0.03, 0.0), false)
                .expect("move");
            (t, report)
        };
        let (t, report) = sweep(true);
        let pin = t.poses()[1].translation.vector;
        assert!(report.pushes > 0, "{report:?}");
        assert!(pin.y > 0.05, "pushed along: {pin:?}");
        assert!(
            (pin.z - 0.021).abs() < 1e-9,
            "off the beam, it fell: {pin:?}"
        );
        // The beam under it, lower than the body, is untouched.
        assert!(t.poses()[0].translation.vector.norm() - 0.021 < 1e-9);
        // Without the collider the hand passes through.
        let (t, report) = sweep(false);
        assert_eq!(report.pushes, 0);
        assert_eq!(t.poses()[1], on_end);
        // Swept high over it, nothing is touched.
        let mut t = beam_and_pin(true, true, on_end);
        t.place_hand(ArmId(0), &table_pose(0.129, -0.3, 0.2, 0.0))
            .expect("hand");
        let report = t
            .command(ArmId(0), &table_pose(0.129, 0.3, 0.2, 0.0), false)
            .expect("move");
        assert_eq!(report.pushes, 0);
        assert_eq!(t.poses()[1], on_end);
    }

    #[test]
    fn overlapping_initial_poses_are_rejected() {
        let p = table_pose(0.0, 0.0, 0.021, 0.0);
        let e =
            Table::new(&scenario(), &[p, table_pose(0.05, 0.0, 0.021, 0.0)]).expect_err("overlap");
        assert!(matches!(e, SimError::Interpenetration { .. }), "{e}");
        let e = Table::new(&scenario(), &[p]).expect_err("count");
        assert!(matches!(e, SimError::PoseCount { .. }));
    }

    #[test]
    fn a_closed_gripper_in_contact_carries_its_component_rigidly() {
        let a = table_pose(0.0, 0.0, 0.021, 0.0);
        let mut t = table(a, table_pose(0.0, 0.6, 0.021, 0.0));
        let arm = ArmId(0);
        t.place_hand(arm, &a).expect("hand");
        let r = t.command(arm, &a, true).expect("close");
        assert_eq!(r.grasped, Some(ComponentId(0)));
        assert_eq!(t.held_by()[0], Some(arm));
        let target = table_pose(0.2, -0.1, 0.1, 0.5);
        t.command(arm, &target, true).expect("move");
        assert!((t.poses()[0].translation.vector - target.translation.vector).norm() < 1e-9);
        let r = t.command(arm, &target, false).expect("open");
        assert_eq!(r.released, Some(ComponentId(0)));
        assert_eq!(t.held_by()[0], None);
        // Open gripper: the hand leaves, the part stays.
        t.command(arm, &table_pose(0.5, 0.5, 0.3, 0.0), false)
            .expect("leave");
        assert!((t.poses()[0].translation.vector - target.translation.vector).norm() < 1e-9);
    }

    #[test]
    fn a_gripper_closing_anywhere_along_a_beam_holds_it_off_centre_and_past_its_end_nothing() {
        // The beam at the origin along x; the pin far off on the table.
        let pin_away = table_pose(0.5, 0.5, 0.021, 0.0);
        let arm = ArmId(0);
        let close_at = |x: f64| {
            let mut t = beam_and_pin(false, false, pin_away);
            let at = table_pose(x, 0.0, 0.021, 0.0);
            t.place_hand(arm, &at).expect("hand");
            let r = t.command(arm, &at, true).expect("close");
            (t, r)
        };
        // 10 cm along the beam (its grasp axis runs to 0.12 m): held, and
        // carried with the hand's offset.
        let (mut t, r) = close_at(0.1);
        assert_eq!(r.grasped, Some(ComponentId(0)));
        let target = table_pose(0.3, 0.2, 0.1, std::f64::consts::FRAC_PI_2);
        t.command(arm, &target, true).expect("carry");
        let centre = t.poses()[0].translation.vector;
        assert!(
            (centre - Vector3::new(0.3, 0.1, 0.1)).norm() < 1e-9,
            "{centre:?}"
        );
        // 14.5 cm along: past the grasp axis by 2.5 cm, beyond the gripper's
        // reach (grasp threshold 1 cm).
        assert_eq!(close_at(0.145).1.grasped, None);
    }

    #[test]
    fn a_gripper_a_few_degrees_out_of_line_grasps_only_with_a_yaw_tolerance() {
        let beam = table_pose(0.0, 0.0, 0.021, 0.0);
        let grasped = |tolerance_deg: f64, hand_yaw_deg: f64| {
            let mut s = scenario();
            s.sim.grasp_yaw_tolerance_deg = tolerance_deg;
            let mut t = Table::new(&s, &[beam, table_pose(0.0, 0.6, 0.021, 0.0)]).expect("table");
            let hand = table_pose(0.003, 0.002, 0.021, hand_yaw_deg.to_radians());
            t.place_hand(ArmId(0), &hand).expect("hand");
            t.command(ArmId(0), &hand, true).expect("close").grasped
        };
        // The paper's contact test: 1.3° of yaw (a lone small tag's error)
        // is over ε = 1e-4 on its own.
        assert_eq!(grasped(0.0, 0.3), Some(ComponentId(0)));
        assert_eq!(grasped(0.0, 1.3), None);
        // A gripper that turns a part into line with its fingers.
        assert_eq!(grasped(5.0, 1.3), Some(ComponentId(0)));
        assert_eq!(grasped(5.0, -4.5), Some(ComponentId(0)));
        assert_eq!(grasped(5.0, 6.0), None);
        // The position test stays: 1.2 cm beside the beam's axis.
        let mut s = scenario();
        s.sim.grasp_yaw_tolerance_deg = 5.0;
        let mut t = Table::new(&s, &[beam, table_pose(0.0, 0.6, 0.021, 0.0)]).expect("table");
        let beside = table_pose(0.0, 0.012, 0.021, 0.0);
        t.place_hand(ArmId(0), &beside).expect("hand");
        assert_eq!(
            t.command(ArmId(0), &beside, true).expect("close").grasped,
            None
        );
    }

    #[test]
    fn closing_away_from_any_component_grasps_nothing() {
        let mut t = table(
            table_pose(0.0, 0.0, 0.021, 0.0),
            table_pose(0.0, 0.6, 0.021, 0.0),
        );
        let r = t
            .command(ArmId(0), &table_pose(0.0, 0.0, 0.3, 0.0), true)
            .expect("close");
        assert_eq!(r.grasped, None);
        assert!(t.hands()[0].gripper_closed);
    }

    #[test]
    fn a_carried_component_pushes_a_free_one_without_interpenetration() {
        let a = table_pose(0.0, 0.0, 0.021, 0.0);
        let b = table_pose(0.0, 0.3, 0.021, 0.0);
        let mut t = table(a, b);
        let arm = ArmId(0);
        t.place_hand(arm, &a).expect("hand");
        t.command(arm, &a, true).expect("grasp");
        // Sweep through b's place in several commands.
        let mut pushes = 0;
        for k in 1..=6 {
            let y = 0.1 * f64::from(k);
            let r = t
                .command(arm, &table_pose(0.0, y, 0.021, 0.0), true)
                .expect("move");
            pushes += r.pushes;
            assert!(
                t.max_penetration() <= t.params().contact_slop + 1e-9,
                "penetration {}",
                t.max_penetration()
            );
        }
        assert!(pushes > 0);
        assert!(
            t.poses()[1].translation.vector.y > 0.6,
            "b was pushed ahead"
        );
        assert!(
            t.poses()[1].translation.vector.z >= 0.021 - 1e-9,
            "never below the table"
        );
    }

    #[test]
    fn a_carried_component_shoves_one_held_by_the_other_hand() {
        let a = table_pose(0.0, 0.0, 0.021, 0.0);
        let b = table_pose(0.0, 0.3, 0.021, 0.0);
        let mut t = table(a, b);
        t.place_hand(ArmId(0), &a).expect("hand");
        t.place_hand(ArmId(1), &b).expect("hand");
        t.command(ArmId(0), &a, true).expect("grasp a");
        t.command(ArmId(1), &b, true).expect("grasp b");
        t.command(ArmId(0), &table_pose(0.0, 0.35, 0.021, 0.0), true)
            .expect("shove");
        assert!(t.max_penetration() <= t.params().contact_slop + 1e-9);
        let hand_b = t.hands()[1].pose.translation.vector;
        assert!(
            hand_b.y > 0.3,
            "the compliant hand was deflected with its part"
        );
        assert!((hand_b - t.poses()[1].translation.vector).norm() < 1e-9);
    }

    #[test]
    fn closing_on_a_part_another_hand_holds_is_granted_and_reported_as_contested() {
        let a = table_pose(0.0, 0.0, 0.021, 0.0);
        let mut t = table(a, table_pose(0.0, 0.6, 0.021, 0.0));
        t.place_hand(ArmId(0), &a).expect("hand");
        t.place_hand(ArmId(1), &a).expect("hand");
        let first = t.command(ArmId(0), &a, true).expect("grasp");
        assert_eq!(first.grasped, Some(ComponentId(0)));
        assert_eq!(first.contested, None);
        let second = t.command(ArmId(1), &a, true).expect("second grasp");
        assert_eq!(second.grasped, Some(ComponentId(0)));
        assert_eq!(second.contested, Some(ComponentId(0)));
        assert_eq!(t.held_by()[0], Some(ArmId(0)));
        assert_eq!(t.hands()[1].holding.map(|(id, _)| id), Some(ComponentId(0)));
        // Either hand moves the part; the other (compliant) hand goes with it.
        let lifted = table_pose(0.0, 0.0, 0.1, 0.0);
        t.command(ArmId(0), &lifted, true).expect("lift");
        for hand in t.hands() {
            assert!((hand.pose.translation.vector.z - 0.1).abs() < 1e-9);
        }
        // The first holder lets go: the second still holds it.
        let r = t.command(ArmId(0), &lifted, false).expect("release");
        assert_eq!(r.released, Some(ComponentId(0)));
        assert_eq!(t.held_by()[0], Some(ArmId(1)));
        let r = t.command(ArmId(1), &lifted, false).expect("release");
        assert_eq!(r.released, Some(ComponentId(0)));
        assert_eq!(t.held_by()[0], None);
    }

    #[test]
    fn a_disturbance_moves_a_component_out_of_a_gripper() {
        let a = table_pose(0.0, 0.0, 0.021, 0.0);
        let mut t = table(a, table_pose(0.0, 0.6, 0.021, 0.0));
        t.place_hand(ArmId(0), &a).expect("hand");
        t.command(ArmId(0), &a, true).expect("grasp");
        t.disturb(ComponentId(0), &table_pose(-0.5, -0.5, 0.021, 1.0))
            .expect("disturb");
        assert_eq!(t.held_by()[0], None);
        assert_eq!(t.hands()[0].holding, None);
        assert!((t.poses()[0].translation.vector.x + 0.5).abs() < 1e-12);
        assert!(t.disturb(ComponentId(9), &a).is_err());
        assert!(t
            .disturb(ComponentId(0), &table_pose(f64::NAN, 0.0, 0.0, 0.0))
            .is_err());
        assert!(t
            .command(ArmId(0), &table_pose(0.0, f64::INFINITY, 0.0, 0.0), false)
            .is_err());
        assert!(t.command(ArmId(7), &a, false).is_err());
    }
}
