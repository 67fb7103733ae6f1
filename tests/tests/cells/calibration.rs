//! Calibration end to end: a cell whose scenario file is off (each camera
//! 3 cm and 2-3° from where it is, each arm base 4 cm and 3°) against the
//! simulator's truth (`bgbg launch --sim-scenario`), calibrated back with
//! `bgbg calibrate camera`, then `bgbg calibrate arm left` and `right`.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use world_state::scenario::{write_calibrated, CalibrationUpdates, CameraUpdate, MountUpdate};
use world_state::Scenario;

use crate::harness::{bgbg, one_cell_at_a_time, Cell};

/// `pose` moved by `shift` (m, table frame) and turned by `deg` about
/// `axis` (at its own origin).
fn perturbed(
    pose: &Isometry3<f64>,
    shift: Vector3<f64>,
    axis: Vector3<f64>,
    deg: f64,
) -> Isometry3<f64> {
    let turn =
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians());
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + shift),
        turn * pose.rotation,
    )
}

/// Translation (mm) and rotation (deg) between two poses.
fn off(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm() * 1e3,
        a.rotation.angle_to(&b.rotation).to_degrees(),
    )
}

/// `bgbg calibrate ARGS` on the cell; its output printed, its success
/// asserted.
fn calibrate(cell: &Cell, args: &[&str]) {
    let out = Command::new(bgbg())
        .arg("calibrate")
        .args(args)
        .args(["--hub", &cell.hub, "--prefix", &cell.prefix])
        .output()
        .expect("bgbg calibrate runs");
    println!("$ bgbg calibrate {}", args.join(" "));
    print!("{}", String::from_utf8_lossy(&out.stdout));
    eprint!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "bgbg calibrate {} failed",
        args.join(" ")
    );
}

/// The target, which is what is asserted. Measured 2026-12-22 at c6f89ee
/// (`BGBG_CALIBRATION_SEED=N cargo test -p tests --locked --test cells calibration --
/// --nocapture`, seeds 1-3, with `sim.render_supersample = 3` in the fixture): cameras at most
/// 1.11 mm and 0.040° off (`top` 1.10-1.11 mm every seed, `side` 0.13-0.20 mm), bases at most
/// 0.41 mm and 0.045°. With one ray a pixel (`render_supersample = 1`) the `top` camera came out
/// 2.30-2.33 mm off on every seed: the render's aliasing, a bias no number of frames removes.
const CAMERA_MM: f64 = 2.0;
const CAMERA_DEG: f64 = 0.2;
const BASE_MM: f64 = 2.0;
const BASE_DEG: f64 = 0.2;

