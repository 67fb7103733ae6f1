//! Scenario files (TOML): components with goals, arms with workspaces,
//! randomisation of initial poses, thresholds, step size and step count.
//! The format is documented in `docs/scenarios.md`.
//!
//! Loading is two-stage: serde reads the raw file (`raw.rs`; unknown keys
//! are errors), then every value is checked and resolved into a
//! [`Scenario`] (`check.rs`), the first bad one reported by its field path,
//! e.g. `component[2].size`. What a file leaves out is filled in from
//! `defaults.rs`: parameter values, the camera rig, the tags. The resolved
//! types are here, in `params.rs` (the parameter tables) and in
//! `perception.rs` (cameras, heads and tags); the calibration tags
//! (`[calibration]`, `[arm.mount] tool_tag`) are checked in
//! `calibration.rs`, and [`write_calibrated`] (`write.rs`) writes calibrated
//! poses back into a file's text.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use crate::model::{ArmSpec, ComponentId, ComponentSpec};

mod calibration;
mod check;
mod defaults;
mod params;
mod perception;
mod raw;
mod write;

pub use calibration::{SurveyedTagSpec, ToolTagSpec, MAX_BOARD_TAGS};
pub use check::ARM_MODELS;
pub use defaults::{
    default_cameras, default_tag_size, DEFAULT_CAMERA, DEFAULT_CAMERA_HEIGHT,
    DEFAULT_CAMERA_MARGIN, DEFAULT_CAMERA_OVERLAP,
};
pub use params::{DetectionNoise, PlannerParams, Randomise, RuntimeParams, SimParams};
pub use perception::{CameraSpec, HeadSweep, PanTiltHead, Perception, TagSpec, MAX_FRAME_PIXELS};
pub use write::{write_calibrated, CalibrationUpdates, CameraUpdate, HeadUpdate, MountUpdate};

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error (in the message, not a source: printed once).
        error: std::io::Error,
    },
    /// The file is not valid TOML or does not match the format.
    #[error("scenario {origin} is not a valid scenario file: {message}")]
    Parse {
        /// File path or `<string>`.
        origin: String,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A process was asked to run an arm the scenario does not have.
    #[error("scenario {origin} has no arm `{arm}` (its arms: {known})")]
    UnknownArm {
        /// File path.
        origin: String,
        /// The name asked for.
        arm: String,
        /// The scenario's arm names, comma-separated.
        known: String,
    },
    /// A calibration cannot be written back into the scenario text
    /// ([`write_calibrated`]).
    #[error("scenario write-back: {reason}")]
    WriteBack {
        /// What is missing or wrong.
        reason: String,
    },
    /// A value is out of range or inconsistent.
    #[error("scenario {origin}: field `{field}` {reason}")]
    Invalid {
        /// File path or `<string>`.
        origin: String,
        /// Path of the offending field, e.g. `component[2].size`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl ScenarioError {
    /// The field path of an [`ScenarioError::Invalid`] error.
    #[must_use]
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// A person moving a component at a given step.
#[derive(Debug, Clone, PartialEq)]
pub struct Disturbance {
    /// Simulation step at which it happens (before the planners tick).
    pub step: u32,
    /// The component moved.
    pub component: ComponentId,
    /// Where it is put.
    pub pose: Isometry3<f64>,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Number of planner steps in a run.
    pub steps: u32,
    /// Planner parameters.
    pub planner: PlannerParams,
    /// Simulation parameters.
    pub sim: SimParams,
    /// Initial pose randomisation.
    pub randomise: Randomise,
    /// Components, indexed by [`ComponentId`].
    pub components: Vec<ComponentSpec>,
    /// Arms, indexed by [`ArmId`](crate::ArmId).
    pub arms: Vec<ArmSpec>,
    /// Scheduled disturbances, sorted by step.
    pub disturbances: Vec<Disturbance>,
    /// Rates, limits and timeouts of a running cell.
    pub runtime: RuntimeParams,
    /// Cameras and tags.
    pub perception: Perception,
    /// Tags fixed on the table at surveyed poses (`[[calibration.tag]]`,
    /// then the `[calibration.board]`'s), for calibrating the cameras.
    pub calibration: Vec<SurveyedTagSpec>,
}

impl Scenario {
    /// Load and validate a scenario file.
    ///
    /// # Errors
    /// [`ScenarioError`] when the file cannot be read, parsed or validated.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|error| ScenarioError::Io {
            path: path.to_owned(),
            error,
        })?;
        let mut scenario = Self::parse(&text, &path.display().to_string())?;
        // Calibration files named relative to the scenario file.
        let dir = path.parent().unwrap_or_else(|| Path::new(""));
        for camera in &mut scenario.perception.cameras {
            if let Some(file) = camera.intrinsics.as_mut() {
                if file.is_relative() {
                    *file = dir.join(&*file);
                }
            }
        }
        Ok(scenario)
    }

    /// Parse and validate scenario text; `origin` names it in errors.
    ///
    /// # Errors
    /// [`ScenarioError::Parse`] or [`ScenarioError::Invalid`].
    pub fn parse(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        check::resolve(raw::read(text, origin)?, origin)
    }

    /// This scenario with the simulator's gravity and/or hand collider
    /// turned on (a command-line override; `false` leaves a setting as the
    /// file has it), checked as a file saying so would be.
    ///
    /// # Errors
    /// [`ScenarioError::Invalid`] when gravity is asked for and a goal
    /// rests on nothing.
    pub fn with_table_physics(
        mut self,
        gravity: bool,
        hand_collider: bool,
    ) -> Result<Self, ScenarioError> {
        self.sim.gravity |= gravity;
        self.sim.hand_collider |= hand_collider;
        let origin = format!("{} (with --gravity)", self.name);
        check::Checker { origin: &origin }.goals_supported(&self.sim, &self.components)?;
        Ok(self)
    }

    /// The component with this name.
    #[must_use]
    pub fn component_by_name(&self, name: &str) -> Option<&ComponentSpec> {
        self.components.iter().find(|c| c.name == name)
    }

    /// The arm with this name.
    #[must_use]
    pub fn arm_by_name(&self, name: &str) -> Option<&ArmSpec> {
        self.arms.iter().find(|a| a.name == name)
    }

    /// Load a scenario for the process of one arm (agent, bridge).
    ///
    /// # Errors
    /// What [`Scenario::load`] returns, or [`ScenarioError::UnknownArm`].
    pub fn load_for_arm(path: &Path, arm: &str) -> Result<(Self, ArmSpec), ScenarioError> {
        let scenario = Self::load(path)?;
        let Some(spec) = scenario.arm_by_name(arm).cloned() else {
            return Err(ScenarioError::UnknownArm {
                origin: path.display().to_string(),
                arm: arm.to_owned(),
                known: scenario
                    .arms
                    .iter()
                    .map(|a| a.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        };
        Ok((scenario, spec))
    }
}

/// The smallest valid scenario and a probe for the field an invalid one is
/// refused for, shared by the tests of this module's files.
#[cfg(test)]
mod fixture {
    use super::Scenario;

    pub(super) const MINIMAL: &str = r#"
[scenario]
name = "t"
steps = 10

[[component]]
name = "b"
kind = "beam"
size = [0.5, 0.042, 0.042]
goal = [0.0, 0.0, 0.021, 0.0]

[[arm]]
name = "left"
home = [0.0, 0.0, 0.3, 0.0]
[arm.workspace]
min = [-1.0, -1.0, 0.0]
max = [1.0, 1.0, 0.6]
"#;

    /// The field path `text` is refused for (or the whole error when it
    /// names none).
    pub(super) fn field_of(text: &str) -> String {
        match Scenario::parse(text, "<test>") {
            Err(e) => e
                .field()
                .map(str::to_owned)
                .unwrap_or_else(|| e.to_string()),
            Ok(_) => panic!("accepted an invalid scenario"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::fixture::{field_of, MINIMAL};

    #[test]
    fn a_cameras_calibration_file_is_found_next_to_the_scenario() {
        let camera = |file: &str| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\npose = [0, 0, 1.5, 180, 0, 0]\nintrinsics = \"{file}\"\n")
        };
        let dir = std::env::temp_dir().join(format!("bgbg-calib-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("cell.toml");
        std::fs::write(&path, camera("calib/top.yaml")).expect("write");
        let s = Scenario::load(&path).expect("loads");
        assert_eq!(
            s.perception.cameras[0].intrinsics.as_deref(),
            Some(dir.join("calib/top.yaml").as_path())
        );
        std::fs::write(&path, camera("/etc/top.yaml")).expect("write");
        let s = Scenario::load(&path).expect("loads");
        assert_eq!(
            s.perception.cameras[0].intrinsics.as_deref(),
            Some(Path::new("/etc/top.yaml"))
        );
        let _ = std::fs::remove_dir_all(&dir);
        // From text alone a relative name is kept as written.
        let s = Scenario::parse(&camera("top.yaml"), "<test>").expect("parses");
        assert_eq!(
            s.perception.cameras[0].intrinsics.as_deref(),
            Some(Path::new("top.yaml"))
        );
        assert_eq!(field_of(&camera("")), "perception.camera[0].intrinsics");
        assert_eq!(
            Scenario::parse(MINIMAL, "<test>")
                .expect("parses")
                .perception
                .cameras[0]
                .intrinsics,
            None
        );
    }

    #[test]
    fn missing_file_is_an_io_error() {
        let e = Scenario::load(Path::new("/nonexistent/scenario.toml")).expect_err("missing");
        assert!(matches!(e, ScenarioError::Io { .. }));
    }

    #[test]
    fn an_arm_process_for_an_arm_the_scenario_lacks_is_refused_with_the_known_names() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/square.toml");
        let (scenario, right) = Scenario::load_for_arm(&path, "right").expect("right arm");
        assert_eq!(right, scenario.arms[1]);
        let e = Scenario::load_for_arm(&path, "middle").expect_err("no such arm");
        assert!(matches!(e, ScenarioError::UnknownArm { .. }));
        let text = e.to_string();
        assert!(
            text.contains("`middle`") && text.contains("left, right"),
            "{text}"
        );
    }
}
