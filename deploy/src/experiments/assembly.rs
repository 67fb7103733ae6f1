//! One simulated assembly in one process: every arm runs the same
//! [`agent_arm::Planner`] the agent processes run, sees only the component
//! state, its own hand and the other arms' sub-goals published on the
//! previous tick, and commands its hand in the simulated table; and what
//! each arm did over such a run ([`arm_summaries`], [`holders`]).

use std::time::{Duration, Instant};

use agent_arm::{
    ComponentView, Gripper, HandView, PeerSubGoal, Phase, Planner, TickInput, TickOutput,
    WorkMemory,
};
use serde::Serialize;
use world_state::{
    goal_loss, normalised_loss, pose_feature, ArmId, ComponentId, ComponentState, Scenario,
};

use kinova_bridge::bridge::ArmBackend;
use kinova_bridge::gen3_arm::{Gen3Arm, PeerArm};
use kinova_bridge::tracking::SetPoint;
use nalgebra::Isometry3;
use sim::{sample_initial_poses, SimError, Table};

/// The paper's convergence criterion on the normalised loss.
pub const CONVERGENCE_THRESHOLD: f64 = 0.05;

/// What an arm did in one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmStep {
    /// Its sub-goal component.
    pub sub_goal: Option<ComponentId>,
    /// Its published energy.
    pub energy: f64,
    /// Its phase.
    pub phase: Phase,
    /// Gripper closed after the step.
    pub gripper_closed: bool,
    /// What it holds after the step.
    pub holding: Option<ComponentId>,
}

/// One row of a run's trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// Step index; row 0 is the initial state, before any tick.
    pub step: u32,
    /// `Σ_n g_n` after the step.
    pub total_loss: f64,
    /// Components with `g_n ≤ ε_g` after the step.
    pub placed: usize,
    /// Per arm, by arm id.
    pub arms: Vec<ArmStep>,
    /// Who holds each component after the step, by component id.
    pub held_by: Vec<Option<ArmId>>,
    /// Deepest component overlap after the step, m.
    pub max_penetration: f64,
    /// Component poses after the step, by component id.
    pub poses: Vec<nalgebra::Isometry3<f64>>,
    /// Hand poses after the step, by arm id.
    pub hands: Vec<nalgebra::Isometry3<f64>>,
}

/// The result of one run.
#[derive(Debug, Clone)]
pub struct Episode {
    /// The seed of the initial poses.
    pub seed: u64,
    /// Rows, one per step plus the initial one.
    pub records: Vec<StepRecord>,
    /// Largest `Σ_n g_n` over the run: the normaliser of the paper's figure.
    pub max_total_loss: f64,
    /// Time spent inside planner ticks, all arms.
    pub planner_time: Duration,
    /// Duration of every planner tick.
    pub tick_times: Vec<Duration>,
    /// Time spent in the simulated table.
    pub sim_time: Duration,
    /// Number of components.
    pub components: usize,
    /// Every component placed and released at the end.
    pub assembled: bool,
    /// Grasps the simulator granted on a part another hand already held
    /// (`sim::MotionReport::contested`): the planner's conflict rule failed.
    pub contested_grasps: u32,
}

impl Episode {
    /// Normalised loss of every row (`Σ g / max Σ g`).
    #[must_use]
    pub fn normalised_curve(&self) -> Vec<f64> {
        self.records
            .iter()
            .map(|r| normalised_loss(r.total_loss, self.max_total_loss))
            .collect()
    }

    /// Normalised loss at the end of the run.
    #[must_use]
    pub fn final_loss(&self) -> f64 {
        self.records
            .last()
            .map_or(0.0, |r| normalised_loss(r.total_loss, self.max_total_loss))
    }

    /// First step whose normalised loss is below the paper's threshold.
    #[must_use]
    pub fn steps_to_converge(&self) -> Option<u32> {
        self.records
            .iter()
            .find(|r| normalised_loss(r.total_loss, self.max_total_loss) < CONVERGENCE_THRESHOLD)
            .map(|r| r.step)
    }

    /// The paper's criterion: final normalised loss below 0.05.
    #[must_use]
    pub fn converged(&self) -> bool {
        self.final_loss() < CONVERGENCE_THRESHOLD
    }

    /// First step at which every component is placed and none is held:
    /// **assembled**, the headline criterion (the paper's normalised-loss
    /// criterion passes runs with a part still far from its goal).
    #[must_use]
    pub fn steps_to_assemble(&self) -> Option<u32> {
        self.records
            .iter()
            .find(|r| r.placed == self.components && r.held_by.iter().all(Option::is_none))
            .map(|r| r.step)
    }

