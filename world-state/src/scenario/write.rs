//! The write-back of a calibration into scenario text: a camera's `pose`, a
//! head's `camera_in_tilt` (and `base`), an arm's `[arm.mount] base`, set
//! in place with `toml_edit` so every comment, blank line and other value
//! stays byte for byte, each changed value under a comment line saying
//! what was calibrated. Text in, text out: the caller writes the file.

use nalgebra::Isometry3;
use toml_edit::{Array, DocumentMut, Item, Table, Value};

use super::{Scenario, ScenarioError};

/// The start of the comment line written above a calibrated value; such
/// lines from an earlier write-back are replaced, not piled up.
const MARK: &str = "# calibrated ";

/// A calibrated pose of a fixed camera (`[[perception.camera]] pose`).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraUpdate {
    /// The camera's `name`.
    pub camera: String,
    /// Its optical frame in the table frame.
    pub pose: Isometry3<f64>,
    /// The comment's text after `# calibrated `, e.g. `camera top pose
    /// (rms 0.21 px, 40 frames)`.
    pub note: String,
}

/// A calibrated pan/tilt head (`[perception.camera.head]`).
#[derive(Debug, Clone, PartialEq)]
pub struct HeadUpdate {
    /// The `name` of the camera on the head.
    pub camera: String,
    /// The camera's optical frame in the tilt link (`camera_in_tilt`).
    pub camera_in_tilt: Isometry3<f64>,
    /// The head's base in the table frame (`base`), when calibrated too.
    pub base: Option<Isometry3<f64>>,
    /// The comment's text after `# calibrated `.
    pub note: String,
}

/// A calibrated arm base (`[arm.mount] base`).
#[derive(Debug, Clone, PartialEq)]
pub struct MountUpdate {
    /// The arm's `name`.
    pub arm: String,
    /// Its base in the table frame.
    pub base: Isometry3<f64>,
    /// The comment's text after `# calibrated `.
    pub note: String,
}

/// What a calibration changes in a scenario file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CalibrationUpdates {
    /// Fixed cameras' poses.
    pub cameras: Vec<CameraUpdate>,
    /// Pan/tilt heads.
    pub heads: Vec<HeadUpdate>,
    /// Arm bases.
    pub mounts: Vec<MountUpdate>,
}

/// `original_text` (a scenario file) with `updates` written in: each
/// changed value replaced in place as `[x, y, z, roll_deg, pitch_deg,
/// yaw_deg]` (fixed axes `Rz·Ry·Rx`; positions to the micrometre, angles
/// to 1e-6 degree; a mount base of four values becomes six) under a line
/// `# calibrated <note>`, and every other byte as it was. The result is
/// checked by parsing it as a scenario.
///
/// # Errors
/// [`ScenarioError::Parse`] when the original is not TOML, or the result
/// not a valid scenario; [`ScenarioError::WriteBack`] when a named camera,
/// head or arm mount is not written in the text (a default camera, a
/// camera with a head given a pose, an arm without `[arm.mount]`).
pub fn write_calibrated(
    original_text: &str,
    updates: &CalibrationUpdates,
) -> Result<String, ScenarioError> {
    let mut doc: DocumentMut =
        original_text
            .parse()
            .map_err(|e: toml_edit::TomlError| ScenarioError::Parse {
                origin: "<write-back>".to_owned(),
                message: e.to_string(),
            })?;
    let fail = |reason: String| ScenarioError::WriteBack { reason };
    for u in &updates.cameras {
        let camera = named(&mut doc, &["perception", "camera"], &u.camera)
            .ok_or_else(|| fail(not_written("[[perception.camera]]", &u.camera)))?;
        if camera.contains_key("head") {
            return Err(fail(format!(
                "camera `{}` sits on a head: calibrate its head, not a pose",
                u.camera
            )));
        }
        replace(camera, None, "pose", &u.pose, &u.note)
            .map_err(|r| fail(format!("camera `{}`: {r}", u.camera)))?;
    }
    for u in &updates.heads {
        let camera = named(&mut doc, &["perception", "camera"], &u.camera)
            .ok_or_else(|| fail(not_written("[[perception.camera]]", &u.camera)))?;
        replace(
            camera,
            Some("head"),
            "camera_in_tilt",
            &u.camera_in_tilt,
            &u.note,
        )
        .map_err(|r| fail(format!("camera `{}`: {r}", u.camera)))?;
        if let Some(base) = &u.base {
            replace(camera, Some("head"), "base", base, &u.note)
                .map_err(|r| fail(format!("camera `{}`: {r}", u.camera)))?;
        }
    }
    for u in &updates.mounts {
        let arm = named(&mut doc, &["arm"], &u.arm)
            .ok_or_else(|| fail(not_written("[[arm]]", &u.arm)))?;
        replace(arm, Some("mount"), "base", &u.base, &u.note)
            .map_err(|r| fail(format!("arm `{}`: {r}", u.arm)))?;
    }
    let text = doc.to_string();
    Scenario::parse(&text, "<calibrated scenario>")?;
    Ok(text)
}