/// The perturbed copy, the calibration of its cameras and both arms, and
/// the poses recovered compared with the truth.
#[test]
fn a_perturbed_cell_is_calibrated_back_to_the_simulators_truth() {
    let _one = one_cell_at_a_time();
    let seed: u64 = std::env::var("BGBG_CALIBRATION_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let truth_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/calibration-truth.toml");
    let truth_text = std::fs::read_to_string(&truth_path).expect("the truth fixture");
    let truth = Scenario::load(&truth_path).expect("the truth fixture loads");
    // Directions of the errors, turned with the seed.
    #[allow(clippy::cast_precision_loss)]
    let a = seed as f64 * 0.7;
    let dir =
        |k: f64| Vector3::new((a + k).cos(), (a + k).sin(), 0.5 * (a + 2.0 * k).sin()).normalize();
    let mut updates = CalibrationUpdates::default();
    for (k, c) in truth.perception.cameras.iter().enumerate() {
        #[allow(clippy::cast_precision_loss)]
        let k = k as f64;
        updates.cameras.push(CameraUpdate {
            camera: c.name.clone(),
            pose: perturbed(&c.pose, 0.03 * dir(k), dir(k + 1.3), 2.0 + 0.5 * k),
            note: "perturbed by the calibration test".into(),
        });
    }
    for (k, arm) in truth.arms.iter().enumerate() {
        #[allow(clippy::cast_precision_loss)]
        let k = k as f64 + 5.0;
        let base = arm.mount.as_ref().expect("mounted").base;
        // Away from the table's middle (a base moved toward its set leaves
        // the set's inner edge inside the Gen3's blind annulus, and its
        // bridge refuses to start), turned mostly about the vertical.
        let outward = base.translation.vector.x.signum();
        let shift = Vector3::new(outward, 0.4 * (a + k).sin(), 0.25 * (a + k).cos()).normalize();
        let axis = Vector3::new(0.35 * (a + k).sin(), 0.35 * (a + k).cos(), 1.0);
        updates.mounts.push(MountUpdate {
            arm: arm.name.clone(),
            base: perturbed(&base, 0.04 * shift, axis, 3.0),
            note: "perturbed by the calibration test".into(),
        });
    }
    let dir_tmp = tempfile::tempdir().expect("dir");
    let believed = dir_tmp.path().join("believed.toml");
    std::fs::write(
        &believed,
        write_calibrated(&truth_text, &updates).expect("the perturbed copy"),
    )
    .expect("write");
    let believed_scenario = Scenario::load(&believed).expect("the perturbed copy loads");
    let at = |s: &Scenario| {
        (
            s.perception
                .cameras
                .iter()
                .map(|c| (c.name.clone(), c.pose))
                .collect::<Vec<_>>(),
            s.arms
                .iter()
                .filter_map(|a| a.mount.as_ref().map(|m| (a.name.clone(), m.base)))
                .collect::<Vec<_>>(),
        )
    };
    let (true_cameras, true_bases) = at(&truth);
    for ((name, p), (_, t)) in at(&believed_scenario).0.iter().zip(&true_cameras) {
        let (mm, deg) = off(p, t);
        println!("perturbed camera {name}: {mm:.1} mm, {deg:.2} deg off");
        assert!(mm > 25.0 && deg > 1.5, "the perturbation took");
    }
    for ((name, p), (_, t)) in at(&believed_scenario).1.iter().zip(&true_bases) {
        let (mm, deg) = off(p, t);
        println!("perturbed arm {name} base: {mm:.1} mm, {deg:.2} deg off");
        assert!(mm > 35.0 && deg > 2.5, "the perturbation took");
    }

    let truth_arg = truth_path.display().to_string();
    let cell = Cell::launch(
        &believed,
        seed,
        240,
        2.0,
        &[
            "--sim-scenario",
            &truth_arg,
            "--calibration",
            "--camera",
            "synthetic",
            "--frame-hz",
            "2.5",
        ],
    );
    // The processes up and on the bus.
    cell.pid("sim-world");
    std::thread::sleep(Duration::from_secs(2));

    let path = |name: &str| dir_tmp.path().join(name).display().to_string();
    let s = believed.display().to_string();
    calibrate(
        &cell,
        &[
            "camera",
            "--scenario",
            &s,
            "--out",
            &path("cameras.toml"),
            "--frames",
            "4",
        ],
    );
    calibrate(
        &cell,
        &[
            "arm",
            "left",
            "--scenario",
            &path("cameras.toml"),
            "--out",
            &path("left.toml"),
            "--poses",
            "6",
            "--frames",
            "2",
        ],
    );
    calibrate(
        &cell,
        &[
            "arm",
            "right",
            "--scenario",
            &path("left.toml"),
            "--out",
            &path("both.toml"),
            "--poses",
            "6",
            "--frames",
            "2",
        ],
    );
    cell.stop();
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "the calibration cell ended badly: {result}");

    // `BGBG_CALIBRATION_KEEP=DIR` keeps the perturbed and the calibrated
    // files, for running cells on them (docs/calibration.md).
    if let Ok(keep) = std::env::var("BGBG_CALIBRATION_KEEP") {
        std::fs::create_dir_all(&keep).expect("the directory to keep the files in");
        for (from, to) in [("believed.toml", "believed"), ("both.toml", "calibrated")] {
            let to = Path::new(&keep).join(format!("{to}-seed{seed}.toml"));
            std::fs::copy(path(from), &to).expect("copy");
            println!("kept {}", to.display());
        }
    }
    let calibrated =
        Scenario::load(Path::new(&path("both.toml"))).expect("the calibrated copy loads");
    let (cameras, bases) = at(&calibrated);
    let mut worst = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for ((name, p), (_, t)) in cameras.iter().zip(&true_cameras) {
        let (mm, deg) = off(p, t);
        println!("seed {seed}: camera {name} recovered to {mm:.2} mm, {deg:.3} deg");
        worst.0 = worst.0.max(mm);
        worst.1 = worst.1.max(deg);
    }
    for ((name, p), (_, t)) in bases.iter().zip(&true_bases) {
        let (mm, deg) = off(p, t);
        println!("seed {seed}: arm {name} base recovered to {mm:.2} mm, {deg:.3} deg");
        worst.2 = worst.2.max(mm);
        worst.3 = worst.3.max(deg);
    }
    assert!(
        worst.0 <= CAMERA_MM && worst.1 <= CAMERA_DEG,
        "cameras recovered to {:.2} mm, {:.3} deg",
        worst.0,
        worst.1
    );
    assert!(
        worst.2 <= BASE_MM && worst.3 <= BASE_DEG,
        "bases recovered to {:.2} mm, {:.3} deg",
        worst.2,
        worst.3
    );

    // What the calibration is for: tag-filter solving with the calibrated
    // file puts the parts where it would with the truth, not centimetres
    // off as with the perturbed file.
    let mut seen = Vec::new();
    for (label, file) in [
        ("the truth", &truth),
        ("the perturbed file", &believed_scenario),
        ("the calibrated file", &calibrated),
    ] {
        let (mean, max, n) = perceived_against_truth(&truth, file);
        println!(
            "seed {seed}: parts at rest perceived with {label}: mean {mean:.2} mm, max {max:.2} mm from the truth ({n} parts)"
        );
        assert_eq!(
            n,
            truth.components.len(),
            "every part perceived with {label}"
        );
        seen.push((mean, max));
    }
    assert!(
        seen[1].0 > 10.0,
        "the perturbation moves what is perceived: {seen:?}"
    );
    assert!(
        seen[2].0 <= seen[0].0 + 1.0 && seen[2].1 <= seen[0].1 + 2.0,
        "perceived with the calibrated file as with the truth: {seen:?}"
    );
}