    /// At the end of the run, the component farthest from its goal: its
    /// index, position error (m) and yaw error (degrees). `goals` are the
    /// scenario's goal poses by component id.
    #[must_use]
    pub fn farthest_from_goal(
        &self,
        goals: &[nalgebra::Isometry3<f64>],
    ) -> Option<(usize, f64, f64)> {
        let last = self.records.last()?;
        last.poses
            .iter()
            .zip(goals)
            .map(|(pose, goal)| {
                let d = (pose.translation.vector - goal.translation.vector).norm();
                let yaw =
                    world_state::wrap_angle(world_state::yaw_of(pose) - world_state::yaw_of(goal));
                (d, yaw.abs().to_degrees())
            })
            .enumerate()
            .max_by(|a, b| a.1 .0.total_cmp(&b.1 .0))
            .map(|(i, (d, yaw))| (i, d, yaw))
    }

    /// `Σ_n g_n` after `step` steps: the last row at or before it (a run
    /// stopped when assembled stays as it ended).
    #[must_use]
    pub fn total_loss_at(&self, step: u32) -> f64 {
        self.records
            .iter()
            .take_while(|r| r.step <= step)
            .last()
            .map_or(0.0, |r| r.total_loss)
    }
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The simulated table refused the scenario.
    #[error("simulation: {0}")]
    Sim(#[from] SimError),
    /// A mounted arm's model refused it (an unreachable set or home).
    #[error("arm model: {0}")]
    ArmModel(String),
}

/// The arm models of a scenario's mounted arms (`[arm.mount]`): between two
/// planner ticks each such hand goes where its Gen3 takes it — the target
/// through IK warm-started from the arm's joints, `runtime.control_hz /
/// runtime.tick_hz` control cycles within the joint speed and acceleration
/// limits, with the table and the other mounted arms' clearance — and the
/// hand is the arm's forward kinematics, as in the cell's bridge. Arms
/// without a mount keep the paper's abstract hands.
struct ArmModels {
    arms: Vec<Option<Gen3Arm>>,
    cycles: usize,
    dt: f64,
}

impl ArmModels {
    fn new(scenario: &Scenario) -> Result<Self, EpisodeError> {
        let arms = scenario
            .arms
            .iter()
            .map(|a| {
                a.mount
                    .as_ref()
                    .map(|m| {
                        let mut arm = kinova_bridge::service::gen3_for(a, m)
                            .map_err(|e| EpisodeError::ArmModel(format!("{e:#}")))?;
                        arm.clearance.table_height = scenario.sim.table_height;
                        arm.clearance.floor = scenario.sim.table_height;
                        Ok(arm)
                    })
                    .transpose()
            })
            .collect::<Result<Vec<_>, EpisodeError>>()?;
        let rt = &scenario.runtime;
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let cycles = (rt.control_hz / rt.tick_hz).round().max(1.0) as usize;
        Ok(Self {
            arms,
            cycles,
            dt: 1.0 / rt.control_hz,
        })
    }

    /// Where arm `i`'s hand ends up when told to go to `target`: the target
    /// itself for an abstract hand.
    fn reach(&mut self, i: usize, target: &Isometry3<f64>, close: bool) -> Isometry3<f64> {
        let peers: Vec<PeerArm> = self
            .arms
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .filter_map(|(_, a)| a.as_ref())
            .map(|a| PeerArm {
                base: *a.base(),
                state: *a.joints(),
                age: 0.0,
            })
            .collect();
        let Some(arm) = self.arms.get_mut(i).and_then(Option::as_mut) else {
            return *target;
        };
        arm.peers = peers;
        let sp = SetPoint::at_rest(target);
        for _ in 0..self.cycles {
            // A non-finite target is refused and the arm stays put.
            if arm.command(&sp, close, self.dt).is_err() {
                break;
            }
        }
        arm.measured().0
    }
}

/// Run options.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Stop as soon as everything is placed and no disturbance is pending.
    pub stop_when_assembled: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            stop_when_assembled: true,
        }
    }
}

