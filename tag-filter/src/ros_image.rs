//! Frames from ROS cameras: `tag-filter camera --ros-image TOPIC` takes a
//! ROS 2 camera driver's `sensor_msgs/msg/Image` and
//! `sensor_msgs/msg/CameraInfo` over rmw_zenoh (the wire of
//! [`bus::ros2`]) and publishes the images as `bgbg.Frame`s, so any ROS
//! camera driver (realsense-ros, usb_cam, v4l2_camera, image_proc's
//! rectified output) feeds the cell (`docs/perception.md`, "Frames from
//! ROS cameras").
//!
//! The pure parts, tested without a ROS install: the two message types
//! field for field as `sensor_msgs` defines them (ros2/common_interfaces,
//! `sensor_msgs/msg/Image.msg`, `CameraInfo.msg`), their REP-2011 type
//! hashes ([`registry`]), an image's pixels to grey ([`grey_of`]: the
//! encodings of `sensor_msgs/image_encodings.hpp` a camera sends, with its
//! row `step` and byte order), and a `CameraInfo` to calibration fields
//! ([`fields_of`]). The process around them is [`run`].

use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use bus::ros2::keys::{qualified, topic_key, RosType};
use bus::ros2::liveliness::{entity_token, node_token, EntityKind, NodeId, Qos};
use bus::ros2::msgs::Header;
use bus::ros2::type_hash::{field_type, Field, Registry, HEADER};
use bus::ros2::{decode, decode_within, CdrError};
use bus::Frame;
use serde::{Deserialize, Serialize};

use crate::buffer::{to_grey, BufferError, Layout, PixelFormat};
use crate::camera::{CameraError, CameraInfoFields, Frames, Intrinsics, Readout};
use crate::images::Grey;
use crate::source::{sigterm, CameraArgs, Out};

/// `sensor_msgs/msg/Image`: an uncompressed image.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Image {
    /// Acquisition time, and the camera's optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`mono8`, `rgb8`, `yuv422`, ...).
    pub encoding: String,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes from one row's start to the next's.
    pub step: u32,
    /// The pixels, `step * height` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost pixel of the region.
    pub x_offset: u32,
    /// Topmost pixel of the region.
    pub y_offset: u32,
    /// Rows (0: the full image).
    pub height: u32,
    /// Columns (0: the full image).
    pub width: u32,
    /// Whether a rectified image of the region is wanted.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: a camera's calibration, published