/// Where tag-filter, solving with `believed`'s cameras, puts the parts of
/// `truth` resting at their goals, seen by `truth`'s cameras (frames
/// rendered at nine rays a pixel): the mean and largest distance from the
/// truth over the parts it perceived, mm, and how many.
fn perceived_against_truth(truth: &Scenario, believed: &Scenario) -> (f64, f64, usize) {
    use tag_filter::apriltag::Family;
    use tag_filter::perception::{Input, Perception, Settings};
    use tag_filter::render::{RenderOptions, Renderer, TableScene};

    let scene = TableScene {
        parts: truth.components.iter().map(|c| (c.goal, c.size)).collect(),
        tags: truth
            .perception
            .tags
            .iter()
            .map(|t| {
                let bitmap = Family::Tag36h11.bitmap(t.id).expect("a tag36h11 id");
                (
                    bitmap,
                    t.size,
                    truth.components[usize::from(t.component.0)].goal * t.offset,
                )
            })
            .collect(),
        hands: Vec::new(),
    };
    let lenses = tag_filter::service::intrinsics(believed).expect("intrinsics");
    let settings = Settings {
        decimate: 1.0,
        ..Settings::default()
    };
    let mut perception =
        Perception::new(believed.clone(), lenses.clone(), settings).expect("perception");
    let mut poses = None;
    for k in 0..4u64 {
        let stamp_us = 1_700_000_000_000_000 + k * 200_000;
        let frames = truth
            .perception
            .cameras
            .iter()
            .zip(&lenses)
            .map(|(spec, lens)| {
                let (camera_in_table, pan_tilt) = spec.at(0.0);
                let image = Renderer::new(lens, 3).render(
                    &scene.quads(&camera_in_table),
                    &RenderOptions {
                        seed: k,
                        ..RenderOptions::default()
                    },
                );
                let frame = bus::Frame {
                    seq: k + 1,
                    stamp_us,
                    width: u32::try_from(image.width).expect("width"),
                    height: u32::try_from(image.height).expect("height"),
                    pan_tilt,
                    pixels: image.pixels,
                };
                (spec.name.clone(), frame)
            })
            .collect();
        let out = perception.step(
            Input {
                frames,
                ..Input::default()
            },
            || stamp_us,
        );
        poses = out.poses.or(poses);
    }
    let poses = poses.expect("poses perceived");
    let errors: Vec<f64> = poses
        .components
        .iter()
        .filter_map(|c| {
            let p = c.pose.to_isometry("pose").ok()?;
            let goal = truth.components.get(usize::from(c.id))?.goal;
            Some((p.translation.vector - goal.translation.vector).norm() * 1e3)
        })
        .collect();
    #[allow(clippy::cast_precision_loss)]
    let mean = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    (
        mean,
        errors.iter().copied().fold(0.0, f64::max),
        errors.len(),
    )
}
