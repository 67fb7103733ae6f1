//! The TOML shape of a scenario file, as serde reads it (unknown keys and
//! wrong types are errors naming the key, with line and column). Nothing
//! here is checked yet: `check.rs` turns a [`RawFile`] into a
//! [`Scenario`](super::Scenario). The parameter tables without anything to
//! resolve (`[planner]`, `[sim]`, `[runtime]`, `[randomise]`,
//! `[perception.noise]`) are read straight into their own types
//! (`params.rs`). The format is documented in `docs/scenarios.md`.

use std::path::PathBuf;

use serde::Deserialize;

use super::{DetectionNoise, PlannerParams, Randomise, RuntimeParams, ScenarioError, SimParams};
use crate::model::ComponentKind;

/// Read scenario text into its raw shape; `origin` names it in errors.
///
/// # Errors
/// [`ScenarioError::Parse`] with the parser's message.
pub(super) fn read(text: &str, origin: &str) -> Result<RawFile, ScenarioError> {
    toml::from_str(text).map_err(|e| ScenarioError::Parse {
        origin: origin.to_owned(),
        message: e.to_string(),
    })
}

/// `[perception]`: cameras, tags and the simulated detection noise.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPerception {
    #[serde(default)]
    pub(super) camera: Vec<RawCamera>,
    #[serde(default)]
    pub(super) tag: Vec<RawTag>,
    #[serde(default)]
    pub(super) noise: DetectionNoise,
}

/// `[[perception.camera]]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCamera {
    pub(super) name: String,
    /// `[x, y, z, roll_deg, pitch_deg, yaw_deg]`; absent with a head.
    pub(super) pose: Option<[f64; 6]>,
    pub(super) head: Option<RawHead>,
    pub(super) width: Option<u32>,
    pub(super) height: Option<u32>,
    pub(super) hfov_deg: Option<f64>,
    pub(super) intrinsics: Option<PathBuf>,
}

/// `[perception.camera.head]`: a pan/tilt head, angles in degrees.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawHead {
    /// `[x, y, z, roll_deg, pitch_deg, yaw_deg]` of the base in the table.
    pub(super) base: [f64; 6],
    /// The same, of the camera's optical frame in the tilt link.
    pub(super) camera_in_tilt: [f64; 6],
    #[serde(default)]
    pub(super) pan_deg: f64,
    #[serde(default)]
    pub(super) tilt_deg: f64,
    pub(super) sweep: Option<RawSweep>,
}

/// `[perception.camera.head.sweep]`: amplitudes in degrees, period in s.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSweep {
    #[serde(default)]
    pub(super) pan_deg: f64,
    #[serde(default)]
    pub(super) tilt_deg: f64,
    pub(super) period_s: f64,
}

/// `[[perception.tag]]`: `offset` is `[x, y, z, yaw_deg]` in the component frame.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTag {
    pub(super) id: u32,
    pub(super) component: String,
    pub(super) offset: [f64; 4],
    pub(super) size: Option<f64>,
}

/// A whole scenario file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFile {
    pub(super) scenario: RawHeader,
    #[serde(default)]
    pub(super) planner: PlannerParams,
    #[serde(default)]
    pub(super) sim: SimParams,
    #[serde(default)]
    pub(super) randomise: Randomise,
    #[serde(default)]
    pub(super) component: Vec<RawComponent>,
    #[serde(default)]
    pub(super) arm: Vec<RawArm>,
    #[serde(default)]
    pub(super) disturbance: Vec<RawDisturbance>,
    #[serde(default)]
    pub(super) runtime: RuntimeParams,
    #[serde(default)]
    pub(super) perception: RawPerception,
    #[serde(default)]
    pub(super) calibration: RawCalibration,
}

/// `[calibration]`: tags fixed on the table at surveyed poses.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCalibration {
    #[serde(default)]
    pub(super) tag: Vec<RawSurveyedTag>,
    pub(super) board: Option<RawBoard>,
}

/// `[[calibration.tag]]`: `pose` is `[x, y, z, roll_deg, pitch_deg,
/// yaw_deg]`, or `[x, y, yaw_deg]` lying flat on the table.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSurveyedTag {
    pub(super) id: u32,
    pub(super) size: Option<f64>,
    pub(super) pose: Vec<f64>,
}

/// `[calibration.board]`: a printed grid of tags, `origin` as a tag's `pose`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawBoard {
    pub(super) origin: Vec<f64>,
    pub(super) rows: u32,
    pub(super) cols: u32,
    pub(super) size: Option<f64>,
    pub(super) spacing: f64,
    pub(super) first_id: u32,
}

/// `[scenario]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawHeader {
    pub(super) name: String,
    #[serde(default)]
    pub(super) description: String,
    pub(super) steps: u32,
}

/// `[[component]]`: `goal` and `start` are `[x, y, z, yaw_deg]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawComponent {
    pub(super) name: String,
    pub(super) kind: ComponentKind,
    pub(super) size: [f64; 3],
    pub(super) goal: [f64; 4],
    pub(super) start: Option<[f64; 4]>,
}

/// `[[arm]]`: `home` is `[x, y, z, yaw_deg]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawArm {
    pub(super) name: String,
    pub(super) home: [f64; 4],
    pub(super) workspace: RawWorkspace,
    pub(super) reachable: Option<RawWorkspace>,
    pub(super) mount: Option<RawMount>,
}

/// `[arm.mount]`: `base` is `[x, y, z, yaw_deg]` or `[x, y, z, roll_deg, pitch_deg, yaw_deg]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawMount {
    pub(super) model: String,
    pub(super) base: Vec<f64>,
    pub(super) tool_tag: Option<RawToolTag>,
}

/// `[arm.mount] tool_tag`: `offset` is `[x, y, z, roll_deg, pitch_deg,
/// yaw_deg]` of the tag frame in the arm model's tool frame.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawToolTag {
    pub(super) id: u32,
    pub(super) size: Option<f64>,
    pub(super) offset: [f64; 6],
}

/// `[arm.workspace]` or `[arm.reachable]`: a box, optionally cut by a reach sphere.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawWorkspace {
    pub(super) min: [f64; 3],
    pub(super) max: [f64; 3],
    pub(super) reach_base: Option<[f64; 3]>,
    pub(super) reach_radius: Option<f64>,
}

/// `[[disturbance]]`: `pose` is `[x, y, z, yaw_deg]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawDisturbance {
    pub(super) step: u32,
    pub(super) component: String,
    pub(super) pose: [f64; 4],
}

#[cfg(test)]
mod tests {
    use crate::scenario::fixture::MINIMAL;
    use crate::scenario::Scenario;

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key() {
        let e = Scenario::parse(
            &MINIMAL.replace("kind = \"beam\"", "kind = \"beam\"\nsise = 3"),
            "<test>",
        )
        .expect_err("unknown key");
        assert!(e.to_string().contains("sise"), "{e}");
        let e = Scenario::parse(&MINIMAL.replace("steps = 10", "steps = \"ten\""), "<test>")
            .expect_err("wrong type");
        assert!(e.to_string().contains("steps"), "{e}");
        let e = Scenario::parse(
            &MINIMAL.replace("kind = \"beam\"", "kind = \"gear\""),
            "<test>",
        )
        .expect_err("unknown kind");
        assert!(
            e.to_string().contains("gear") || e.to_string().contains("kind"),
            "{e}"
        );
    }
}
