//! Randomised initial poses (scenario `[randomise]`): goal plus uniform
//! offsets in x and y and a uniform yaw, rejected and redrawn while the pose
//! overlaps an already placed component or no arm can reach it. Fully
//! determined by the scenario and the seed (ChaCha8).

use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use world_state::{table_pose, yaw_of, Scenario};

use crate::table::{SimError, Table};

/// A component must be this far inside some arm's workspace to count as
/// reachable at the start.
const START_REACH_MARGIN: f64 = 0.01;

/// Draw the initial component poses of one run.
///
/// # Errors
/// [`SimError::GoalsOverlap`] when the goals overlap,
/// [`SimError::NoInitialPose`] when a component finds no valid pose within
/// `randomise.max_tries`, or [`SimError::Interpenetration`] when fixed
/// start poses overlap.
pub fn sample_initial_poses(
    scenario: &Scenario,
    seed: u64,
) -> Result<Vec<Isometry3<f64>>, SimError> {
    check_goals(scenario)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = scenario.randomise;
    let n = scenario.components.len();
    // Fixed starts first, so random ones avoid them.
    let mut poses: Vec<Option<Isometry3<f64>>> =
        scenario.components.iter().map(|c| c.start).collect();
    let placed: Vec<Isometry3<f64>> = poses.iter().flatten().copied().collect();
    if placed.len() == n {
        Table::new(scenario, &placed)?;
        return Ok(placed);
    }
    for (i, spec) in scenario.components.iter().enumerate() {
        if poses[i].is_some() {
            continue;
        }
        let goal = spec.goal.translation.vector;
        let mut found = None;
        for _ in 0..r.max_tries {
            let dx = rng.random_range(-r.offset_x..=r.offset_x);
            let dy = rng.random_range(-r.offset_y..=r.offset_y);
            let yaw = yaw_of(&spec.goal) + rng.random_range(-r.yaw_deg..=r.yaw_deg).to_radians();
            let candidate = table_pose(goal.x + dx, goal.y + dy, goal.z, yaw);
            let p = candidate.translation.vector;
            let reachable = scenario
                .arms
                .iter()
                .any(|a| a.workspace.contains(&p, START_REACH_MARGIN));
            if reachable && !overlaps(scenario, &poses, i, &candidate) {
                found = Some(candidate);
                break;
            }
        }
        match found {
            Some(p) => poses[i] = Some(p),
            None => {
                return Err(SimError::NoInitialPose {
                    component: spec.name.clone(),
                    tries: r.max_tries,
                })
            }
        }
    }
    Ok(poses.into_iter().flatten().collect())
}

/// Check that the assembly is possible: no two goal poses overlap by more
/// than the contact slop.
///
/// # Errors
/// [`SimError::GoalsOverlap`] naming the two components.
pub fn check_goals(scenario: &Scenario) -> Result<(), SimError> {
    let goals: Vec<Isometry3<f64>> = scenario.components.iter().map(|c| c.goal).collect();
    match Table::new(scenario, &goals) {
        Err(SimError::Interpenetration { a, b, depth }) => {
            Err(SimError::GoalsOverlap { a, b, depth })
        }
        Err(other) => Err(other),
        Ok(_) => Ok(()),
    }
}

fn overlaps(
    scenario: &Scenario,
    poses: &[Option<Isometry3<f64>>],
    i: usize,
    candidate: &Isometry3<f64>,
) -> bool {
    use parry3d_f64::query;
    use parry3d_f64::shape::Cuboid;
    let me = Cuboid::new(scenario.components[i].half_extents());
    let slop = scenario.sim.contact_slop;
    poses.iter().enumerate().any(|(j, other)| {
        let Some(other) = other else { return false };
        if j == i {
            return false;
        }
        let them = Cuboid::new(scenario.components[j].half_extents());
        // Keep a little clearance at the start so the first pushes are real.
        match query::distance(candidate, &me, other, &them) {
            Ok(d) => d < slop,
            Err(_) => true,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::Table;

    fn square() -> Scenario {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/square.toml");
        Scenario::load(std::path::Path::new(path)).expect("shipped scenario")
    }

    #[test]
    fn same_seed_same_poses_and_different_seeds_differ() {
        let s = square();
        let a = sample_initial_poses(&s, 7).expect("poses");
        let b = sample_initial_poses(&s, 7).expect("poses");
        let c = sample_initial_poses(&s, 8).expect("poses");
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn sampled_poses_are_apart_reachable_and_within_the_offsets() {
        let s = square();
        for seed in 0..50 {
            let poses = sample_initial_poses(&s, seed).expect("poses");
            Table::new(&s, &poses).expect("no overlap");
            for (spec, p) in s.components.iter().zip(&poses) {
                let d = p.translation.vector - spec.goal.translation.vector;
                assert!(
                    d.x.abs() <= s.randomise.offset_x + 1e-12
                        && d.y.abs() <= s.randomise.offset_y + 1e-12
                );
                assert!(s
                    .arms
                    .iter()
                    .any(|a| a.workspace.contains(&p.translation.vector, 0.0)));
            }
        }
    }

    #[test]
    fn overlapping_goals_are_reported_by_name() {
        let mut s = square();
        s.components[1].goal = s.components[0].goal;
        match sample_initial_poses(&s, 0) {
            Err(SimError::GoalsOverlap { a, b, .. }) => {
                assert_eq!((a.as_str(), b.as_str()), ("beam1", "pinA"))
            }
            other => panic!("expected GoalsOverlap, got {other:?}"),
        }
    }

    #[test]
    fn impossible_randomisation_is_an_error_not_a_hang() {
        let mut s = square();
        s.randomise.offset_x = 0.0;
        s.randomise.offset_y = 0.0;
        s.randomise.max_tries = 5;
        // With zero offsets every part sits at its goal; shrink the arms'
        // sets so no goal is reachable.
        for arm in &mut s.arms {
            arm.workspace.min.z = 0.5;
        }
        assert!(matches!(
            sample_initial_poses(&s, 0),
            Err(SimError::NoInitialPose { .. })
        ));
    }
}