fn not_written(table: &str, name: &str) -> String {
    format!("no {table} named `{name}` is written in the file (a default one cannot be calibrated in place: write it out first)")
}

/// The table of the array of tables at `path` whose `name` is `name`.
fn named<'a>(doc: &'a mut DocumentMut, path: &[&str], name: &str) -> Option<&'a mut Table> {
    let mut item = doc.as_item_mut();
    for key in path {
        item = item.get_mut(key)?;
    }
    item.as_array_of_tables_mut()?
        .iter_mut()
        .find(|t| t.get("name").and_then(Item::as_str) == Some(name))
}

/// `[x, y, z, roll, pitch, yaw]`, degrees, rounded (and no `-0`).
fn pose_array(pose: &Isometry3<f64>) -> Array {
    let (roll, pitch, yaw) = pose.rotation.euler_angles();
    let t = pose.translation.vector;
    let round = |v: f64, scale: f64| (v * scale).round() / scale + 0.0;
    let mut array: Array = [t.x, t.y, t.z]
        .into_iter()
        .map(|v| round(v, 1e6))
        .chain(
            [roll, pitch, yaw]
                .into_iter()
                .map(|a| round(a.to_degrees(), 1e6)),
        )
        .collect();
    array.fmt();
    array
}

/// `prefix` (a key's decor) with the comment line `# calibrated <note>`
/// last, before the key's indentation, and earlier such lines dropped.
fn with_note(prefix: &str, note: &str) -> String {
    let (lines, indent) = match prefix.rfind('\n') {
        Some(i) => prefix.split_at(i + 1),
        None => ("", prefix),
    };
    let kept: String = lines
        .split_inclusive('\n')
        .filter(|l| !l.trim_start().starts_with(MARK))
        .collect();
    let note = note.replace(['\n', '\r'], " ");
    format!("{kept}{indent}{MARK}{note}\n{indent}")
}

/// Put the note on `key` of `table`.
fn note_key(table: &mut Table, key: &str, note: &str) {
    if let Some(mut k) = table.key_mut(key) {
        let decor = k.leaf_decor_mut();
        let old = decor
            .prefix()
            .and_then(|p| p.as_str())
            .unwrap_or_default()
            .to_owned();
        decor.set_prefix(with_note(&old, note));
    }
}

/// `new` into `value`, keeping the old value's decor (spacing, trailing
/// comment).
fn set_keeping_decor(value: &mut Value, pose: &Isometry3<f64>) {
    let decor = value.decor().clone();
    *value = Value::Array(pose_array(pose));
    *value.decor_mut() = decor;
}