/// Run one simulated assembly of `scenario` from the initial poses drawn
/// with `seed`.
///
/// # Errors
/// [`EpisodeError`] when no valid initial state exists.
pub fn run_episode(
    scenario: &Scenario,
    seed: u64,
    options: RunOptions,
) -> Result<Episode, EpisodeError> {
    let initial = sample_initial_poses(scenario, seed)?;
    let mut table = Table::new(scenario, &initial)?;
    let planners: Vec<Planner> = scenario
        .arms
        .iter()
        .map(|a| Planner::for_scenario(a, scenario))
        .collect();
    let eps_g = scenario.planner.goal_threshold;
    let mut published: Vec<Option<PeerSubGoal>> = vec![None; planners.len()];
    let mut memories: Vec<WorkMemory> = vec![WorkMemory::default(); planners.len()];
    let mut states: Vec<ComponentState> = Vec::with_capacity(scenario.components.len());
    let mut views: Vec<ComponentView> = Vec::with_capacity(scenario.components.len());
    let mut peers: Vec<PeerSubGoal> = Vec::with_capacity(planners.len());
    let mut outputs: Vec<TickOutput> = Vec::with_capacity(planners.len());
    let mut tick_times = Vec::with_capacity(scenario.steps as usize * planners.len());
    let mut planner_time = Duration::ZERO;
    let mut sim_time = Duration::ZERO;
    let mut contested_grasps = 0;

    let idle_arms = vec![
        ArmStep {
            sub_goal: None,
            energy: 0.0,
            phase: Phase::Idle,
            gripper_closed: false,
            holding: None,
        };
        planners.len()
    ];
    let mut arm_models = ArmModels::new(scenario)?;
    let mut records = vec![record(&table, 0, eps_g, idle_arms)];
    let mut disturbances = scenario.disturbances.iter().peekable();

    for step in 0..scenario.steps {
        let sim_start = Instant::now();
        while let Some(d) = disturbances.next_if(|d| d.step == step) {
            // A disturbance that cannot be placed is skipped, as a person
            // would fail to put a part where another one is held.
            let _ = table.disturb(d.component, &d.pose);
        }
        table.component_states_into(&mut states);
        views.clear();
        views.extend(states.iter().map(ComponentView::new));
        sim_time += sim_start.elapsed();

        outputs.clear();
        for planner in &planners {
            let me = planner.arm();
            peers.clear();
            peers.extend(published.iter().flatten().filter(|p| p.arm != me).copied());
            let hand = table.hand(me)?;
            let hand = HandView {
                pose: hand.pose,
                gripper_closed: hand.gripper_closed,
            };
            let input = TickInput {
                hand: &hand,
                components: &views,
                peers: &peers,
                published: published[usize::from(me.0)].as_ref(),
                memory: &memories[usize::from(me.0)],
            };
            let started = Instant::now();
            let out = planner.tick(&input);
            let took = started.elapsed();
            memories[usize::from(me.0)].record(&hand, &out.sub_goal, planner.params().stall_ticks);
            planner_time += took;
            tick_times.push(took);
            outputs.push(out);
        }

        // Every arm decided on the same snapshot; now the world moves and the
        // sub-goals become visible to the peers, as on the bus.
        let sim_start = Instant::now();
        for (planner, out) in planners.iter().zip(&outputs) {
            let close = out.command.gripper == Gripper::Closed;
            let target = arm_models.reach(usize::from(planner.arm().0), &out.command.target, close);
            let report = table.command(planner.arm(), &target, close)?;
            contested_grasps += u32::from(report.contested.is_some());
            published[usize::from(planner.arm().0)] = Some(PeerSubGoal {
                arm: planner.arm(),
                component: out.sub_goal.component,
                energy: out.sub_goal.energy,
                holding: out.sub_goal.holding,
            });
        }
        let arms = planners
            .iter()
            .zip(&outputs)
            .map(|(p, out)| {
                let hand = table.hands()[usize::from(p.arm().0)];
                ArmStep {
                    sub_goal: out.sub_goal.component,
                    energy: out.sub_goal.energy,
                    phase: out.sub_goal.phase,
                    gripper_closed: hand.gripper_closed,
                    holding: hand.holding.map(|(id, _)| id),
                }
            })
            .collect();
        let row = record(&table, step + 1, eps_g, arms);
        sim_time += sim_start.elapsed();
        let done = row.placed == scenario.components.len()
            && row.held_by.iter().all(Option::is_none)
            && disturbances.peek().is_none();
        records.push(row);
        if done && options.stop_when_assembled {
            break;
        }
    }

    let max_total_loss = records.iter().map(|r| r.total_loss).fold(0.0, f64::max);
    let assembled = records.last().is_some_and(|r| {
        r.placed == scenario.components.len() && r.held_by.iter().all(Option::is_none)
    });
    Ok(Episode {
        seed,
        records,
        max_total_loss,
        planner_time,
        tick_times,
        sim_time,
        components: scenario.components.len(),
        assembled,
        contested_grasps,
    })
}

