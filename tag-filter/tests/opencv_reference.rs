//! tag_filter::calibrate against an independent implementation: OpenCV in
//! Python (`opencv_reference.py` beside this file) on the same samples.
//!
//! - the camera's pose from all corners of all frames: ours
//!   (`solve_camera`) and `cv2.solvePnP` + `cv2.solvePnPRefineLM`
//!   minimise the same reprojection error through the same lens model;
//! - each hand-eye sample's tag pose (a 6 cm tool tag): ours (`tag_in_camera`) and
//!   `cv2.solvePnP(SOLVEPNP_IPPE)` refined;
//! - Shah's closed form: ours (`hand_eye::closed_form`) and
//!   `cv2.calibrateRobotWorldHandEye(method=CALIB_ROBOT_WORLD_HAND_EYE_SHAH)`
//!   on the same tag poses; and OpenCV's closed form on its own tag poses
//!   against our refined fit and the truth.
//!
//! The Python is `$BGBG_PYTHON` (CI: target/ci-venv with
//! opencv-python-headless), else `python3`. Without `BGBG_PYTHON` and
//! without cv2 the test says it skipped; with `BGBG_PYTHON` set, a missing
//! cv2 fails it.

use std::path::PathBuf;
use std::process::Command;

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde_json::{json, Value};
use tag_filter::calibrate::camera::solve_camera;
use tag_filter::calibrate::hand_eye::{closed_form, solve_hand_eye, HandEyeSample};
use tag_filter::calibrate::{pose_difference, tag_in_camera, FitOptions, SurveyedTag, TagCorners};
use tag_filter::camera::{Distortion, Intrinsics};
use tag_filter::pose::tag_corners;

/// The Python to run, or why the test is skipped.
fn python() -> Result<PathBuf, String> {
    let (python, required) = match std::env::var_os("BGBG_PYTHON") {
        Some(p) => (PathBuf::from(p), true),
        None => (PathBuf::from("python3"), false),
    };
    let ok = Command::new(&python)
        .args(["-c", "import cv2, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Ok(python);
    }
    let why = format!(
        "{} cannot import cv2 and numpy (pip install opencv-python-headless)",
        python.display()
    );
    assert!(!required, "BGBG_PYTHON is set but {why}");
    Err(why)
}

fn matrix(p: &Isometry3<f64>) -> Value {
    let m = p.to_homogeneous();
    json!((0..4)
        .map(|i| (0..4).map(|j| m[(i, j)]).collect::<Vec<f64>>())
        .collect::<Vec<_>>())
}

fn pose(v: &Value) -> Isometry3<f64> {
    let m = Matrix4::from_fn(|i, j| v[i][j].as_f64().expect("number"));
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
    )
}

