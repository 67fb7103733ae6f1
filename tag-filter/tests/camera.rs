//! `tag-filter camera` as a process: a directory of photographs published
//! as frames on the bus, received by a subscriber that plays the cell.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use bus::{decode, BusConfig, Frame, Keys};
use tag_filter::apriltag::{Detector, DetectorConfig, Family};
use tag_filter::images;

fn photos() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/apriltag")
}

/// `tag-filter camera` publishing the photographs in a loop at 20 fps on
/// the test's hub, with `extra` options.
fn looping_camera(hub: &str, keys: &Keys, extra: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_tag-filter"))
        .arg("camera")
        .arg("--images")
        .arg(photos())
        .args([
            "--fps",
            "20",
            "--loop",
            "--hub",
            hub,
            "--prefix",
            keys.prefix(),
        ])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("tag-filter camera starts")
}

/// The cell's hub, played by the test, and a subscriber to camera `top`'s
/// frames.
async fn hub_with_frames(
    hub: &str,
    keys: &Keys,
) -> (
    zenoh::Session,
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) {
    let config = BusConfig::hub(hub).to_zenoh().expect("config");
    let session = zenoh::open(config).await.expect("hub session");
    let sub = session
        .declare_subscriber(keys.camera_image("top"))
        .await
        .expect("subscriber");
    (session, sub)
}

