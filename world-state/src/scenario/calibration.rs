//! Tags for calibrating a cell (`[calibration]`, `[arm.mount] tool_tag`):
//! tags fixed on the table at surveyed poses, or a printed board of them,
//! from which a camera's pose in the table frame is solved, and a tag on
//! each gripper, from which an arm's base is. Checked here; the format is
//! documented in `docs/scenarios.md`.

use std::collections::HashMap;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::check::Checker;
use super::raw::{RawCalibration, RawToolTag};
use super::{ScenarioError, TagSpec};
use crate::feature::table_pose;
use crate::model::ArmSpec;

/// Most tags a `[calibration.board]` expands into.
pub const MAX_BOARD_TAGS: u32 = 1024;

/// A tag fixed on the table at a surveyed pose (`[[calibration.tag]]`, or
/// one of a `[calibration.board]`'s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SurveyedTagSpec {
    /// Tag id.
    pub id: u32,
    /// Edge of the tag's black square, m.
    pub size: f64,
    /// The tag frame (x along the printed columns, y up the rows, z out of
    /// the printed face) in the table frame.
    pub pose: Isometry3<f64>,
}

/// A tag fixed to an arm's gripper (`[arm.mount] tool_tag`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolTagSpec {
    /// Tag id.
    pub id: u32,
    /// Edge of the tag's black square, m.
    pub size: f64,
    /// The tag frame in the arm model's tool frame (the frame
    /// `kinova_bridge::gen3::ArmModel::fk` returns: the 2F-85's
    /// `tool_frame`, 0.120 m past the flange along its z axis, z pointing
    /// out of the gripper between the fingers); the tag is at
    /// `base · fk(q) · offset` in the table frame.
    pub offset: Isometry3<f64>,
}

/// Where a tag id is already used, to name it when it is used again.
type IdOwners = HashMap<u32, String>;

