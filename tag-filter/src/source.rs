//! `tag-filter camera`: a camera process. It publishes grey frames
//! (`bgbg.Frame`, mono8) on `<prefix>/camera/<camera>/image`, which the
//! tag-filter service detects tags in (`docs/perception.md`). Its source is
//! a sequence of image files, as a lab records them (PNG, JPEG, PGM; files
//! or directories in name order), replayed at a frame rate, (feature
//! `v4l2`) a live V4L2 camera, `--device /dev/videoN`, or a ROS 2 camera
//! driver's `sensor_msgs/Image` topic over rmw_zenoh, `--ros-image TOPIC`
//! ([`crate::ros_image`]).
//!
//! Each frame is stamped when it is published (a live frame: when it is
//! dequeued from the driver; a ROS image: its header's stamp) and numbered
//! per camera. An image that cannot
//! be read, a live frame that is corrupt, or one larger than a frame may
//! be, is skipped with the reason in the status (`last_error`, counter
//! `bad_image`); the process never stops for one. A camera that goes away
//! ends the process with an error.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{Frame, Keys, Node, Role};
use world_state::scenario::MAX_FRAME_PIXELS;

use crate::images::{files_of, load};

/// Options of `tag-filter camera`.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// Camera name: the scenario's `[[perception.camera]] name` whose
    /// intrinsics and pose the frames are for.
    #[arg(long, default_value = "top")]
    pub camera: String,
    /// Image files or directories (their images in name order) to publish
    /// as the camera's frames.
    #[arg(
        long = "images",
        num_args = 1..,
        required_unless_present_any = ["device", "ros_image"],
        conflicts_with_all = ["device", "ros_image"]
    )]
    pub images: Vec<PathBuf>,
    /// A live V4L2 camera instead of files, e.g. `/dev/video0` (needs the
    /// `v4l2` cargo feature).
    #[arg(long, conflicts_with = "ros_image")]
    pub device: Option<PathBuf>,
    /// A ROS 2 camera driver's `sensor_msgs/msg/Image` topic instead of
    /// files, e.g. `/camera/color/image_raw`, over rmw_zenoh (fully
    /// qualified; `docs/perception.md`, "Frames from ROS cameras").
    #[arg(long = "ros-image")]
    pub ros_image: Option<String>,
    /// With `--ros-image`: the `sensor_msgs/msg/CameraInfo` topic; default
    /// the image topic's sibling `camera_info` (the ROS convention).
    #[arg(long = "ros-camera-info")]
    pub ros_camera_info: Option<String>,
    /// With `--ros-image`: the ROS domain id (`ROS_DOMAIN_ID`).
    #[arg(long = "ros-domain", default_value_t = 0)]
    pub ros_domain: u32,
    /// With `--ros-image`: the ROS side's zenoh router (rmw_zenohd).
    #[arg(long = "ros-router", default_value = "tcp/127.0.0.1:7447")]
    pub ros_router: String,
    /// With `--ros-image`: the ROS distribution's rmw_zenoh key layout
    /// (`humble` writes no type hashes).
    #[arg(long = "ros-distro", value_enum, default_value = "jazzy")]
    pub ros_distro: bus::ros2::Distro,
    /// With `--ros-image`: whether the topic's frames are `raw` (e.g.
    /// `image_raw`) or already `rectified` (image_proc's `image_rect`),
    /// for comparing and writing the driver's calibration.
    #[arg(long, value_enum, default_value = "raw")]
    pub frames: crate::camera::Frames,
    /// With `--ros-image`: the scenario whose camera `--camera`'s
    /// intrinsics the driver's `camera_info` is compared with (counter
    /// `camera_info_mismatch`).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// With `--ros-image`: save the driver's `camera_info` to this file as
    /// a ROS calibration YAML (the camera calibrator's layout, with a
    /// `frames` line), for the scenario camera's `intrinsics`.
    #[arg(long = "write-calibration")]
    pub write_calibration: Option<PathBuf>,
    /// The live camera's frame size, `WIDTHxHEIGHT`: the scenario camera's
    /// `width` and `height`.
    #[arg(long, default_value = "1280x720", value_parser = parse_size, requires = "device")]
    pub size: (u32, u32),
    /// The live camera's pixel format as a V4L2 code (`GREY`, `YUYV`,
    /// `MJPG`, ...); default: the best the device offers for detection.
    #[arg(long = "pixel-format", requires = "device")]
    pub pixel_format: Option<crate::buffer::PixelFormat>,
    /// The pan/tilt head's angles the camera is held at, `PAN,TILT` in
    /// degrees, sent with every frame: a camera on a head
    /// (`[perception.camera.head]`) needs them, or tag-filter skips its
    /// frames (`no_head_angles`).
    #[arg(long = "pan-tilt", value_parser = parse_pan_tilt, allow_hyphen_values = true)]
    pub pan_tilt: Option<[f64; 2]>,
    /// A head that moves: each frame takes the angles the head's driver
    /// publishes on `<prefix>/camera/<camera>/head` (`bgbg.HeadAngles`),
    /// interpolated at the frame's stamp.
    #[arg(long = "head-from-bus", conflicts_with = "pan_tilt")]
    pub head_from_bus: bool,
    /// With `--head-from-bus`: the most a frame's stamp may be from the
    /// head angles it takes, ms; a frame farther from any goes without
    /// (tag-filter then skips it; counter `no_head_angles`).
    #[arg(
        long = "head-max-gap-ms",
        default_value_t = 100,
        requires = "head_from_bus"
    )]
    pub head_max_gap_ms: u64,
    /// Frames per second (files: of the cell's clock, `--speed` scales it;
    /// a live camera: asked of the driver, and at most this many published).
    #[arg(long, default_value_t = 5.0)]
    pub fps: f64,
    /// Start over after the last image, until stopped.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// `WIDTHxHEIGHT` (or `×`) as two sides of 1 to 16384 pixels.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X', '×'])
        .ok_or_else(|| format!("{s:?}: give WIDTHxHEIGHT, e.g. 1280x720"))?;
    let side = |t: &str| {
        t.trim()
            .parse::<u32>()
            .ok()
            .filter(|v| (1..=16_384).contains(v))
            .ok_or_else(|| format!("{s:?}: sides are whole numbers of 1 to 16384 pixels"))
    };
    Ok((side(w)?, side(h)?))
}