/// alongside its images.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and optical frame of the image it describes.
    pub header: Header,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`.
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// The raw image's intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// The rectified image's projection matrix, row-major.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1: none).
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// The region of the sensor the image is (all zero: the whole image).
    pub roi: RegionOfInterest,
}

/// `sensor_msgs/msg/Image` as rmw_zenoh names it; the hash is what
/// [`registry`] computes (tested, and checked against the hash ROS 2
/// publishes).
pub const IMAGE: RosType = RosType {
    name: "sensor_msgs/msg/Image",
    hash: "d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
};

/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: RosType = RosType {
    name: "sensor_msgs/msg/CameraInfo",
    hash: "b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
};

/// Largest `Image` payload taken, bytes: a 4096×4096 RGBA image with room
/// to spare (1280×720 rgb8 is 2.8 MB). Larger samples are skipped with a
/// clear error, never allocated.
pub const IMAGE_MAX_PAYLOAD: usize = 64 << 20;

/// The type descriptions of `sensor_msgs`' `Image` and `CameraInfo`, on top
/// of [`Registry::builtin`], for their type hashes.
#[must_use]
pub fn registry() -> Registry {
    use field_type::{BOOLEAN, DOUBLE, STRING, UINT32, UINT8, UNBOUNDED_SEQUENCE};
    let mut r = Registry::builtin();
    r.message(
        IMAGE.name,
        vec![
            Field::nested("header", HEADER),
            Field::plain("height", UINT32),
            Field::plain("width", UINT32),
            Field::plain("encoding", STRING),
            Field::plain("is_bigendian", UINT8),
            Field::plain("step", UINT32),
            Field::plain("data", UINT8 + UNBOUNDED_SEQUENCE),
        ],
    )
    .message(
        "sensor_msgs/msg/RegionOfInterest",
        vec![
            Field::plain("x_offset", UINT32),
            Field::plain("y_offset", UINT32),
            Field::plain("height", UINT32),
            Field::plain("width", UINT32),
            Field::plain("do_rectify", BOOLEAN),
        ],
    )
    .message(
        CAMERA_INFO.name,
        vec![
            Field::nested("header", HEADER),
            Field::plain("height", UINT32),
            Field::plain("width", UINT32),
            Field::plain("distortion_model", STRING),
            Field::plain("d", DOUBLE + UNBOUNDED_SEQUENCE),
            Field::array("k", DOUBLE, 9),
            Field::array("r", DOUBLE, 9),
            Field::array("p", DOUBLE, 12),
            Field::plain("binning_x", UINT32),
            Field::plain("binning_y", UINT32),
            Field::nested("roi", "sensor_msgs/msg/RegionOfInterest"),
        ],
    );
    r
}

/// An image that cannot be a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// Not a ROS 2 image at all (truncated, too large, another type).
    #[error("not a sensor_msgs/Image: {0}")]
    Decode(#[from] CdrError),
    /// An encoding this does not turn into grey (Bayer, float, JPEG, ...).
    #[error(
        "encoding `{0}` is not one this reads (mono8, mono16, rgb8, bgr8, rgba8, bgra8, \
         yuv422/uyvy, yuv422_yuy2/yuyv)"
    )]
    Encoding(String),
    /// The pixels do not fit the image's size and step.
    #[error("{0}")]
    Buffer(#[from] BufferError),
    /// A four-byte encoding's rows shorter than their pixels.
    #[error("{step} bytes a row is less than the {need} that {width} {encoding} pixels (4 bytes each) need")]
    Stride {
        /// `rgba8`, `bgra8`, `8UC4`.
        encoding: String,
        /// Pixels a row.
        width: usize,
        /// The image's `step`.
        step: usize,
        /// Bytes the row's pixels take.
        need: usize,
    },
    /// A four-byte encoding's pixels fewer than its rows need.
    #[error("{got} bytes, a {encoding} image of this size and step needs {need}")]
    Short {
        /// `rgba8`, `bgra8`, `8UC4`.
        encoding: String,
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
}

/// How an encoding's pixels become grey.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Packing {
    /// A layout [`to_grey`] reads.
    Buffer(PixelFormat),
    /// Four bytes a pixel, red at this offset and blue at the other end.
    FourBytes {
        /// Offset of red in the pixel (0 for `rgba8`, 2 for `bgra8`).
        red: usize,
    },
}

/// The packing of a `sensor_msgs` encoding (`image_encodings.hpp`; the
/// OpenCV names `8UC1`, `16UC1` too). 16-bit luma keeps its high byte:
/// the second of a little-endian pixel (V4L2's `Y16 `), the first of a
/// big-endian one (the same bytes YUYV's luma is read from).
fn packing(encoding: &str, big_endian: bool) -> Option<Packing> {
    Some(match encoding {
        "mono8" | "8UC1" => Packing::Buffer(PixelFormat::Grey),
        "mono16" | "16UC1" if big_endian => Packing::Buffer(PixelFormat::Yuyv),
        "mono16" | "16UC1" => Packing::Buffer(PixelFormat::Y16),
        "rgb8" => Packing::Buffer(PixelFormat::Rgb24),
        "bgr8" | "8UC3" => Packing::Buffer(PixelFormat::Bgr24),
        "rgba8" => Packing::FourBytes { red: 0 },
        "bgra8" | "8UC4" => Packing::FourBytes { red: 2 },
        "yuv422" | "uyvy" => Packing::Buffer(PixelFormat::Uyvy),
        "yuv422_yuy2" | "yuyv" => Packing::Buffer(PixelFormat::Yuyv),
        _ => return None,
    })
}

/// The grey image of a ROS image: luma as the camera computed it for YUV
/// encodings, ITU-R BT.601 luma of colour ones ([`crate::buffer`]'s), the
/// high byte of 16-bit ones; rows `step` bytes apart.
///
/// # Errors
/// An encoding this does not read, or pixels that do not fit the size and
/// step.
pub fn grey_of(image: &Image) -> Result<Grey, ImageError> {
    let big_endian = image.is_bigendian != 0;
    let packing = packing(&image.encoding, big_endian)
        .ok_or_else(|| ImageError::Encoding(image.encoding.clone()))?;
    let (width, height, step) = (
        image.width as usize,
        image.height as usize,
        image.step as usize,
    );
    match packing {
        Packing::Buffer(format) => Ok(to_grey(
            &Layout {
                format,
                width,
                height,
                bytes_per_line: step,
            },
            &image.data,
        )?),
        Packing::FourBytes { red } => {
            let row = width
                .checked_mul(4)
                .ok_or(BufferError::Empty { width, height })?;
            if width == 0 || height == 0 {
                return Err(BufferError::Empty { width, height }.into());
            }
            if step < row {
                return Err(ImageError::Stride {
                    encoding: image.encoding.clone(),
                    width,
                    step,
                    need: row,
                });
            }
            let need = step.saturating_mul(height - 1).saturating_add(row);
            if image.data.len() < need {
                return Err(ImageError::Short {
                    encoding: image.encoding.clone(),
                    need,
                    got: image.data.len(),
                });
            }
            let mut pixels = Vec::with_capacity(width * height);
            for y in 0..height {
                let r = &image.data[y * step..y * step + row];
                pixels.extend(
                    r.chunks_exact(4)
                        .map(|p| crate::buffer::bt601(p[red], p[1], p[2 - red])),
                );
            }
            Ok(Grey {
                width,
                height,
                pixels,
            })
        }
    }
}

/// The calibration fields of the images a `CameraInfo` describes: its
/// `height`, `width`, `K` and `P` are of the full calibrated resolution,
/// adjusted here for its `binning_x`, `binning_y` and `roi` to the image
/// the camera sends ([`CameraInfoFields::of_readout`], as image_geometry's
/// `PinholeCameraModel` does).
///
/// # Errors
/// A region of interest outside the calibrated image, or binning that
/// leaves it no pixels.
pub fn fields_of(info: &CameraInfo) -> Result<CameraInfoFields, CameraError> {
    let full = CameraInfoFields {
        width: info.width,
        height: info.height,
        distortion_model: info.distortion_model.clone(),
        d: info.d.clone(),
        k: info.k,
        r: info.r,
        p: info.p,
    };
    full.of_readout(&Readout {
        binning_x: info.binning_x,
        binning_y: info.binning_y,
        x_offset: info.roi.x_offset,
        y_offset: info.roi.y_offset,
        width: info.roi.width,
        height: info.roi.height,
    })
}

/// The `camera_info` topic of an image topic, by the ROS convention (the
/// image topic's sibling: `/camera/color/image_raw` →
/// `/camera/color/camera_info`).
#[must_use]
pub fn camera_info_topic(image_topic: &str) -> String {
    let t = image_topic.trim_end_matches('/');
    match t.rfind('/') {
        Some(i) => format!("{}/camera_info", &t[..i]),
        None => "camera_info".to_owned(),
    }
}

/// One image sample as the camera's frame `seq`, stamped with its header's
/// stamp (when it has one; else now, counted `unstamped` by the caller).
/// Returns the frame and whether it was stamped by the image.
///
/// # Errors
/// Why the sample is no frame: not an image, an encoding not read, pixels
/// that do not fit, or more pixels than a frame may carry.
pub fn frame_of_sample(payload: &[u8], seq: u64) -> Result<(Frame, bool), String> {
    let image: Image =
        decode_within(payload, IMAGE_MAX_PAYLOAD).map_err(|e| ImageError::from(e).to_string())?;
    let grey = grey_of(&image).map_err(|e| e.to_string())?;
    let frame = crate::source::frame_of_grey(grey, seq)?;
    let stamp = image.header.stamp;
    match stamp
        .to_micros()
        .filter(|_| stamp.sec != 0 || stamp.nanosec != 0)
    {
        Some(stamp_us) => Ok((Frame { stamp_us, ..frame }, true)),
        None => Ok((frame, false)),
    }
}

/// What the process knows of the driver's calibration.
struct Calibration<'a> {
    /// The scenario camera's intrinsics, to compare with (`--scenario`).
    expected: Option<Intrinsics>,
    /// Frames as `--frames` says.
    frames: Frames,
    /// `--write-calibration`.
    write: Option<&'a Path>,
    /// The last fields seen (each distinct one is checked and written once).
    last: Option<CameraInfoFields>,
}

impl Calibration<'_> {
    /// Take one `CameraInfo` sample.
    fn take(&mut self, out: &Out, payload: &[u8]) {
        let info: CameraInfo = match decode(payload) {
            Ok(info) => info,
            Err(e) => {
                out.node.count("bad_camera_info");
                out.node
                    .set_error(format!("not a sensor_msgs/CameraInfo: {e}"));
                return;
            }
        };
        let fields = match fields_of(&info) {
            Ok(fields) => fields,
            Err(e) => {
                out.node.count("bad_camera_info");
                out.node.set_error(format!("camera_info: {e}"));
                return;
            }
        };
        if self.last.as_ref() == Some(&fields) {
            return;
        }
        out.node.set_field(
            "camera_info",
            serde_json::json!({
                "width": fields.width,
                "height": fields.height,
                "distortion_model": fields.distortion_model,
                "k": fields.k,
                "binning": [info.binning_x, info.binning_y],
                "roi": [info.roi.x_offset, info.roi.y_offset, info.roi.width, info.roi.height],
                "frame_id": info.header.frame_id,
            }),
        );
        match &self.expected {
            Some(expected) => {
                if let Some(why) = fields.mismatch(expected) {
                    out.node.count("camera_info_mismatch");
                    tracing::warn!(%why, "the driver's camera_info disagrees with the scenario camera's intrinsics");
                    out.node
                        .set_error(format!("camera_info disagrees with the scenario: {why}"));
                } else {
                    tracing::info!(
                        "the driver's camera_info agrees with the scenario camera's intrinsics"
                    );
                }
            }
            None => tracing::info!("camera_info received (no --scenario to compare it with)"),
        }
        if let Some(path) = self.write {
            let name = if info.header.frame_id.is_empty() {
                "camera"
            } else {
                &info.header.frame_id
            };
            match std::fs::write(path, fields.to_ros_yaml(name, self.frames)) {
                Ok(()) => tracing::info!(path = %path.display(), "calibration written"),
                Err(e) => out
                    .node
                    .set_error(format!("--write-calibration {}: {e}", path.display())),
            }
        }
        self.last = Some(fields);
    }
}

/// The ROS node name of camera `camera`: `bgbg_camera_` and the name with
/// every character but ASCII letters, digits and underscores made an
/// underscore, so it is a valid ROS name (letters, digits, underscores,
/// not starting with a digit: the prefix sees to that) whatever the
/// camera is called.
#[must_use]
pub fn node_name(camera: &str) -> String {
    let tail: String = camera
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("bgbg_camera_{tail}")
}

/// Images kept between the subscriber and the loop: the latest two (a slow
/// bus drops frames here, not stale ones later).
const IMAGE_QUEUE: usize = 2;

/// Run `tag-filter camera --ros-image TOPIC` until stopped: subscribe to the
/// topic's images and its `camera_info` on the ROS side's zenoh router,
/// announce the subscriptions in the ROS graph (rmw_zenoh's liveliness
/// tokens: drivers that publish only to subscribers see one), and publish
/// each image as a frame.
///
/// # Errors
/// Bad options, an unreadable scenario, or a bus failure on either side.
pub async fn run(args: &CameraArgs, topic: &str) -> Result<()> {
    let image_topic = qualified("", topic);
    if image_topic.is_empty() {
        bail!("--ros-image {topic:?}: no topic");
    }
    let info_topic = qualified(
        "",
        &args
            .ros_camera_info
            .clone()
            .unwrap_or_else(|| camera_info_topic(&image_topic)),
    );
    let expected = match &args.scenario {
        Some(path) => {
            let scenario = world_state::Scenario::load(path)
                .with_context(|| format!("--scenario {}", path.display()))?;
            let camera = scenario
                .perception
                .cameras
                .iter()
                .find(|c| c.name == args.camera)
                .with_context(|| {
                    format!(
                        "--camera {}: not a camera of {}",
                        args.camera,
                        path.display()
                    )
                })?;
            let mut k = Intrinsics::of_camera(camera).context("the scenario camera")?;
            if camera.intrinsics.is_none() {
                k.frames = args.frames;
            }
            if k.frames != args.frames {
                tracing::warn!(
                    file = k.frames.as_str(),
                    flag = args.frames.as_str(),
                    "the scenario camera's calibration and --frames disagree on raw or rectified frames"
                );
            }
            Some(k)
        }
        None => None,
    };
    let (domain, distro) = (args.ros_domain, args.ros_distro);
    let out = Out::join(args).await?;
    let router = &args.ros_router;
    let config = bus::BusConfig::member(router)
        .to_zenoh()
        .map_err(anyhow::Error::msg)?;
    let ros = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("joining the ROS side at {router}: {e}"))?;
    let image_key = topic_key(domain, &image_topic, &IMAGE, distro);
    let info_key = topic_key(domain, &info_topic, &CAMERA_INFO, distro);
    let images = ros
        .declare_subscriber(&image_key)
        .with(zenoh::handlers::RingChannel::new(IMAGE_QUEUE))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {image_key}: {e}"))?;
    let infos = ros
        .declare_subscriber(&info_key)
        .with(zenoh::handlers::RingChannel::new(1))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {info_key}: {e}"))?;
    let node = NodeId {
        domain,
        zid: ros.zid().to_string(),
        node: 0,
        enclave: "/".into(),
        namespace: "/".into(),
        name: node_name(&args.camera),
    };
    // Sensor-data QoS: best effort takes a reliable publisher's samples too.
    let qos = Qos {
        best_effort: true,
        transient_local: false,
        depth: 5,
    };
    let mut tokens = Vec::new();
    for key in [
        node_token(&node),
        entity_token(
            &node,
            1,
            EntityKind::Subscription,
            &format!("/{image_topic}"),
            &IMAGE,
            &qos,
            distro,
        ),
        entity_token(
            &node,
            2,
            EntityKind::Subscription,
            &format!("/{info_topic}"),
            &CAMERA_INFO,
            &qos,
            distro,
        ),
    ] {
        tokens.push(
            ros.liveliness()
                .declare_token(&key)
                .await
                .map_err(|e| anyhow::anyhow!("liveliness token {key}: {e}"))?,
        );
    }
    out.node
        .set_field("ros_image", serde_json::json!(image_key));
    out.node
        .set_field("ros_camera_info", serde_json::json!(info_key));
    tracing::info!(camera = %args.camera, image = %image_key, camera_info = %info_key, %router,
        "ROS camera running");
    let mut calibration = Calibration {
        expected,
        frames: args.frames,
        write: args.write_calibration.as_deref(),
        last: None,
    };
    let gone = bus::cli::launcher_gone(&out.node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let mut term = sigterm()?;
    let mut seq = 0u64;
    let mut last_stamp_us = 0u64;
    loop {
        tokio::select! {
            () = &mut gone => break,
            _ = tokio::signal::ctrl_c() => break,
            _ = term.recv() => break,
            info = infos.recv_async() => {
                let sample = info.map_err(|e| anyhow::anyhow!("camera_info subscriber: {e}"))?;
                calibration.take(&out, &sample.payload().to_bytes());
            }
            image = images.recv_async() => {
                let sample = image.map_err(|e| anyhow::anyhow!("image subscriber: {e}"))?;
                seq += 1;
                let frame = match frame_of_sample(&sample.payload().to_bytes(), seq) {
                    Ok((frame, stamped)) => {
                        if !stamped {
                            out.node.count("unstamped");
                        }
                        if frame.stamp_us < last_stamp_us {
                            out.node.count("stamp_backwards");
                        }
                        last_stamp_us = frame.stamp_us;
                        Ok(frame)
                    }
                    Err(why) => Err(why),
                };
                out.send(frame).await;
            }
        }
    }
    drop(tokens);
    // Let the last frame leave before the sessions close.
    tokio::time::sleep(Duration::from_millis(100)).await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::ros2::{encode, Time};

    #[test]
    fn the_type_hashes_are_what_the_calculator_computes() {
        let r = registry();
        for ty in [IMAGE, CAMERA_INFO] {
            assert_eq!(
                r.type_hash(ty.name).expect("described"),
                ty.hash,
                "{}",
                ty.name
            );
        }
    }

    /// One pixel's bytes of a grey value.
    type Pixel = fn(u8) -> Vec<u8>;

    fn image(encoding: &str, width: u32, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            header: Header {
                stamp: Time {
                    sec: 1_700_000_000,
                    nanosec: 250_000_000,
                },
                frame_id: "camera_optical_frame".into(),
            },
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        }
    }

    #[test]
    fn every_encoding_becomes_the_same_grey_with_padded_rows() {
        // A 3×2 image of known grey, each encoding with 2 bytes of row padding.
        let grey = [10u8, 128, 250, 0, 77, 255];
        let rows = |bpp: usize, px: Pixel| {
            let mut data = Vec::new();
            for row in grey.chunks(3) {
                for g in row {
                    data.extend(px(*g));
                }
                data.extend([0xAA, 0xBB]);
            }
            (u32::try_from(3 * bpp + 2).expect("step"), data)
        };
        let cases: [(&str, usize, Pixel); 6] = [
            ("mono8", 1, |g| vec![g]),
            ("rgb8", 3, |g| vec![g, g, g]),
            ("bgr8", 3, |g| vec![g, g, g]),
            ("rgba8", 4, |g| vec![g, g, g, 9]),
            ("bgra8", 4, |g| vec![g, g, g, 9]),
            ("mono16", 2, |g| vec![0x37, g]),
        ];
        for (encoding, bpp, px) in &cases {
            let (step, data) = rows(*bpp, *px);
            let got = grey_of(&image(encoding, 3, 2, step, data)).expect(encoding);
            assert_eq!(got.pixels, grey, "{encoding}");
        }
        // Big-endian mono16: the high byte comes first.
        let (step, data) = rows(2, |g| vec![g, 0x37]);
        let mut be = image("mono16", 3, 2, step, data);
        be.is_bigendian = 1;
        assert_eq!(grey_of(&be).expect("be").pixels, grey);
        // 4:2:2 (width 4): luma every other byte, chroma first (UYVY) or second (YUYV).
        let luma = [10u8, 20, 30, 40, 50, 60, 70, 80];
        let uyvy: Vec<u8> = luma
            .chunks(4)
            .flat_map(|r| [128, r[0], 128, r[1], 128, r[2], 128, r[3]])
            .collect();
        let yuyv: Vec<u8> = luma
            .chunks(4)
            .flat_map(|r| [r[0], 128, r[1], 128, r[2], 128, r[3], 128])
            .collect();
        for (encoding, data) in [
            ("yuv422", &uyvy),
            ("uyvy", &uyvy),
            ("yuv422_yuy2", &yuyv),
            ("yuyv", &yuyv),
        ] {
            let got = grey_of(&image(encoding, 4, 2, 8, data.clone())).expect(encoding);
            assert_eq!(got.pixels, luma, "{encoding}");
        }
        // Colour weighs its channels (BT.601): pure red, in both orders.
        let red = grey_of(&image("rgb8", 1, 1, 3, vec![255, 0, 0])).expect("red");
        let blue_first = grey_of(&image("bgr8", 1, 1, 3, vec![0, 0, 255])).expect("red");
        let rgba = grey_of(&image("rgba8", 1, 1, 4, vec![255, 0, 0, 0])).expect("red");
        let bgra = grey_of(&image("bgra8", 1, 1, 4, vec![0, 0, 255, 0])).expect("red");
        assert_eq!(red.pixels, blue_first.pixels);
        assert_eq!(red.pixels, rgba.pixels);
        assert_eq!(red.pixels, bgra.pixels);
        assert!((70..=80).contains(&red.pixels[0]), "{:?}", red.pixels);
    }

    #[test]
    fn bad_images_are_errors_that_say_why() {
        let cases = [
            (image("bayer_rggb8", 2, 2, 2, vec![0; 4]), "bayer_rggb8"),
            (image("rgb8", 4, 2, 8, vec![0; 32]), "bytes a row"),
            (image("rgb8", 4, 2, 12, vec![0; 20]), "needs 24"),
            (
                image("rgba8", 4, 2, 12, vec![0; 32]),
                "12 bytes a row is less than the 16 that 4 rgba8 pixels (4 bytes each) need",
            ),
            (
                image("bgra8", 4, 2, 16, vec![0; 20]),
                "20 bytes, a bgra8 image of this size and step needs 32",
            ),
            (image("mono8", 0, 2, 0, vec![]), "empty"),
            (image("rgba8", 0, 2, 0, vec![]), "empty"),
        ];
        for (img, needle) in cases {
            let e = grey_of(&img).expect_err(needle).to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        }
    }

    #[test]
    fn a_sample_becomes_a_frame_with_the_header_stamp_and_garbage_is_a_reason() {
        let img = image("mono8", 4, 2, 4, (0..8).collect());
        let payload = encode(&img).expect("encode");
        let (frame, stamped) = frame_of_sample(&payload, 3).expect("frame");
        assert!(stamped);
        assert_eq!((frame.seq, frame.width, frame.height), (3, 4, 2));
        assert_eq!(frame.stamp_us, 1_700_000_000_250_000);
        assert_eq!(frame.pixels, (0..8).collect::<Vec<u8>>());
        // No stamp: stamped now, and said so.
        let mut unstamped = img.clone();
        unstamped.header.stamp = Time::default();
        let (frame, stamped) = frame_of_sample(&encode(&unstamped).expect("e"), 4).expect("frame");
        assert!(!stamped && frame.stamp_us > 1_700_000_000_000_000);
        // Truncated, garbled, empty: reasons, never panics.
        for cut in [0, 3, 4, 10, payload.len() / 2, payload.len() - 1] {
            assert!(frame_of_sample(&payload[..cut], 5).is_err(), "cut at {cut}");
        }
        let mut garbled = payload.clone();
        garbled[40..44].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(frame_of_sample(&garbled, 6).is_err());
        // Larger than a frame may carry: refused.
        let wide = image("mono8", 2000, 1000, 2000, vec![0; 2_000_000]);
        let why = frame_of_sample(&encode(&wide).expect("e"), 7).expect_err("too large");
        assert!(why.contains("scale it down"), "{why}");
        // Larger than an image may be on the wire: refused before decoding.
        let why = frame_of_sample(&vec![0u8; IMAGE_MAX_PAYLOAD + 1], 8).expect_err("huge");
        assert!(why.contains("67108864"), "{why}");
    }

    #[test]
    fn a_camera_info_round_trips_and_gives_the_calibration_fields() {
        let info = CameraInfo {
            height: 720,
            width: 1280,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.05],
            k: [900.0, 0.0, 640.0, 0.0, 901.0, 360.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                905.0, 0.0, 641.0, 0.0, 0.0, 906.0, 359.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            ..CameraInfo::default()
        };
        let back: CameraInfo = decode(&encode(&info).expect("encode")).expect("decode");
        assert_eq!(back, info);
        let fields = fields_of(&info).expect("fields");
        let raw = Intrinsics::from_camera_info(&fields, Frames::Raw).expect("raw");
        let rect = Intrinsics::from_camera_info(&fields, Frames::Rectified).expect("rect");
        assert_eq!((raw.fx, raw.cy), (900.0, 360.0));
        assert_eq!((rect.fx, rect.cy), (905.0, 359.0));
        assert_eq!(rect.distortion, crate::camera::Distortion::None);
    }

    #[test]
    fn a_binned_cropped_camera_info_gives_the_sent_image_s_fields() {
        // 1280×720 calibrated; the driver sends the 640×400 region at
        // (100, 60), binned 2×2: a 320×200 image.
        let info = CameraInfo {
            height: 720,
            width: 1280,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.05],
            k: [900.0, 0.0, 640.0, 0.0, 902.0, 360.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                910.0, 0.0, 642.0, 0.0, 0.0, 912.0, 358.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 2,
            binning_y: 2,
            roi: RegionOfInterest {
                x_offset: 100,
                y_offset: 60,
                height: 400,
                width: 640,
                do_rectify: false,
            },
            ..CameraInfo::default()
        };
        let back: CameraInfo = decode(&encode(&info).expect("encode")).expect("decode");
        let fields = fields_of(&back).expect("fields");
        assert_eq!((fields.width, fields.height), (320, 200));
        let raw = Intrinsics::from_camera_info(&fields, Frames::Raw).expect("raw");
        assert_eq!(
            (raw.fx, raw.fy, raw.cx, raw.cy),
            (450.0, 451.0, 270.0, 150.0)
        );
        let rect = Intrinsics::from_camera_info(&fields, Frames::Rectified).expect("rect");
        assert_eq!(
            (rect.fx, rect.fy, rect.cx, rect.cy),
            (455.0, 456.0, 271.0, 149.0)
        );
        // What is written is the sent image's calibration.
        let written = Intrinsics::parse(&fields.to_ros_yaml("cam", Frames::Raw)).expect("written");
        assert_eq!(written, raw);
        // Binning 0 and an all-zero region: the message's own fields.
        let plain = CameraInfo {
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
            ..info.clone()
        };
        let f = fields_of(&plain).expect("plain");
        assert_eq!((f.width, f.height, f.k, f.p), (1280, 720, info.k, info.p));
        // A region outside the calibrated image is an error, not a guess.
        let outside = CameraInfo {
            roi: RegionOfInterest {
                x_offset: 1000,
                ..info.roi
            },
            ..info
        };
        let e = fields_of(&outside).expect_err("outside").to_string();
        assert!(e.contains("not inside the calibrated 1280×720"), "{e}");
    }

    #[test]
    fn node_names_are_valid_ros_names() {
        assert_eq!(node_name("cam-1"), "bgbg_camera_cam_1");
        assert_eq!(node_name("0.front cam/é"), "bgbg_camera_0_front_cam__");
        for camera in ["cam-1", "0.front cam/é", "", "9"] {
            let name = node_name(camera);
            let first = name.chars().next().expect("not empty");
            assert!(first.is_ascii_alphabetic(), "{name}");
            assert!(
                name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
                "{name}"
            );
        }
    }

    #[test]
    fn the_camera_info_topic_is_the_image_topic_s_sibling() {
        assert_eq!(
            camera_info_topic("/camera/color/image_raw"),
            "/camera/color/camera_info"
        );
        assert_eq!(camera_info_topic("image_rect/"), "camera_info");
        assert_eq!(camera_info_topic("/image"), "/camera_info");
    }
}