/// Replace the pose at `key` of `table` (or of its sub-table `sub`, a
/// `[a.sub]` table, a dotted key or an inline table) and note it on the
/// line that holds it.
fn replace(
    table: &mut Table,
    sub: Option<&str>,
    key: &str,
    pose: &Isometry3<f64>,
    note: &str,
) -> Result<(), String> {
    let Some(sub) = sub else {
        let Some(value) = table.get_mut(key).and_then(Item::as_value_mut) else {
            return Err(format!("has no `{key}` value to replace"));
        };
        set_keeping_decor(value, pose);
        note_key(table, key, note);
        return Ok(());
    };
    match table.get_mut(sub) {
        // A dotted key's line starts with its last key's decor, as a
        // sub-table's lines do.
        Some(Item::Table(inner)) => replace(inner, None, key, pose, note),
        Some(Item::Value(Value::InlineTable(inner))) => {
            let Some(value) = inner.get_mut(key) else {
                return Err(format!("has no `{sub}.{key}` value to replace"));
            };
            set_keeping_decor(value, pose);
            note_key(table, sub, note);
            Ok(())
        }
        _ => Err(format!("has no `{sub}` table")),
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    use super::*;
    use crate::scenario::fixture::MINIMAL;

    /// MINIMAL with a mounted arm, a fixed camera and a camera on a head,
    /// commented and spaced as people write files.
    fn cell() -> String {
        let mounted = MINIMAL.replace(
            "[arm.workspace]",
            "# The pedestal.\n[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\n  # measured by tape\n  base = [-0.7, 0.0, 0.3, 90.0]   # metres, degrees\n[arm.workspace]",
        );
        format!(
            "# A cell.\n{mounted}\n# Cameras.\n[[perception.camera]]\nname = \"top\"\n# by eye\npose = [0.0, 0.0, 1.5, 180, 0, 0]\nwidth = 640\nheight = 480\n\n\
             [[perception.camera]]\nname = \"head\"\n[perception.camera.head]\nbase = [0.1, 0.2, 1.4, 0, 0, 90]\ncamera_in_tilt = [0.0, 0.0, 0.05, 180, 0, 0]\npan_deg = 20\n"
        )
    }

    fn pose(x: f64, y: f64, z: f64, r: f64, p: f64, yw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), yw.to_radians()),
        )
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 2e-6
            && a.rotation.angle_to(&b.rotation) < 1e-7
    }

    fn updates() -> CalibrationUpdates {
        CalibrationUpdates {
            cameras: vec![CameraUpdate {
                camera: "top".into(),
                pose: pose(0.0123456789, -0.02, 1.49, 179.5, 0.3, -0.7),
                note: "camera top pose (rms 0.21 px, 40 frames)".into(),
            }],
            heads: vec![HeadUpdate {
                camera: "head".into(),
                camera_in_tilt: pose(0.01, 0.0, 0.052, 179.0, 1.0, 0.5),
                base: Some(pose(0.1, 0.21, 1.41, 0.0, 0.0, 89.0)),
                note: "head of camera head (rms 0.3 px)".into(),
            }],
            mounts: vec![MountUpdate {
                arm: "left".into(),
                base: pose(-0.71, 0.004, 0.298, 0.2, -0.1, 90.4),
                note: "arm left base (rms 0.4 mm)".into(),
            }],
        }
    }

    #[test]
    fn calibrated_poses_are_written_in_place_under_a_note_and_read_back() {
        let original = cell();
        let u = updates();
        let text = write_calibrated(&original, &u).expect("written");
        let s = Scenario::parse(&text, "<test>").expect("parses");
        assert!(close(&s.perception.cameras[0].pose, &u.cameras[0].pose));
        let head = s.perception.cameras[1].head.expect("a head");
        assert!(close(&head.camera_in_tilt, &u.heads[0].camera_in_tilt));
        assert!(u.heads[0].base.is_some_and(|b| close(&head.base, &b)));
        let mount = s.arms[0].mount.as_ref().expect("mount");
        assert!(close(&mount.base, &u.mounts[0].base));
        // Every other line as it was; each changed value under its note,
        // the mount base in six values, its indentation and trailing
        // comment kept.
        assert!(text.contains(
            "# by eye\n# calibrated camera top pose (rms 0.21 px, 40 frames)\npose = [0.012346, -0.02, 1.49, "
        ), "{text}");
        assert!(text.contains("  # measured by tape\n  # calibrated arm left base (rms 0.4 mm)\n  base = [-0.71, 0.004, 0.298, 0.2, -0.1, 90.4]   # metres, degrees\n"), "{text}");
        assert!(
            text.contains("# calibrated head of camera head (rms 0.3 px)\ncamera_in_tilt = ["),
            "{text}"
        );
        let changed = ["pose =", "base =", "camera_in_tilt =", "# calibrated"];
        let kept = |t: &str| -> Vec<String> {
            t.lines()
                .filter(|l| !changed.iter().any(|c| l.trim_start().starts_with(c)))
                .map(str::to_owned)
                .collect()
        };
        assert_eq!(kept(&text), kept(&original));
        // Calibrating again replaces the notes instead of piling them up.
        let again = write_calibrated(&text, &u).expect("written again");
        assert_eq!(again, text);
        // Nothing to update: the very same bytes.
        let none = write_calibrated(&original, &CalibrationUpdates::default()).expect("as is");
        assert_eq!(none, original);
    }

    #[test]
    fn inline_and_dotted_tables_are_updated_with_the_note_on_their_line() {
        let base = pose(-0.69, 0.01, 0.3, 0.0, 0.0, 91.0);
        let mounts = CalibrationUpdates {
            mounts: vec![MountUpdate {
                arm: "left".into(),
                base,
                note: "arm left base".into(),
            }],
            ..CalibrationUpdates::default()
        };
        for mount in [
            "mount = { model = \"gen3-robotiq-2f85\", base = [-0.7, 0.0, 0.3, 90.0] }\n",
            "mount.model = \"gen3-robotiq-2f85\"\nmount.base = [-0.7, 0.0, 0.3, 90.0]\n",
        ] {
            let original = MINIMAL.replace("[arm.workspace]", &format!("{mount}[arm.workspace]"));
            let text = write_calibrated(&original, &mounts).expect("written");
            let s = Scenario::parse(&text, "<test>").expect("parses");
            assert!(
                close(&s.arms[0].mount.as_ref().expect("mount").base, &base),
                "{text}"
            );
            assert!(text.contains("# calibrated arm left base\nmount"), "{text}");
            let kept = |t: &str| {
                t.lines()
                    .filter(|l| !l.contains("base"))
                    .map(str::to_owned)
                    .collect::<Vec<_>>()
            };
            assert_eq!(kept(&text), kept(&original));
        }
    }

    #[test]
    fn what_is_not_written_in_the_file_is_refused() {
        let u = updates();
        let only = |f: fn(&mut CalibrationUpdates)| {
            let mut v = CalibrationUpdates::default();
            let mut all = u.clone();
            f(&mut all);
            std::mem::swap(&mut v, &mut all);
            v
        };
        let err = |text: &str, v: &CalibrationUpdates| {
            write_calibrated(text, v).expect_err("refused").to_string()
        };
        // MINIMAL has default cameras only and no mount.
        let e = err(
            MINIMAL,
            &only(|v| {
                v.heads.clear();
                v.mounts.clear();
            }),
        );
        assert!(e.contains("[[perception.camera]] named `top`"), "{e}");
        let e = err(
            MINIMAL,
            &only(|v| {
                v.heads.clear();
                v.cameras.clear();
            }),
        );
        assert!(e.contains("arm `left`") && e.contains("`mount`"), "{e}");
        let mut wrong = only(|v| {
            v.heads.clear();
            v.mounts.clear();
        });
        wrong.cameras[0].camera = "head".into();
        let e = err(&cell(), &wrong);
        assert!(e.contains("sits on a head"), "{e}");
        let mut wrong = only(|v| {
            v.cameras.clear();
            v.mounts.clear();
        });
        wrong.heads[0].camera = "top".into();
        let e = err(&cell(), &wrong);
        assert!(e.contains("`head`"), "{e}");
        assert!(matches!(
            write_calibrated("[scenario", &u),
            Err(ScenarioError::Parse { .. })
        ));
        // A result that is no valid scenario is refused too.
        let mut far = only(|v| {
            v.heads.clear();
            v.cameras.clear();
        });
        far.mounts[0].base.translation.vector.x = f64::NAN;
        assert!(write_calibrated(&cell(), &far).is_err());
    }
}