fn record(table: &Table, step: u32, eps_g: f64, arms: Vec<ArmStep>) -> StepRecord {
    let placed = table
        .specs()
        .iter()
        .zip(table.poses())
        .filter(|(s, p)| {
            world_state::goal_loss(&world_state::pose_feature(p), &s.goal_feature()) <= eps_g
        })
        .count();
    StepRecord {
        step,
        total_loss: table.total_goal_loss(),
        placed,
        arms,
        held_by: table.held_by().to_vec(),
        max_penetration: table.max_penetration(),
        poses: table.poses().to_vec(),
        hands: table.hands().iter().map(|h| h.pose).collect(),
    }
}

/// Per-arm counts of one run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ArmSummary {
    /// Arm name.
    pub arm: String,
    /// Components this arm released at their goal.
    pub placed: usize,
    /// Components this arm left for another arm (released short of the goal).
    pub handed_over: usize,
}

/// Per-arm placements and handovers of an episode, from its releases.
#[must_use]
pub fn arm_summaries(scenario: &Scenario, episode: &Episode) -> Vec<ArmSummary> {
    let eps_g = scenario.planner.goal_threshold;
    let mut out: Vec<ArmSummary> = scenario
        .arms
        .iter()
        .map(|a| ArmSummary {
            arm: a.name.clone(),
            placed: 0,
            handed_over: 0,
        })
        .collect();
    for pair in episode.records.windows(2) {
        let (before, after) = (&pair[0], &pair[1]);
        for (c, (held_before, held_after)) in before.held_by.iter().zip(&after.held_by).enumerate()
        {
            let Some(arm) = held_before else { continue };
            if held_after.is_some() {
                continue;
            }
            let spec = &scenario.components[c];
            let g = goal_loss(&pose_feature(&after.poses[c]), &spec.goal_feature());
            if let Some(summary) = out.get_mut(usize::from(arm.0)) {
                if g <= eps_g {
                    summary.placed += 1;
                } else {
                    summary.handed_over += 1;
                }
            }
        }
    }
    out
}

/// The arms that held each component at some point of the episode.
#[must_use]
pub fn holders(episode: &Episode) -> Vec<Vec<ArmId>> {
    let n = episode.components;
    let mut out = vec![Vec::new(); n];
    for row in &episode.records {
        for (c, held) in row.held_by.iter().enumerate() {
            if let Some(arm) = held {
                if !out[c].contains(arm) {
                    out[c].push(*arm);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_state::table_pose;

    fn scenario(name: &str) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(format!("{name}.toml"));
        Scenario::load(&path).expect("shipped scenario")
    }

    #[test]
    fn a_mounted_hand_goes_where_its_arm_takes_it_an_abstract_one_where_it_is_told() {
        let far = table_pose(-0.4, 0.2, 1.8, 0.0);
        let mut abstract_hands = ArmModels::new(&scenario("square")).expect("no models");
        assert_eq!(abstract_hands.reach(0, &far, false), far);
        let torso = scenario("torso");
        let mut models = ArmModels::new(&torso).expect("torso arms reach their sets");
        let home = torso.arms[0].home;
        // One tick toward a target 1.6 m above the table, out of reach: the
        // arm moves within its joint speed limits (0.87 rad/s for 0.1 s).
        let once = models.reach(0, &far, false);
        let moved = (once.translation.vector - home.translation.vector).norm();
        assert!(moved < 0.15, "moved {moved} m in one tick");
        // Many ticks: it stretches toward it and stays finite, out of reach.
        let mut last = once;
        for _ in 0..100 {
            last = models.reach(0, &far, false);
        }
        let p = last.translation.vector;
        assert!(p.iter().all(|v| v.is_finite()), "{p}");
        assert!((p - far.translation.vector).norm() > 0.5, "{p}");
        // A reachable target in its set is reached.
        let inside = table_pose(-0.4, 0.2, 0.1, 0.3);
        for _ in 0..100 {
            last = models.reach(0, &inside, false);
        }
        let err = (last.translation.vector - inside.translation.vector).norm();
        assert!(err < 1e-3, "{err} m from a reachable target");
    }
}