impl Checker<'_> {
    /// A surveyed pose: `[x, y, z, roll, pitch, yaw]` (fixed axes,
    /// `Rz·Ry·Rx`, degrees) or `[x, y, yaw]` for a tag lying flat on the
    /// table (face up, at `z = table_height`).
    fn surveyed_pose(
        &self,
        field: &str,
        p: &[f64],
        table_height: f64,
    ) -> Result<Isometry3<f64>, ScenarioError> {
        self.finite(field, p)?;
        match *p {
            [x, y, yaw] => Ok(table_pose(x, y, table_height, yaw.to_radians())),
            [_, _, _, _, _, _] => self.mount_base(field, p),
            _ => Err(self.fail(
                field,
                format!(
                    "has {} values: give [x, y, z, roll, pitch, yaw] or, for a tag lying flat \
                     on the table, [x, y, yaw]",
                    p.len()
                ),
            )),
        }
    }

    /// A calibration tag's size: as given, else the size every
    /// `[[perception.tag]]` shares.
    fn calibration_tag_size(
        &self,
        field: &str,
        size: Option<f64>,
        tags: &[TagSpec],
    ) -> Result<f64, ScenarioError> {
        if let Some(s) = size {
            self.positive(field, s)?;
            return Ok(s);
        }
        match tags.split_first() {
            Some((first, rest)) if rest.iter().all(|t| t.size == first.size) => Ok(first.size),
            _ => Err(self.fail(
                field,
                "is missing, and the scenario's tags have no one size to default to",
            )),
        }
    }

    /// Record `id` as used by `who`; an id used before is an error at
    /// `field` naming both.
    fn claim_id(
        &self,
        owners: &mut IdOwners,
        id: u32,
        field: &str,
        who: String,
    ) -> Result<(), ScenarioError> {
        if let Some(owner) = owners.get(&id) {
            return Err(self.fail(
                field,
                format!(
                    "({who}): tag id {id} is already used by {owner}; every tag of a cell needs \
                     its own id"
                ),
            ));
        }
        owners.insert(id, who);
        Ok(())
    }

    /// An `[arm.mount] tool_tag`, its id not checked yet ([`Self::calibration`]).
    pub(super) fn tool_tag(
        &self,
        field: &str,
        raw: &RawToolTag,
        tags: &[TagSpec],
    ) -> Result<ToolTagSpec, ScenarioError> {
        Ok(ToolTagSpec {
            id: raw.id,
            size: self.calibration_tag_size(&format!("{field}.size"), raw.size, tags)?,
            offset: self.mount_base(&format!("{field}.offset"), &raw.offset)?,
        })
    }

    /// `[calibration]`: the surveyed tags, then the board's (row-major from
    /// `first_id`), with every id unique among them, the component tags
    /// (`tags`) and the arms' tool tags.
    pub(super) fn calibration(
        &self,
        raw: &RawCalibration,
        tags: &[TagSpec],
        arms: &[ArmSpec],
        table_height: f64,
    ) -> Result<Vec<SurveyedTagSpec>, ScenarioError> {
        let mut owners = IdOwners::new();
        for (i, t) in tags.iter().enumerate() {
            owners.insert(
                t.id,
                format!("component tag {i} (`perception.tag`, or a default one)"),
            );
        }
        for a in arms {
            if let Some(tool) = a.mount.as_ref().and_then(|m| m.tool_tag.as_ref()) {
                let field = format!("arm[{}].mount.tool_tag.id", a.id.0);
                self.claim_id(
                    &mut owners,
                    tool.id,
                    &field,
                    format!("the tool tag of `{}`", a.name),
                )?;
            }
        }
        let mut out = Vec::new();
        for (i, t) in raw.tag.iter().enumerate() {
            let field = format!("calibration.tag[{i}]");
            self.claim_id(&mut owners, t.id, &format!("{field}.id"), field.clone())?;
            out.push(SurveyedTagSpec {
                id: t.id,
                size: self.calibration_tag_size(&format!("{field}.size"), t.size, tags)?,
                pose: self.surveyed_pose(&format!("{field}.pose"), &t.pose, table_height)?,
            });
        }
        if let Some(b) = &raw.board {
            let origin = self.surveyed_pose("calibration.board.origin", &b.origin, table_height)?;
            let size = self.calibration_tag_size("calibration.board.size", b.size, tags)?;
            if b.rows == 0
                || b.cols == 0
                || u64::from(b.rows) * u64::from(b.cols) > u64::from(MAX_BOARD_TAGS)
            {
                return Err(self.fail(
                    "calibration.board.rows",
                    format!(
                        "rows and cols must be at least 1, with at most {MAX_BOARD_TAGS} tags \
                         (got {} × {})",
                        b.rows, b.cols
                    ),
                ));
            }
            if !(b.spacing.is_finite() && b.spacing > size) {
                return Err(self.fail(
                    "calibration.board.spacing",
                    format!(
                        "({}) must be finite and more than the tag size ({size}): it is the \
                         distance between neighbouring tags' centres",
                        b.spacing
                    ),
                ));
            }
            for r in 0..b.rows {
                for c in 0..b.cols {
                    let Some(id) = b.first_id.checked_add(r * b.cols + c) else {
                        return Err(self.fail("calibration.board.first_id", "ids overflow"));
                    };
                    self.claim_id(
                        &mut owners,
                        id,
                        "calibration.board.first_id",
                        format!("the board's tag at row {r}, col {c}"),
                    )?;
                    out.push(SurveyedTagSpec {
                        id,
                        size,
                        pose: origin
                            * Isometry3::translation(
                                f64::from(c) * b.spacing,
                                f64::from(r) * b.spacing,
                                0.0,
                            ),
                    });
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use crate::scenario::fixture::{field_of, MINIMAL};
    use crate::scenario::Scenario;

    fn parse(text: &str) -> Scenario {
        Scenario::parse(text, "<test>").expect("valid scenario")
    }

    /// MINIMAL's arm mounted, with `tool_tag` (a TOML inline table) when given.
    fn mounted(tool_tag: &str) -> String {
        MINIMAL.replace(
            "[arm.workspace]",
            &format!(
                "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [-0.7, 0.0, 0.3, 0.0]\n{tool_tag}\n[arm.workspace]"
            ),
        )
    }

    #[test]
    fn surveyed_tags_are_posed_in_the_table_frame_flat_or_in_six_values() {
        let text = format!(
            "{MINIMAL}\n[[calibration.tag]]\nid = 100\nsize = 0.06\npose = [0.2, -0.1, 0.0, 0.0, 0.0, 90.0]\n\
             [[calibration.tag]]\nid = 101\npose = [0.3, 0.4, 30.0]\n\
             [[calibration.tag]]\nid = 102\nsize = 0.05\npose = [0.0, 0.5, 0.1, 90.0, 0.0, 0.0]\n\
             [sim]\ntable_height = 0.02\n"
        );
        let s = parse(&text);
        let ids: Vec<u32> = s.calibration.iter().map(|t| t.id).collect();
        assert_eq!(ids, [100, 101, 102]);
        let t = &s.calibration[0];
        assert_eq!(t.size, 0.06);
        assert!((t.pose.translation.vector - Vector3::new(0.2, -0.1, 0.0)).norm() < 1e-12);
        assert!((t.pose.rotation * Vector3::x() - Vector3::y()).norm() < 1e-12);
        // Flat: on the table's plane, face up, turned by its yaw; the size
        // is the one every component tag has (0.8 × 0.042).
        let flat = &s.calibration[1];
        assert!((flat.size - 0.0336).abs() < 1e-12);
        assert!((flat.pose.translation.vector - Vector3::new(0.3, 0.4, 0.02)).norm() < 1e-12);
        assert!((flat.pose.rotation * Vector3::z() - Vector3::z()).norm() < 1e-12);
        let x = flat.pose.rotation * Vector3::x();
        assert!((x.y.atan2(x.x).to_degrees() - 30.0).abs() < 1e-9);
        // Rolled 90°: standing up, its face toward −y.
        let standing = &s.calibration[2];
        assert!((standing.pose.rotation * Vector3::z() + Vector3::y()).norm() < 1e-12);
        assert!(parse(MINIMAL).calibration.is_empty());
    }

    #[test]
    fn a_board_expands_row_major_from_its_first_id() {
        let text = format!(
            "{MINIMAL}\n[calibration.board]\norigin = [0.1, 0.2, 0.0, 0.0, 0.0, 90.0]\nrows = 2\ncols = 3\nsize = 0.04\nspacing = 0.06\nfirst_id = 200\n\
             [[calibration.tag]]\nid = 10\npose = [0.0, 0.0, 0.0]\n"
        );
        let s = parse(&text);
        // The listed tags first, then the board's.
        let ids: Vec<u32> = s.calibration.iter().map(|t| t.id).collect();
        assert_eq!(ids, [10, 200, 201, 202, 203, 204, 205]);
        // Tag (row 1, col 2) is 2 spacings along the board's x and one
        // along its y; the board is turned 90°, so its x is the table's y.
        let t = &s.calibration[6];
        let expected = Point3::new(0.1 - 0.06, 0.2 + 0.12, 0.0);
        assert!((Point3::from(t.pose.translation.vector) - expected).norm() < 1e-12);
        assert_eq!(t.size, 0.04);
        assert_eq!(t.pose.rotation, s.calibration[1].pose.rotation);
    }

    #[test]
    fn a_tool_tag_is_posed_in_the_tool_frame() {
        let s = parse(&mounted(
            "tool_tag = { id = 300, size = 0.04, offset = [0.04, 0.0, -0.07, 0.0, 135.0, 0.0] }",
        ));
        let tool = s.arms[0]
            .mount
            .as_ref()
            .and_then(|m| m.tool_tag.as_ref())
            .expect("a tool tag");
        assert_eq!((tool.id, tool.size), (300, 0.04));
        assert!((tool.offset.translation.vector - Vector3::new(0.04, 0.0, -0.07)).norm() < 1e-12);
        let face = tool.offset.rotation * Vector3::z();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((face - Vector3::new(h, 0.0, -h)).norm() < 1e-12, "{face}");
        // Without a size: the component tags' one.
        let s = parse(&mounted(
            "tool_tag = { id = 300, offset = [0, 0, 0, 0, 0, 0] }",
        ));
        let size = s.arms[0]
            .mount
            .as_ref()
            .and_then(|m| m.tool_tag.as_ref())
            .map(|t| t.size);
        assert!(size.is_some_and(|v| (v - 0.0336).abs() < 1e-12));
        assert_eq!(
            parse(&mounted("")).arms[0]
                .mount
                .as_ref()
                .and_then(|m| m.tool_tag.clone()),
            None
        );
    }

    #[test]
    fn bad_calibration_tags_are_refused_naming_the_field() {
        let tag = |body: &str| format!("{MINIMAL}\n[[calibration.tag]]\n{body}\n");
        assert_eq!(
            field_of(&tag("id = 100\npose = [0.0, nan, 0.0]")),
            "calibration.tag[0].pose"
        );
        assert_eq!(
            field_of(&tag("id = 100\npose = [0.0, 0.0, 0.0, 0.0]")),
            "calibration.tag[0].pose"
        );
        assert_eq!(
            field_of(&tag("id = 100\nsize = -0.05\npose = [0.0, 0.0, 0.0]")),
            "calibration.tag[0].size"
        );
        assert_eq!(
            field_of(&tag("id = 100\nsize = inf\npose = [0.0, 0.0, 0.0]")),
            "calibration.tag[0].size"
        );
        // Ids: unique among themselves, and apart from the component tags'
        // (here the default ones, 0 and 1) and the tool tags'.
        let twice = format!(
            "{}[[calibration.tag]]\nid = 100\npose = [0.1, 0.0, 0.0]\n",
            tag("id = 100\npose = [0.0, 0.0, 0.0]")
        );
        assert_eq!(field_of(&twice), "calibration.tag[1].id");
        let e = Scenario::parse(&tag("id = 1\npose = [0.0, 0.0, 0.0]"), "<test>")
            .expect_err("a component tag's id");
        assert_eq!(e.field(), Some("calibration.tag[0].id"));
        assert!(e.to_string().contains("component tag 1"), "{e}");
        let with_tool = format!(
            "{}\n[[calibration.tag]]\nid = 300\npose = [0.0, 0.0, 0.0]\n",
            mounted("tool_tag = { id = 300, offset = [0, 0, 0, 0, 0, 0] }")
        );
        let e = Scenario::parse(&with_tool, "<test>").expect_err("the tool tag's id");
        assert_eq!(e.field(), Some("calibration.tag[0].id"));
        assert!(e.to_string().contains("tool tag of `left`"), "{e}");
        // Unknown keys are refused by name.
        let e = Scenario::parse(&tag("id = 100\npose = [0.0, 0.0, 0.0]\nsise = 1"), "<test>")
            .expect_err("unknown key");
        assert!(e.to_string().contains("sise"), "{e}");
        // No size and component tags of two sizes: nothing to default to.
        let mixed = format!(
            "{MINIMAL}\n[[perception.tag]]\nid = 0\ncomponent = \"b\"\noffset = [0.1, 0.0, 0.021, 0.0]\nsize = 0.03\n\
             [[perception.tag]]\nid = 1\ncomponent = \"b\"\noffset = [-0.1, 0.0, 0.021, 0.0]\nsize = 0.02\n\
             [[calibration.tag]]\nid = 100\npose = [0.0, 0.0, 0.0]\n"
        );
        assert_eq!(field_of(&mixed), "calibration.tag[0].size");
    }

    #[test]
    fn a_bad_board_or_tool_tag_is_refused_naming_the_field() {
        let board = |rows: u32, spacing: &str, first_id: u32| {
            format!(
                "{MINIMAL}\n[calibration.board]\norigin = [0.0, 0.0, 0.0]\nrows = {rows}\ncols = 2\nsize = 0.05\nspacing = {spacing}\nfirst_id = {first_id}\n"
            )
        };
        assert!(Scenario::parse(&board(2, "0.07", 100), "<test>").is_ok());
        assert_eq!(field_of(&board(0, "0.07", 100)), "calibration.board.rows");
        assert_eq!(
            field_of(&board(1000, "0.07", 100)),
            "calibration.board.rows"
        );
        assert_eq!(
            field_of(&board(2, "0.05", 100)),
            "calibration.board.spacing"
        );
        assert_eq!(field_of(&board(2, "nan", 100)), "calibration.board.spacing");
        // Ids 0..3 meet the default component tags 0 and 1.
        let e = Scenario::parse(&board(2, "0.07", 0), "<test>").expect_err("ids taken");
        assert_eq!(e.field(), Some("calibration.board.first_id"));
        assert!(e.to_string().contains("row 0, col 0"), "{e}");
        assert_eq!(
            field_of(&board(2, "0.07", u32::MAX)),
            "calibration.board.first_id"
        );
        assert_eq!(
            field_of(
                &board(2, "0.07", 100).replace("origin = [0.0, 0.0, 0.0]", "origin = [0.0, 0.0]")
            ),
            "calibration.board.origin"
        );
        // Tool tags: finite offsets, positive sizes, ids of their own.
        assert_eq!(
            field_of(&mounted(
                "tool_tag = { id = 300, offset = [0, 0, nan, 0, 0, 0] }"
            )),
            "arm[0].mount.tool_tag.offset"
        );
        assert_eq!(
            field_of(&mounted(
                "tool_tag = { id = 300, size = 0.0, offset = [0, 0, 0, 0, 0, 0] }"
            )),
            "arm[0].mount.tool_tag.size"
        );
        assert_eq!(
            field_of(&mounted(
                "tool_tag = { id = 0, offset = [0, 0, 0, 0, 0, 0] }"
            )),
            "arm[0].mount.tool_tag.id"
        );
        let two_arms = mounted("tool_tag = { id = 300, offset = [0, 0, 0, 0, 0, 0] }").replace(
            "[[arm]]\nname = \"left\"",
            "[[arm]]\nname = \"right\"\nhome = [0.0, 0.0, 0.3, 0.0]\n[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [0.7, 0.0, 0.3, 180.0]\ntool_tag = { id = 300, offset = [0, 0, 0, 0, 0, 0] }\n[arm.workspace]\nmin = [-1.0, -1.0, 0.0]\nmax = [1.0, 1.0, 0.6]\n\n[[arm]]\nname = \"left\"",
        );
        let e = Scenario::parse(&two_arms, "<test>").expect_err("one id on two grippers");
        assert_eq!(e.field(), Some("arm[1].mount.tool_tag.id"));
        assert!(e.to_string().contains("tool tag of `right`"), "{e}");
    }

    #[test]
    fn the_calibration_fixture_parses_with_its_cameras_table_tags_and_tool_tags() {
        // Every camera sees every one of its table tags: sim's tests
        // (`sim/src/world/tool_tags.rs`), which have the camera model.
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/calibration-truth.toml");
        let s = Scenario::load(&path).expect("calibration-truth.toml");
        let cameras: Vec<&str> = s
            .perception
            .cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect();
        assert_eq!(cameras, ["top", "side"]);
        let ids: Vec<u32> = s.calibration.iter().map(|t| t.id).collect();
        assert_eq!(ids, (100..108).collect::<Vec<_>>());
        assert!(s
            .calibration
            .iter()
            .all(|t| t.size == 0.07 && t.pose.translation.z == 0.0));
        let tools: Vec<(u32, f64)> = s
            .arms
            .iter()
            .filter_map(|a| a.mount.as_ref()?.tool_tag.as_ref().map(|t| (t.id, t.size)))
            .collect();
        assert_eq!(tools, [(200, 0.04), (201, 0.04)]);
        // The square of square-in-view.toml.
        assert_eq!(s.components.len(), 8);
    }
}