#[test]
fn camera_pnp_and_shahs_closed_form_agree_with_opencv() {
    let python = match python() {
        Ok(p) => p,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let noise = Normal::new(0.0, 0.3).expect("sigma");
    let k = [-0.12, 0.05, 0.0008, -0.0005, -0.01];
    let intrinsics = Intrinsics {
        distortion: Distortion::PlumbBob([k[0], k[1], k[2], k[3], k[4], 0.0, 0.0, 0.0]),
        ..Intrinsics::ideal(1280, 720, 60.0)
    };

    // Camera to table: six 5 cm tags, ten frames, 0.3 px noise.
    let tags: Vec<SurveyedTag> = (0..6u32)
        .map(|i| SurveyedTag {
            id: i,
            size: 0.05,
            pose: Isometry3::from_parts(
                Translation3::new(
                    -0.3 + 0.3 * f64::from(i % 3),
                    if i < 3 { -0.15 } else { 0.2 },
                    0.0,
                ),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7 * f64::from(i)),
            ),
        })
        .collect();
    let camera_truth = Isometry3::from_parts(
        Translation3::new(0.05, -0.8, 1.2),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.6, 0.03, -0.04),
    );
    let mut frames: Vec<Vec<TagCorners>> = Vec::new();
    let (mut object_points, mut image_points) = (Vec::new(), Vec::new());
    for _ in 0..10 {
        let mut frame = Vec::new();
        for t in &tags {
            let corners = tag_corners(t.size).map(|c| {
                let p = t.pose * c;
                let uv = intrinsics
                    .project(&(camera_truth.inverse() * p))
                    .expect("front");
                let px = [uv.x + noise.sample(&mut rng), uv.y + noise.sample(&mut rng)];
                object_points.push(vec![p.x, p.y, p.z]);
                image_points.push(px.to_vec());
                px
            });
            frame.push(TagCorners {
                id: t.id,
                corners_px: corners,
            });
        }
        frames.push(frame);
    }
    let ours_camera =
        solve_camera(&intrinsics, &tags, &frames, &FitOptions::default()).expect("camera");

    // Hand-eye: 30 tool poses turning about all axes, a 4 cm tool tag.
    let he_camera = Isometry3::from_parts(
        Translation3::new(0.0, -0.5, 1.3),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.35, 0.0, 0.0),
    );
    let base_truth = Isometry3::from_parts(
        Translation3::new(-0.25, 0.1, 0.02),
        UnitQuaternion::from_euler_angles(0.01, -0.02, 0.6),
    );
    let tag_truth = Isometry3::from_parts(
        Translation3::new(0.01, -0.02, 0.06),
        UnitQuaternion::from_euler_angles(0.05, 0.03, 0.4),
    );
    let size = 0.06;
    let mut samples = Vec::new();
    while samples.len() < 30 {
        let axis_dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let axis = nalgebra::Unit::new_normalize(Vector3::new(axis_dir.cos(), axis_dir.sin(), 0.0));
        let tag_in_table = Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.25..0.05),
                rng.random_range(0.25..0.45),
            ),
            UnitQuaternion::from_axis_angle(&axis, rng.random_range(0.2..0.8))
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-1.5..1.5)),
        );
        let tool_in_base = base_truth.inverse() * tag_in_table * tag_truth.inverse();
        let in_camera = he_camera.inverse() * tag_in_table;
        let corners_px = tag_corners(size).map(|c: Point3<f64>| {
            let uv = intrinsics.project(&(in_camera * c)).expect("front");
            [uv.x + noise.sample(&mut rng), uv.y + noise.sample(&mut rng)]
        });
        samples.push(HandEyeSample {
            tool_in_base,
            frames: vec![TagCorners { id: 3, corners_px }],
        });
    }
    let ours_tags: Vec<Isometry3<f64>> = samples
        .iter()
        .map(|s| {
            he_camera
                * tag_in_camera(&intrinsics, &s.frames, size)
                    .expect("pnp")
                    .best
                    .pose
        })
        .collect();
    let links: Vec<Isometry3<f64>> = samples.iter().map(|s| s.tool_in_base).collect();
    let (ours_shah_base, ours_shah_tag) = closed_form(&ours_tags, &links).expect("closed form");
    let ours_fit = solve_hand_eye(
        &intrinsics,
        &he_camera,
        3,
        size,
        &samples,
        &FitOptions::default(),
    )
    .expect("hand-eye");

    let input = json!({
        "intrinsics": {
            "fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy,
            "distortion": k,
        },
        "camera": { "object_points": object_points, "image_points": image_points },
        "hand_eye": {
            "tag_size": size,
            "camera_in_table": matrix(&he_camera),
            "samples": samples.iter().map(|s| json!({
                "tool_in_base": matrix(&s.tool_in_base),
                "corners": s.frames[0].corners_px,
            })).collect::<Vec<_>>(),
            "ours_tags_in_table": ours_tags.iter().map(matrix).collect::<Vec<_>>(),
        },
    });
    let dir = tempfile::tempdir().expect("temp dir");
    let (src, dst) = (dir.path().join("in.json"), dir.path().join("out.json"));
    std::fs::write(&src, input.to_string()).expect("write input");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/opencv_reference.py");
    let out = Command::new(&python)
        .arg(script)
        .arg(&src)
        .arg(&dst)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "opencv_reference.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cv: Value =
        serde_json::from_str(&std::fs::read_to_string(&dst).expect("output")).expect("json");
    let mm_deg = |(t, r): (f64, f64)| (t * 1e3, r.to_degrees());
    println!("OpenCV {}", cv["opencv_version"]);

    // 1. The camera: the same minimum.
    let d = mm_deg(pose_difference(
        &ours_camera.camera_in_table,
        &pose(&cv["camera_in_table"]),
    ));
    let truth = mm_deg(pose_difference(&ours_camera.camera_in_table, &camera_truth));
    println!(
        "camera: ours vs OpenCV {:.6} mm {:.6}°; ours vs truth {:.3} mm {:.4}°",
        d.0, d.1, truth.0, truth.1
    );
    assert!(d.0 < 0.01 && d.1 < 0.001, "{d:?}");
    assert!(truth.0 < 2.0 && truth.1 < 0.2, "{truth:?}");

    // 2. Per-sample tag poses.
    let worst_pnp = ours_tags
        .iter()
        .zip(cv["tags_in_table"].as_array().expect("tags"))
        .map(|(o, c)| mm_deg(pose_difference(o, &pose(c))))
        .fold((0.0f64, 0.0f64), |a, b| (a.0.max(b.0), a.1.max(b.1)));
    println!(
        "per-sample PnP: worst ours vs OpenCV {:.6} mm {:.6}°",
        worst_pnp.0, worst_pnp.1
    );
    // Ours minimises the error of undistorted normalised coordinates
    // (`pose::solve`), OpenCV's refinement the pixel error through the
    // distortion: slightly different minima, far inside the noise (a single
    // 6 cm tag's PnP is good to millimetres).
    assert!(worst_pnp.0 < 0.1 && worst_pnp.1 < 0.05, "{worst_pnp:?}");

    // 3. Shah's closed form on the same tag poses.
    let on_ours = &cv["shah_on_our_pnp"];
    let db = mm_deg(pose_difference(
        &ours_shah_base,
        &pose(&on_ours["base_in_table"]),
    ));
    let dt = mm_deg(pose_difference(
        &ours_shah_tag,
        &pose(&on_ours["tag_in_tool"]),
    ));
    println!(
        "Shah, same input: base {:.2e} mm {:.2e}°, tag {:.2e} mm {:.2e}°",
        db.0, db.1, dt.0, dt.1
    );
    assert!(
        db.0 < 1e-3 && db.1 < 1e-4 && dt.0 < 1e-3 && dt.1 < 1e-4,
        "{db:?} {dt:?}"
    );

    // 4. Against the truth: the closed forms on single-tag PnP (the tag's
    // depth is its weakest coordinate, so they are only a start), and our
    // refinement on the corners.
    let on_cv = &cv["shah_on_opencv_pnp"];
    let cv_base = mm_deg(pose_difference(&pose(&on_cv["base_in_table"]), &base_truth));
    let cv_tag = mm_deg(pose_difference(&pose(&on_cv["tag_in_tool"]), &tag_truth));
    let closed_base = mm_deg(pose_difference(&ours_shah_base, &base_truth));
    let closed_tag = mm_deg(pose_difference(&ours_shah_tag, &tag_truth));
    let our_base = mm_deg(pose_difference(&ours_fit.base_in_table, &base_truth));
    let our_tag = mm_deg(pose_difference(&ours_fit.tag_in_tool, &tag_truth));
    println!(
        "vs truth: OpenCV's Shah on its PnP base {:.3} mm {:.4}°, tag {:.3} mm {:.4}°; \
         our Shah on our PnP base {:.3} mm {:.4}°, tag {:.3} mm {:.4}°; \
         ours refined base {:.3} mm {:.4}°, tag {:.3} mm {:.4}°",
        cv_base.0,
        cv_base.1,
        cv_tag.0,
        cv_tag.1,
        closed_base.0,
        closed_base.1,
        closed_tag.0,
        closed_tag.1,
        our_base.0,
        our_base.1,
        our_tag.0,
        our_tag.1
    );
    assert!(our_base.0 < 1.0 && our_base.1 < 0.1, "{our_base:?}");
    assert!(our_tag.0 < 1.0 && our_tag.1 < 0.3, "{our_tag:?}");
}