/// `PAN,TILT` in degrees as the frame's angles in radians; pan within
/// ±360°, tilt within ±180° (what a frame may carry).
fn parse_pan_tilt(s: &str) -> Result<[f64; 2], String> {
    let (pan, tilt) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: give PAN,TILT in degrees, e.g. -90,35"))?;
    let angle = |t: &str, limit: f64, what: &str| {
        t.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && v.abs() <= limit)
            .map(f64::to_radians)
            .ok_or_else(|| format!("{s:?}: {what} must be a number of degrees within ±{limit}"))
    };
    Ok([angle(pan, 360.0, "pan")?, angle(tilt, 180.0, "tilt")?])
}

/// One image read into a frame's pixels, or why it was not.
fn frame_of(path: &Path, seq: u64) -> Result<Frame, String> {
    let grey = load(path).map_err(|e| format!("{}: {e}", path.display()))?;
    frame_of_grey(grey, seq).map_err(|why| format!("{}: {why}", path.display()))
}

/// A grey image as the camera's frame `seq`, stamped now, or why it cannot
/// be one.
pub(crate) fn frame_of_grey(grey: crate::images::Grey, seq: u64) -> Result<Frame, String> {
    let (w, h) = (grey.width as u64, grey.height as u64);
    if w * h > MAX_FRAME_PIXELS {
        return Err(format!(
            "{w}×{h} is more than a frame may carry ({MAX_FRAME_PIXELS} pixels); scale it down"
        ));
    }
    Ok(Frame {
        seq,
        stamp_us: bus::now_us(),
        width: u32::try_from(grey.width).map_err(|e| e.to_string())?,
        height: u32::try_from(grey.height).map_err(|e| e.to_string())?,
        pan_tilt: None,
        pixels: grey.pixels,
    })
}