/// The next sample of `sub`, within 20 s.
async fn next_sample(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> zenoh::sample::Sample {
    tokio::time::timeout(Duration::from_secs(20), sub.recv_async())
        .await
        .expect("a frame within 20 s")
        .expect("sample")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

#[test]
fn a_directory_of_photographs_becomes_numbered_frames_in_name_order_that_detect_as_the_files_do() {
    let port = free_port();
    let hub = format!("tcp/127.0.0.1:{port}");
    let keys = Keys::new(&format!("test-camera-{port}")).expect("keys");
    let files = images::files_of(&photos()).expect("photos");
    assert_eq!(files.len(), 3);
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let frames: Vec<Frame> = rt.block_on(async {
        let (_hub, sub) = hub_with_frames(&hub, &keys).await;
        let mut camera = looping_camera(&hub, &keys, &["--pan-tilt", "-90,35"]);
        let mut frames = Vec::new();
        // Looping: whichever frames arrive first, six cover every file twice.
        while frames.len() < 6 {
            let sample = next_sample(&sub).await;
            assert_eq!(
                sample.encoding().to_string(),
                "application/octet-stream;bgbg.Frame.v1"
            );
            frames.push(decode::<Frame>(&sample.payload().to_bytes()).expect("a frame"));
        }
        let _ = camera.kill();
        let _ = camera.wait();
        frames
    });
    let mut detector =
        Detector::new(&[Family::Tag36h11], DetectorConfig::default()).expect("detector");
    for pair in frames.windows(2) {
        assert!(pair[1].seq > pair[0].seq && pair[1].stamp_us >= pair[0].stamp_us);
    }
    for f in &frames {
        // Frame n is file (n − 1) mod 3, in name order: the same grey, byte for byte.
        let file = &files[usize::try_from((f.seq - 1) % 3).expect("index")];
        let grey = images::load(file).expect("load");
        assert_eq!(
            (f.width as usize, f.height as usize),
            (grey.width, grey.height)
        );
        assert!(
            f.pixels == grey.pixels,
            "frame {} is not {}",
            f.seq,
            file.display()
        );
        // The head's angles it is held at, in radians, on every frame.
        let [pan, tilt] = f.pan_tilt.expect("head angles");
        assert!((pan.to_degrees() + 90.0).abs() < 1e-9 && (tilt.to_degrees() - 35.0).abs() < 1e-9);
        let from_frame = detector
            .detect(tag_filter::apriltag::GreyView {
                width: f.width as usize,
                height: f.height as usize,
                pixels: &f.pixels,
            })
            .expect("detect");
        assert!(!from_frame.is_empty(), "tags in {}", file.display());
    }
}

#[test]
fn with_head_from_bus_each_frame_carries_the_angles_the_head_driver_reported_at_its_stamp() {
    let port = free_port();
    let hub = format!("tcp/127.0.0.1:{port}");
    let keys = Keys::new(&format!("test-head-{port}")).expect("keys");
    // The head's driver, as a stand-in: pan a ramp of 0.5 rad/s from 0.2
    // rad, tilt fixed at -0.3 rad, reported at 100 Hz, stamped when read.
    let t0 = bus::now_us();
    let pan_at = move |stamp_us: u64| 0.2 + 0.5 * (stamp_us.saturating_sub(t0) as f64 / 1e6);
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let (live, stopped): (Vec<Frame>, Vec<Frame>) = rt.block_on(async {
        let (session, sub) = hub_with_frames(&hub, &keys).await;
        let head_key = keys.camera_head("top");
        let driver_session = session.clone();
        let driver = tokio::spawn(async move {
            for seq in 0..600u64 {
                let stamp_us = bus::now_us();
                let angles = bus::HeadAngles {
                    seq,
                    stamp_us,
                    pan: pan_at(stamp_us),
                    tilt: -0.3,
                };
                let bytes = bus::encode(&angles).expect("encode");
                driver_session
                    .put(&head_key, bytes)
                    .encoding(bus::encoding_of::<bus::HeadAngles>())
                    .await
                    .expect("put");
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        });
        let mut camera = looping_camera(&hub, &keys, &["--head-from-bus"]);
        let mut frames = Vec::new();
        while frames.len() < 20 {
            let sample = next_sample(&sub).await;
            frames.push(decode::<Frame>(&sample.payload().to_bytes()).expect("a frame"));
        }
        // The driver stops: frames then go without angles.
        driver.abort();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut after = Vec::new();
        while after.len() < 3 {
            let sample = next_sample(&sub).await;
            let f = decode::<Frame>(&sample.payload().to_bytes()).expect("a frame");
            if f.stamp_us > bus::now_us().saturating_sub(100_000) {
                after.push(f);
            }
        }
        let _ = camera.kill();
        let _ = camera.wait();
        (frames, after)
    });
    // The first frames may come before the subscriber has any report.
    let with: Vec<&Frame> = live.iter().filter(|f| f.pan_tilt.is_some()).collect();
    assert!(
        with.len() >= 15,
        "{} of {} frames had angles",
        with.len(),
        live.len()
    );
    for f in with {
        let [pan, tilt] = f.pan_tilt.expect("angles");
        // A frame is sent as soon as it is stamped, so it mostly takes the
        // last report before its stamp (interpolation needs one after):
        // within the ramp's change over a report period and its delivery,
        // 0.5 rad/s × 40 ms, of the truth.
        let err = (pan - pan_at(f.stamp_us)).abs();
        assert!(err < 0.02, "pan {pan} at {}: {err} off", f.stamp_us);
        assert!((tilt + 0.3).abs() < 1e-12);
    }
    for f in stopped {
        assert!(
            f.pan_tilt.is_none(),
            "frame {} after the driver stopped",
            f.seq
        );
    }
}

#[test]
fn bad_options_are_errors_before_joining_the_bus() {
    for args in [
        vec!["camera", "--images", "/nonexistent/dir"],
        vec!["camera", "--images", ".", "--fps", "0"],
        vec!["camera", "--images", ".", "--camera", "no/slash"],
        vec!["camera", "--images", ".", "--device", "/dev/null"],
        vec!["camera", "--images", ".", "--size", "640x480"],
        vec!["camera", "--images", ".", "--pan-tilt", "400,0"],
        vec!["camera", "--device", "/dev/null", "--size", "0x480"],
        vec!["camera", "--device", "/dev/null", "--pixel-format", "H264"],
        vec!["camera"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
            .args(&args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .expect("runs");
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("error"), "{args:?}: {err}");
    }
}

#[test]
fn a_live_device_that_is_not_a_camera_is_named_in_the_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_tag-filter"))
        .args([
            "camera",
            "--device",
            "/dev/null",
            "--hub",
            "tcp/127.0.0.1:1",
        ])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/dev/null"), "{err}");
    if cfg!(feature = "v4l2") {
        // The device is opened (and refused) before the bus is joined.
        assert!(err.contains("V4L2 device"), "{err}");
    } else {
        assert!(err.contains("--features tag-filter/v4l2"), "{err}");
    }
}

/// The live source's own checks (feature `v4l2`; `.ci/run` runs them with
/// `cargo test --workspace --features tag-filter/v4l2 --test camera`). No
/// video device exists here: what is tested is every way of not being one.
#[cfg(feature = "v4l2")]
mod v4l2 {
    use std::path::Path;
    use tag_filter::v4l2::{frame_interval, open, CaptureError, Request};

    fn request() -> Request {
        Request {
            width: 640,
            height: 480,
            format: None,
            fps: 5.0,
        }
    }

    #[test]
    fn a_missing_node_and_a_node_that_is_not_v4l2_are_clear_errors() {
        let why = open(Path::new("/dev/video-not-here"), &request()).expect_err("missing");
        assert!(matches!(why, CaptureError::Open { .. }), "{why}");
        assert!(why.to_string().contains("/dev/video-not-here"), "{why}");
        assert!(why.is_fatal());
        // A character device that answers no V4L2 ioctl.
        let why = open(Path::new("/dev/null"), &request()).expect_err("not v4l2");
        assert!(matches!(why, CaptureError::Open { .. }), "{why}");
        assert!(why.to_string().contains("V4L2 device"), "{why}");
        // A plain file.
        let file = tempfile::NamedTempFile::new().expect("file");
        assert!(matches!(
            open(file.path(), &request()),
            Err(CaptureError::Open { .. })
        ));
    }

    #[test]
    fn frame_rates_become_intervals() {
        assert_eq!(frame_interval(5.0), Some((1000, 5000)));
        assert_eq!(frame_interval(29.97), Some((1000, 29970)));
        assert_eq!(frame_interval(0.0), None);
        assert_eq!(frame_interval(-5.0), None);
        assert_eq!(frame_interval(f64::NAN), None);
        assert_eq!(frame_interval(f64::INFINITY), None);
    }

    #[test]
    fn a_bad_frame_is_not_fatal_a_gone_device_is() {
        let bad = CaptureError::Frame {
            device: "/dev/video0".into(),
            reason: "x".into(),
        };
        assert!(!bad.is_fatal());
        let gone = CaptureError::Io {
            device: "/dev/video0".into(),
            what: "dequeuing a frame",
            error: std::io::Error::from_raw_os_error(19), // ENODEV
        };
        assert!(gone.is_fatal());
        assert!(gone.to_string().contains("dequeuing a frame"), "{gone}");
        let interrupted = CaptureError::Io {
            device: "/dev/video0".into(),
            what: "dequeuing a frame",
            error: std::io::Error::from(std::io::ErrorKind::Interrupted),
        };
        assert!(!interrupted.is_fatal());
    }
}
