//! `tag-filter camera --ros-image` against a ROS 2 camera driver written
//! with an independent ROS 2 implementation: `tests/ros_camera.py`, Python
//! `rosbags` (its own CDR codec, type store and RIHS01 hashes, ROS 2 Jazzy)
//! over `eclipse-zenoh`, building rmw_zenoh's key and attachment from the
//! documented format. It publishes rgb8 1280×720, padded mono8, yuv422
//! (UYVY), yuv422_yuy2 (YUYV) and big-endian mono16 images of a known grey
//! pattern and stamp, and a `CameraInfo`; the test plays the cell's hub and
//! checks the frames `tag-filter camera` publishes: size, stamp, every grey
//! value; and the calibration it writes.
//!
//! Python comes from `BGBG_PYTHON` (`.ci/run` makes a venv in
//! `target/ci-venv` with rosbags and eclipse-zenoh, and sets it), else
//! `python3`. Without the packages the test says it is skipped and passes,
//! unless `BGBG_PYTHON` is set: then they are required.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use bus::{decode, BusConfig, Frame, Keys};
use tag_filter::camera::{Distortion, Intrinsics};

fn python() -> Option<String> {
    let explicit = std::env::var("BGBG_PYTHON").ok();
    let py = explicit.clone().unwrap_or_else(|| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import rosbags, zenoh, numpy"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match (ok, explicit) {
        (true, _) => Some(py),
        (false, Some(p)) => panic!(
            "BGBG_PYTHON={p} lacks rosbags or eclipse-zenoh: \
             `{p} -m pip install rosbags==0.11.9 eclipse-zenoh==1.10.2`"
        ),
        (false, None) => None,
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// The pattern the publisher draws: `(x + 2y + kind) mod 256`.
fn pattern(width: usize, height: usize, kind: usize) -> Vec<u8> {
    (0..height)
        .flat_map(|y| (0..width).map(move |x| u8::try_from((x + 2 * y + kind) % 256).unwrap_or(0)))
        .collect()
}

#[test]
fn a_ros_camera_s_images_become_frames_with_their_stamps_and_its_camera_info_a_calibration() {
    let Some(py) = python() else {
        println!(
            "SKIPPED: Python rosbags and eclipse-zenoh not found (bash .ci/run installs them into \
             target/ci-venv; or set BGBG_PYTHON to a python with both)"
        );
        return;
    };
    let (hub_port, ros_port) = (free_port(), free_port());
    let hub = format!("tcp/127.0.0.1:{hub_port}");
    let ros = format!("tcp/127.0.0.1:{ros_port}");
    let keys = Keys::new(&format!("test-ros-image-{hub_port}")).expect("keys");
    let dir = tempfile::tempdir().expect("dir");
    let calibration = dir.path().join("driver.yaml");
    // The scenario camera `top`; the driver's K is 10 % off in fx: a mismatch.
    // The driver calibrated a 2600×1500 sensor and sends its 2560×1440
    // region at (20, 30) binned 2×2: 1280×720 images, the CameraInfo's K of
    // the full resolution (sensor_msgs/msg/CameraInfo.msg).
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/two-arrows.toml");
    let s = world_state::Scenario::load(&scenario).expect("scenario");
    let top = s
        .perception
        .cameras
        .iter()
        .find(|c| c.name == "top")
        .expect("camera top");
    let expected = Intrinsics::of_camera(top).expect("intrinsics");
    let k = [
        expected.fx * 1.1,
        0.0,
        expected.cx,
        0.0,
        expected.fy,
        expected.cy,
        0.0,
        0.0,
        1.0,
    ];
    let full_k = [
        k[0] * 2.0,
        0.0,
        k[2] * 2.0 + 20.0,
        0.0,
        k[4] * 2.0,
        k[5] * 2.0 + 30.0,
        0.0,
        0.0,
        1.0,
    ];
    let config = serde_json::json!({
        "listen": ros, "domain": 7, "topic": "/cam/image_raw", "k": full_k, "seconds": 60,
        "size": [2600, 1500], "binning": [2, 2], "roi": [20, 30, 2560, 1440],
    });
    let mut publisher = Command::new(&py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/ros_camera.py"))
        .arg(config.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the publisher starts");
    // Its first line: the hashes rosbags computes, which must be ours.
    let mut first = String::new();
    BufReader::new(publisher.stdout.take().expect("stdout"))
        .read_line(&mut first)
        .expect("hashes");
    let hashes: BTreeMap<String, String> = serde_json::from_str(&first).expect("hashes json");
    assert_eq!(
        hashes["sensor_msgs/msg/Image"],
        format!("RIHS01_{}", tag_filter::ros_image::IMAGE.hash)
    );
    assert_eq!(
        hashes["sensor_msgs/msg/CameraInfo"],
        format!("RIHS01_{}", tag_filter::ros_image::CAMERA_INFO.hash)
    );

    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let (frames, stderr) = rt.block_on(async {
        let session = zenoh::open(BusConfig::hub(&hub).to_zenoh().expect("config"))
            .await
            .expect("hub session");
        let sub = session
            .declare_subscriber(keys.camera_image("top"))
            .await
            .expect("subscriber");
        let mut camera = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
            .args(["camera", "--camera", "top", "--ros-image", "/cam/image_raw"])
            .args(["--ros-router", &ros, "--ros-domain", "7"])
            .args(["--hub", &hub, "--prefix", keys.prefix()])
            .arg("--scenario")
            .arg(&scenario)
            .arg("--write-calibration")
            .arg(&calibration)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("tag-filter camera starts");
        // One frame of each of the five kinds, by stamp.
        let mut frames: BTreeMap<u64, Frame> = BTreeMap::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(50);
        while frames.len() < 5 {
            let sample = tokio::time::timeout_at(deadline, sub.recv_async())
                .await
                .expect("frames of every kind within 50 s")
                .expect("sample");
            let frame = decode::<Frame>(&sample.payload().to_bytes()).expect("a frame");
            let kind = (frame.stamp_us / 1_000_000).saturating_sub(1_700_000_000);
            frames.entry(kind).or_insert(frame);
        }
        // The driver's camera_info arrives every 0.3 s or so.
        while calibration_missing(&calibration) && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let _ = camera.kill();
        let out = camera.wait_with_output().expect("camera output");
        (frames, String::from_utf8_lossy(&out.stderr).into_owned())
    });
    let _ = publisher.kill();
    let _ = publisher.wait();

    let sizes = [(1280, 720), (640, 480), (320, 240), (320, 240), (64, 48)];
    for (kind, (w, h)) in sizes.into_iter().enumerate() {
        let f = frames
            .get(&(kind as u64))
            .unwrap_or_else(|| panic!("no frame of kind {kind}: {stderr}"));
        assert_eq!((f.width as usize, f.height as usize), (w, h), "kind {kind}");
        // The header's stamp, to the microsecond.
        assert_eq!(
            f.stamp_us,
            (1_700_000_000 + kind as u64) * 1_000_000 + 250_000,
            "kind {kind}"
        );
        assert!(
            f.pixels == pattern(w, h, kind),
            "kind {kind}: grey values differ"
        );
        assert_eq!(f.pan_tilt, None);
    }
    // The driver's calibration of the images it sends, saved and read back;
    // it disagrees with the scenario's in fx alone (not in size).
    let saved = Intrinsics::load(&calibration).expect("the written calibration");
    assert_eq!((saved.width, saved.height), (1280, 720));
    for (got, want) in [
        (saved.fx, k[0]),
        (saved.fy, k[4]),
        (saved.cx, k[2]),
        (saved.cy, k[5]),
    ] {
        assert!((got - want).abs() < 1e-9, "{saved:?}");
    }
    assert_eq!(
        saved.distortion,
        Distortion::PlumbBob([0.1, -0.2, 0.001, -0.002, 0.05, 0.0, 0.0, 0.0])
    );
    assert!(
        stderr.contains("disagrees with the scenario camera") && stderr.contains("fx"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("2600") && !stderr.contains("cx ") && !stderr.contains("fy "),
        "{stderr}"
    );
}

fn calibration_missing(path: &Path) -> bool {
    !path.exists()
}
