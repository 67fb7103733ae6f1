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
/// [`SimError::NoInitialPose`] when a component finds no valid pose within
/// `randomise.max_tries`, or [`SimError::Interpenetration`] when fixed
/// start poses overlap.
pub fn sample_initial_poses(scenario: &Scenario, seed: u64) -> Result<Vec<Isometry3<f64>>, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = scenario.randomise;
    let n = scenario.components.len();
    // Fixed starts first, so random ones avoid them.
    let mut poses: Vec<Option<Isometry3<f64>>> = scenario.components.iter().map(|c| c.start).collect();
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

fn overlaps(scenario: &Scenario, poses: &[Option<Isometry3<f64>>], i: usize, candidate: &Isometry3<f64>) -> bool {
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
