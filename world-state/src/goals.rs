//! Goal sets: the operator-defined target poses, recorded from the current
//! component poses (`bgbg goals record`) and reused (`world-state --goals`).
//!
//! ```toml
//! # bgbg goal set
//! [[goal]]
//! component = "beam1"
//! pose = [0.0, 0.0, 0.04, 0.0]   # x, y, z (m), yaw (degrees)
//! ```

use std::path::Path;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::feature::{table_pose, yaw_of};
use crate::scenario::Scenario;

/// Why a goal set could not be read or applied.
#[derive(Debug, thiserror::Error)]
pub enum GoalsError {
    /// File system.
    #[error("goal set {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The OS error (in the message, not a source: printed once).
        error: std::io::Error,
    },
    /// Not a goal set.
    #[error("goal set {path} is not valid: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalFile {
    goal: Vec<GoalEntry>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalEntry {
    component: String,
    pose: [f64; 4],
}

/// Write a goal set: one pose per component, by name.
///
/// # Errors
/// [`GoalsError::Io`].
pub fn save(
    path: &Path,
    scenario: &Scenario,
    poses: &[(usize, Isometry3<f64>)],
) -> Result<(), GoalsError> {
    let file = GoalFile {
        goal: poses
            .iter()
            .filter_map(|(i, p)| {
                let c = scenario.components.get(*i)?;
                let t = p.translation.vector;
                Some(GoalEntry {
                    component: c.name.clone(),
                    pose: [t.x, t.y, t.z, yaw_of(p).to_degrees()],
                })
            })
            .collect(),
    };
    let text = toml::to_string(&file).map_err(|e| GoalsError::Parse {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    std::fs::write(path, format!("# bgbg goal set\n{text}")).map_err(|error| GoalsError::Io {
        path: path.display().to_string(),
        error,
    })
}

/// Read a goal set and replace the goals of the named components.
///
/// # Errors
/// [`GoalsError`] for unreadable files, unknown components or bad numbers.
pub fn apply(path: &Path, scenario: &mut Scenario) -> Result<usize, GoalsError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| GoalsError::Io {
        path: name.clone(),
        error,
    })?;
    let file: GoalFile = toml::from_str(&text).map_err(|e| GoalsError::Parse {
        path: name.clone(),
        message: e.to_string(),
    })?;
    for (i, g) in file.goal.iter().enumerate() {
        if !g.pose.iter().all(|v| v.is_finite()) {
            return Err(GoalsError::Parse {
                path: name,
                message: format!("goal[{i}].pose must contain only finite numbers"),
            });
        }
        let Some(c) = scenario
            .components
            .iter_mut()
            .find(|c| c.name == g.component)
        else {
            return Err(GoalsError::Parse {
                path: name,
                message: format!("goal[{i}].component names no component: `{}`", g.component),
            });
        };
        c.goal = table_pose(g.pose[0], g.pose[1], g.pose[2], g.pose[3].to_radians());
    }
    Ok(file.goal.len())
}
