//! `tag-filter` as the launcher runs it: bad options are refused before it touches the bus.
//! (This test is also what makes `cargo test` build the `tag-filter` program the cell tests start.)

use std::process::Command;

#[test]
fn an_unreadable_scenario_is_an_error_and_a_bad_option_is_a_usage_error() {
    let o = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
        .args(["--scenario", "/nonexistent/cell.toml"])
        .output()
        .expect("tag-filter runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("/nonexistent/cell.toml"), "{err}");

    let o = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
        .args(["--scenario", "x.toml", "--max-position-error", "fast"])
        .output()
        .expect("tag-filter runs");
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn ros_camera_options_are_checked_before_anything_is_joined() {
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
            .arg("camera")
            .args(args)
            .output()
            .expect("tag-filter runs");
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    // Two sources at once, or a bad `--frames`: usage errors; ROS-only options without a ROS
    // topic: errors naming it.
    let (code, err) = run(&["--ros-image", "/cam/image_raw", "--images", "a.png"]);
    assert_eq!(code, Some(2), "{err}");
    let (code, err) = run(&["--images", "a.png", "--write-calibration", "x.yaml"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("give --ros-image"), "{err}");
    let (code, err) = run(&["--ros-image", "/cam/image_raw", "--frames", "undistorted"]);
    assert_eq!(code, Some(2), "{err}");
    // A scenario that cannot be read, or has no such camera: errors before joining.
    let (code, err) = run(&[
        "--ros-image",
        "/cam/image_raw",
        "--scenario",
        "/nonexistent/cell.toml",
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("/nonexistent/cell.toml"), "{err}");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/two-arrows.toml");
    let (code, err) = run(&[
        "--ros-image",
        "/i",
        "--camera",
        "side",
        "--scenario",
        scenario,
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("not a camera of"), "{err}");
}

mod detect {
    use std::path::Path;
    use std::process::Command;

    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use tag_filter::apriltag::Family;
    use tag_filter::camera::Intrinsics;
    use tag_filter::render::{Quad, RenderOptions, Renderer};

    fn run(args: &[&str]) -> (Option<i32>, String, String) {
        let o = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
            .arg("detect")
            .args(args)
            .output()
            .expect("tag-filter runs");
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stdout).into_owned(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    }

    fn tag_at(x: f64, y: f64, z: f64, tilt: f64, id: u32, size: f64) -> (Quad, Isometry3<f64>) {
        let pose = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI + tilt),
        );
        let q = Quad::tag(pose, Family::Tag36h11.bitmap(id).expect("bitmap"), size);
        (q, pose)
    }

    fn write_intrinsics(dir: &Path, cam: &Intrinsics, fx: &str) -> String {
        let p = dir.join("camera.yaml");
        std::fs::write(
            &p,
            format!(
                "image_width: {}\nimage_height: {}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{fx}, 0, {}, 0, {}, {}, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n",
                cam.width, cam.height, cam.cx, cam.fy, cam.cy
            ),
        )
        .expect("write");
        p.display().to_string()
    }

    #[test]
    fn json_has_ids_corners_and_both_poses_of_each_tag() {
        let dir = tempfile::tempdir().expect("dir");
        let cam = Intrinsics::ideal(640, 480, 60.0);
        let size = 0.05;
        let (a, pa) = tag_at(-0.12, 0.0, 0.9, 0.35, 5, size);
        let (b, pb) = tag_at(0.15, 0.05, 1.0, -0.2, 17, size);
        let img = Renderer::new(&cam, 3).render(&[a, b], &RenderOptions::default());
        let png = dir.path().join("two.png");
        img.save_png(&png).expect("png");
        let cal = write_intrinsics(dir.path(), &cam, &cam.fx.to_string());
        let (code, out, err) = run(&[
            png.to_str().expect("utf-8"),
            "--json",
            "--intrinsics",
            &cal,
            "--tag-size",
            "0.05",
        ]);
        assert_eq!(code, Some(0), "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
        let dets = v["detections"].as_array().expect("detections");
        assert_eq!(dets.len(), 2, "{v}");
        for (id, truth) in [(5, pa), (17, pb)] {
            let d = dets.iter().find(|d| d["id"] == id).expect("id");
            assert_eq!(d["family"], "tag36h11");
            assert_eq!(d["corners"].as_array().expect("corners").len(), 4);
            let sols = d["pose"]["solutions"].as_array().expect("solutions");
            assert_eq!(sols.len(), 2, "both planar solutions");
            let p: Vec<f64> = sols[0]["position"]
                .as_array()
                .expect("position")
                .iter()
                .map(|x| x.as_f64().expect("number"))
                .collect();
            let e = (Vector3::new(p[0], p[1], p[2]) - truth.translation.vector).norm();
            assert!(e < 0.01, "tag {id}: position off by {e} m");
            let q: Vec<f64> = sols[0]["quaternion_xyzw"]
                .as_array()
                .expect("q")
                .iter()
                .map(|x| x.as_f64().expect("number"))
                .collect();
            let r =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
            assert!(
                r.angle_to(&truth.rotation) < 0.05,
                "tag {id}: rotation off by {}",
                r.angle_to(&truth.rotation)
            );
            assert!(sols[0]["reprojection_px"].as_f64().expect("px") < 0.5);
        }
    }

    #[test]
    fn bad_input_is_reported_and_the_rest_still_processed() {
        let dir = tempfile::tempdir().expect("dir");
        let cam = Intrinsics::ideal(320, 240, 60.0);
        let (a, _) = tag_at(-0.08, 0.0, 0.6, 0.0, 3, 0.05);
        let (b, _) = tag_at(0.08, 0.0, 0.6, 0.0, 3, 0.05);
        let img = Renderer::new(&cam, 2).render(&[a, b], &RenderOptions::default());
        let twins = dir.path().join("twins.png");
        img.save_png(&twins).expect("png");
        let corrupt = dir.path().join("corrupt.png");
        let mut bytes = std::fs::read(&twins).expect("read");
        bytes.truncate(bytes.len() / 3);
        std::fs::write(&corrupt, bytes).expect("write");
        let text = dir.path().join("notes.jpg");
        std::fs::write(&text, "not an image").expect("write");
        let paths = [
            twins.to_str().expect("utf-8"),
            corrupt.to_str().expect("utf-8"),
            text.to_str().expect("utf-8"),
        ];

        let (code, out, err) = run(&[paths[0], paths[1], paths[2], "--json"]);
        assert_eq!(code, Some(1), "{err}");
        assert!(err.contains("2 of 3 images"), "{err}");
        let lines: Vec<serde_json::Value> = out
            .lines()
            .map(|l| serde_json::from_str(l).expect("JSON line"))
            .collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0]["detections"].as_array().map(Vec::len), Some(0));
        let rejected = lines[0]["rejected"].as_array().expect("rejected");
        assert_eq!(rejected.len(), 2);
        assert!(rejected.iter().all(|r| r["id"] == 3
            && r["reason"]
                .as_str()
                .is_some_and(|s| s.contains("more than once"))));
        assert!(
            lines[1]["error"].is_string() && lines[2]["error"].is_string(),
            "{out}"
        );
        let (code, out, _) = run(&[paths[0], "--json", "--keep-duplicates"]);
        assert_eq!(code, Some(0));
        assert!(out.contains("\"detections\":[{"), "{out}");

        let (code, _, err) = run(&[paths[0], "--family", "tag99h9"]);
        assert_eq!(code, Some(1));
        assert!(err.contains("unknown tag family `tag99h9`"), "{err}");
        let nan = write_intrinsics(dir.path(), &cam, ".nan");
        let (code, _, err) = run(&[paths[0], "--intrinsics", &nan, "--tag-size", "0.05"]);
        assert_eq!(code, Some(1));
        assert!(err.contains("non-finite"), "{err}");
        let good = write_intrinsics(dir.path(), &cam, "300");
        let (code, _, err) = run(&[paths[0], "--intrinsics", &good, "--tag-size=-1"]);
        assert_eq!(code, Some(1));
        assert!(err.contains("--tag-size"), "{err}");
        let (code, _, _) = run(&[paths[0], "--intrinsics", &good]);
        assert_eq!(code, Some(2), "--intrinsics needs --tag-size");
    }
}