/// Run the camera process until its images are done (or, with `--loop`,
/// until stopped or the launcher goes); a live camera until stopped.
///
/// # Errors
/// Bad options, no image files, a live camera that cannot be opened or
/// goes away, or a bus failure.
pub async fn run(args: &CameraArgs) -> Result<()> {
    if !(args.fps.is_finite() && args.fps > 0.0 && args.fps <= 1000.0) {
        bail!("--fps {}: must be in (0, 1000]", args.fps);
    }
    Keys::check_name(&args.camera).context("--camera")?;
    if let Some(topic) = &args.ros_image {
        return crate::ros_image::run(args, topic).await;
    }
    for (set, flag) in [
        (args.ros_camera_info.is_some(), "--ros-camera-info"),
        (args.scenario.is_some(), "--scenario"),
        (args.write_calibration.is_some(), "--write-calibration"),
    ] {
        if set {
            bail!("{flag} is for a ROS camera: give --ros-image TOPIC too");
        }
    }
    if let Some(device) = &args.device {
        return live(args, device).await;
    }
    let mut files = Vec::new();
    for path in &args.images {
        if !path.exists() {
            bail!("--images {}: no such file or directory", path.display());
        }
        files.extend(files_of(path).with_context(|| format!("--images {}", path.display()))?);
    }
    if files.is_empty() {
        bail!("no image files (PNG, JPEG, PGM) in {:?}", args.images);
    }
    let out = Out::join(args).await?;
    out.node.set_field("images", serde_json::json!(files.len()));
    let mut every = tokio::time::interval(args.bus.period(args.fps));
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let gone = launcher_gone(&out.node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let mut term = sigterm()?;
    let mut seq = 0u64;
    tracing::info!(camera = %args.camera, images = files.len(), "camera running");
    loop {
        for path in &files {
            tokio::select! {
                () = &mut gone => return Ok(()),
                _ = tokio::signal::ctrl_c() => return Ok(()),
                _ = term.recv() => return Ok(()),
                _ = every.tick() => {}
            }
            seq += 1;
            let frame = frame_of(path, seq);
            out.send(frame).await;
        }
        if !args.repeat {
            // Let the last frame leave before the session closes.
            tokio::time::sleep(Duration::from_millis(200)).await;
            return Ok(());
        }
    }
}

/// The SIGTERM stream a launcher stops the process with.
pub(crate) fn sigterm() -> Result<tokio::signal::unix::Signal> {
    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")
}

/// The process on the bus: its node, the frame publisher, where the
/// head's angles come from.
pub(crate) struct Out {
    pub(crate) node: Node,
    publisher: bus::TypedPublisher<Frame>,
    head: Head,
}

/// Where a frame's head angles come from.
enum Head {
    /// A fixed camera: none.
    None,
    /// A head held still (`--pan-tilt`).
    Held([f64; 2]),
    /// A moving head's driver on the bus (`--head-from-bus`): its recent
    /// angles, oldest first.
    Bus {
        subscriber:
            zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>,
        recent: std::sync::Mutex<std::collections::VecDeque<bus::HeadAngles>>,
        max_gap_us: u64,
    },
}

/// Head angles kept for interpolation: a second of a 100 Hz driver.
const HEAD_HISTORY: usize = 128;

/// The head's angles at `stamp_us` from its recent reports (oldest first):
/// interpolated between the reports on either side, or the nearest one,
/// when that is within `max_gap_us`; `None` otherwise. Pan is interpolated
/// the short way round.
fn angles_at(recent: &[bus::HeadAngles], stamp_us: u64, max_gap_us: u64) -> Option<[f64; 2]> {
    let after = recent.partition_point(|a| a.stamp_us <= stamp_us);
    let before = after.checked_sub(1).and_then(|i| recent.get(i));
    let next = recent.get(after);
    let gap = |a: &bus::HeadAngles| a.stamp_us.abs_diff(stamp_us);
    match (before, next) {
        (Some(b), Some(n)) if gap(b) <= max_gap_us && gap(n) <= max_gap_us => {
            let span = (n.stamp_us - b.stamp_us) as f64;
            let t = if span > 0.0 {
                (stamp_us - b.stamp_us) as f64 / span
            } else {
                0.0
            };
            let turn = (n.pan - b.pan + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            Some([b.pan + t * turn, b.tilt + t * (n.tilt - b.tilt)])
        }
        (b, n) => [b, n]
            .into_iter()
            .flatten()
            .filter(|a| gap(a) <= max_gap_us)
            .min_by_key(|a| gap(a))
            .map(|a| [a.pan, a.tilt]),
    }
}

impl Out {
    /// Join the bus as the camera.
    pub(crate) async fn join(args: &CameraArgs) -> Result<Self> {
        let keys = args.bus.keys()?;
        let node = Node::open(&args.bus.member(), keys.clone(), Role::Camera, &args.camera)
            .await
            .context("joining the bus")?;
        let publisher = node
            .publisher::<Frame>(keys.camera_image(&args.camera))
            .await?;
        let head = if let Some([pan, tilt]) = args.pan_tilt {
            node.set_field(
                "pan_tilt_deg",
                serde_json::json!([pan.to_degrees(), tilt.to_degrees()]),
            );
            Head::Held([pan, tilt])
        } else if args.head_from_bus {
            let subscriber = node
                .session()
                .declare_subscriber(keys.camera_head(&args.camera))
                .with(zenoh::handlers::RingChannel::new(HEAD_HISTORY))
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to the head's angles: {e}"))?;
            Head::Bus {
                subscriber,
                recent: std::sync::Mutex::new(std::collections::VecDeque::new()),
                max_gap_us: args.head_max_gap_ms.saturating_mul(1000),
            }
        } else {
            Head::None
        };
        Ok(Self {
            node,
            publisher,
            head,
        })
    }

    /// The head's angles for a frame stamped `stamp_us`.
    fn head_angles(&self, stamp_us: u64) -> Option<[f64; 2]> {
        match &self.head {
            Head::None => None,
            Head::Held(angles) => Some(*angles),
            Head::Bus {
                subscriber,
                recent,
                max_gap_us,
            } => {
                let mut recent = recent
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                while let Ok(Some(sample)) = subscriber.try_recv() {
                    if let Some(a) = self.node.decode_sample::<bus::HeadAngles>(&sample) {
                        // Reports out of order are put in their place.
                        let at = recent.partition_point(|r| r.stamp_us <= a.stamp_us);
                        recent.insert(at, a);
                        if recent.len() > HEAD_HISTORY {
                            recent.pop_front();
                        }
                    }
                }
                let angles = angles_at(recent.make_contiguous(), stamp_us, *max_gap_us);
                if angles.is_none() {
                    self.node.count("no_head_angles");
                }
                angles
            }
        }
    }

    /// Publish a frame, or count and report why there is none.
    pub(crate) async fn send(&self, frame: Result<Frame, String>) {
        match frame {
            Ok(mut frame) => {
                frame.pan_tilt = self.head_angles(frame.stamp_us);
                if let Err(e) = self.publisher.put(&frame).await {
                    self.node.set_error(format!("publish: {e}"));
                } else {
                    self.node.count("frames");
                }
            }
            Err(why) => {
                self.node.count("bad_image");
                self.node.set_error(why);
            }
        }
    }
}

/// `--device` in a build without the `v4l2` feature.
#[cfg(not(feature = "v4l2"))]
async fn live(_args: &CameraArgs, device: &Path) -> Result<()> {
    bail!(
        "--device {}: this tag-filter is built without live cameras; \
         build it with `cargo build --workspace --features tag-filter/v4l2` (docs/perception.md)",
        device.display()
    )
}

/// Publish a live V4L2 camera's frames until stopped. The device is opened
/// before joining the bus, so a wrong one is an error at once; frames are
/// read on a thread of their own and handed over through a queue of two
/// (a slow bus drops frames at the camera, not stale ones later).
#[cfg(feature = "v4l2")]
async fn live(args: &CameraArgs, device: &Path) -> Result<()> {
    use crate::v4l2::{open, Request};
    let (width, height) = args.size;
    if u64::from(width) * u64::from(height) > MAX_FRAME_PIXELS {
        bail!("--size {width}x{height}: more than a frame may carry ({MAX_FRAME_PIXELS} pixels)");
    }
    let request = Request {
        width,
        height,
        format: args.pixel_format,
        fps: args.fps,
    };
    let mut capture = open(device, &request)?;
    let out = Out::join(args).await?;
    let layout = *capture.layout();
    out.node
        .set_field("device", serde_json::json!(device.display().to_string()));
    out.node
        .set_field("card", serde_json::json!(capture.card()));
    out.node
        .set_field("pixel_format", serde_json::json!(layout.format.to_string()));
    out.node
        .set_field("size", serde_json::json!([layout.width, layout.height]));
    out.node
        .set_field("driver_fps", serde_json::json!(capture.fps()));
    tracing::info!(camera = %args.camera, device = %device.display(), card = capture.card(),
        format = %layout.format, width, height, fps = ?capture.fps(), "live camera running");
    let (tx, mut rx) = tokio::sync::mpsc::channel(2);
    let gate = LiveGate::new(args.fps);
    std::thread::Builder::new()
        .name("v4l2-capture".into())
        .spawn(move || {
            let mut gate = gate;
            loop {
                let got = capture.next_grey();
                let stamp_us = bus::now_us();
                let fatal = got.as_ref().is_err_and(crate::v4l2::CaptureError::is_fatal);
                if got.is_ok() && !gate.pass(stamp_us) {
                    continue;
                }
                // A full queue drops this frame; the bad news of a gone
                // device waits for room.
                let item = (got, stamp_us);
                let sent = if fatal {
                    tx.blocking_send(item).is_ok()
                } else {
                    !matches!(
                        tx.try_send(item),
                        Err(tokio::sync::mpsc::error::TrySendError::Closed(_))
                    )
                };
                if fatal || !sent {
                    return;
                }
            }
        })
        .context("starting the capture thread")?;
    let gone = launcher_gone(&out.node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let mut term = sigterm()?;
    let mut seq = 0u64;
    loop {
        let (got, stamp_us) = tokio::select! {
            () = &mut gone => return Ok(()),
            _ = tokio::signal::ctrl_c() => return Ok(()),
            _ = term.recv() => return Ok(()),
            got = rx.recv() => got.context("the capture thread ended")?,
        };
        match got {
            Ok(grey) => {
                seq += 1;
                let frame = frame_of_grey(grey, seq).map(|f| Frame { stamp_us, ..f });
                out.send(frame).await;
            }
            Err(e) if e.is_fatal() => return Err(e).context("the live camera"),
            Err(e) => out.send(Err(e.to_string())).await,
        }
    }
}

/// At most `fps` frames a second through, whatever the driver delivers.
#[cfg(any(feature = "v4l2", test))]
#[derive(Debug, Clone, Copy)]
struct LiveGate {
    period_us: u64,
    last_us: Option<u64>,
}

#[cfg(any(feature = "v4l2", test))]
impl LiveGate {
    fn new(fps: f64) -> Self {
        // The driver's own rate jitters: let a frame through at 90 % of the
        // period, or 30 fps asked of a 30 fps camera would pass only 15.
        Self {
            period_us: (0.9e6 / fps) as u64,
            last_us: None,
        }
    }

    /// Whether a frame at `now_us` goes out.
    fn pass(&mut self, now_us: u64) -> bool {
        if self
            .last_us
            .is_some_and(|t| now_us.saturating_sub(t) < self.period_us)
        {
            return false;
        }
        self.last_us = Some(now_us);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_becomes_a_numbered_frame_and_a_bad_one_a_reason() {
        let dir = tempfile::tempdir().expect("dir");
        let png = dir.path().join("a.png");
        let grey = crate::images::Grey {
            width: 8,
            height: 4,
            pixels: (0..32).collect(),
        };
        grey.save_png(&png).expect("png");
        let f = frame_of(&png, 7).expect("frame");
        assert_eq!((f.seq, f.width, f.height), (7, 8, 4));
        assert_eq!(f.pixels, grey.pixels);
        assert!(f.stamp_us > 0);
        let broken = dir.path().join("b.png");
        std::fs::write(&broken, b"\x89PNG\r\n\x1a\nnot really").expect("write");
        let why = frame_of(&broken, 8).expect_err("corrupt");
        assert!(why.contains("b.png"), "{why}");
        // Wider than a frame may be: refused, not sent.
        let wide = dir.path().join("wide.pgm");
        let (w, h) = (2000usize, 1000usize);
        let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
        pgm.extend(std::iter::repeat_n(128u8, w * h));
        std::fs::write(&wide, pgm).expect("write");
        let why = frame_of(&wide, 9).expect_err("too large");
        assert!(
            why.contains("scale it down") && why.contains("wide.pgm"),
            "{why}"
        );
    }

    #[test]
    fn a_frame_takes_the_head_angles_of_its_moment() {
        let at = |stamp_us: u64, pan: f64, tilt: f64| bus::HeadAngles {
            seq: 0,
            stamp_us,
            pan,
            tilt,
        };
        let recent = [
            at(1_000, 0.0, 0.2),
            at(1_100, 0.1, 0.4),
            at(1_300, 0.3, 0.4),
        ];
        let close = |a: Option<[f64; 2]>, b: [f64; 2]| {
            a.is_some_and(|a| (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12)
        };
        // Between two reports: interpolated.
        assert!(close(angles_at(&recent, 1_050, 100), [0.05, 0.3]));
        assert!(close(angles_at(&recent, 1_200, 100), [0.2, 0.4]));
        // On a report, and past the last one within the gap: that report.
        assert!(close(angles_at(&recent, 1_100, 100), [0.1, 0.4]));
        assert!(close(angles_at(&recent, 1_350, 100), [0.3, 0.4]));
        // Before the first within the gap: the first.
        assert!(close(angles_at(&recent, 950, 100), [0.0, 0.2]));
        // A hole in the reports wider than the gap: the nearer side.
        assert!(close(angles_at(&recent, 1_150, 60), [0.1, 0.4]));
        // Too far from every report, or none: nothing.
        assert_eq!(angles_at(&recent, 1_500, 100), None);
        assert_eq!(angles_at(&recent, 800, 100), None);
        assert_eq!(angles_at(&[], 1_000, 100), None);
        // Pan across ±π goes the short way round.
        let wrap = [at(0, 3.1, 0.0), at(100, -3.1, 0.0)];
        let mid = angles_at(&wrap, 50, 100).expect("angles");
        assert!(
            (mid[0].abs() - std::f64::consts::PI).abs() < 1e-9,
            "{mid:?}"
        );
    }

    #[test]
    fn head_angles_parse_in_degrees_and_bad_ones_say_how() {
        let [pan, tilt] = parse_pan_tilt("-90,35.5").expect("angles");
        assert!((pan + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((tilt - 35.5f64.to_radians()).abs() < 1e-12);
        assert!(parse_pan_tilt(" 360 , -180 ").is_ok());
        for bad in ["90", "361,0", "0,181", "nan,0", "0,inf", "a,b", ","] {
            assert!(parse_pan_tilt(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn sizes_parse_and_bad_ones_say_how() {
        assert_eq!(parse_size("1280x720"), Ok((1280, 720)));
        assert_eq!(parse_size("640×480"), Ok((640, 480)));
        assert_eq!(parse_size("640X480"), Ok((640, 480)));
        for bad in ["1280", "0x720", "x", "1280x-1", "99999x2", "axb"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_live_gate_passes_at_most_the_rate_asked_for() {
        let mut gate = LiveGate::new(5.0);
        // A 30 fps camera for two seconds: ~10 frames of 60 go out.
        let passed = (0..60u64)
            .filter(|i| gate.pass(1_000_000 + i * 33_333))
            .count();
        assert!((9..=11).contains(&passed), "{passed}");
        // Asked for the driver's own rate: every frame, despite jitter.
        let mut gate = LiveGate::new(30.0);
        let jitter = [0u64, 34_000, 65_500, 100_100, 133_000, 166_900];
        assert!(jitter.iter().all(|t| gate.pass(*t)));
    }
}
