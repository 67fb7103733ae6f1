//! tag-filter: from camera images (or raw tag detections) to filtered
//! component poses in the table frame, for the planner's hands and
//! world-state.
//!
//! The process on the bus ([`service`]) is a thin loop around one
//! synchronous step ([`perception::Perception::step`]): frames, raw
//! detections and world-state's snapshots in, component poses and status
//! out. The step is built from these modules:
//!
//! - [`apriltag`]: the AprilTag C library, wrapped safely;
//! - [`camera`]: intrinsics, distortion, calibration files, pan/tilt
//!   extrinsics;
//! - [`pose`]: pose of one tag or a bundle of a component's tags (IPPE and
//!   orthogonal iteration, both planar solutions, the table prior);
//! - [`bundle`]: a component's pose from all its visible tags;
//! - [`track`]: detection only where known components' tags should be;
//! - [`rest`]: which parts rest (by world-state's snapshots) and the
//!   heights they can rest at, for the support prior;
//! - [`fusion`], [`filter`]: consistency, averaging and the α-β filter;
//! - [`perception`]: the step itself and its checked [`perception::Settings`].
//! - [`calibrate`]: cameras, a pan/tilt head and arm bases located from
//!   tags (the math of `bgbg calibrate`).
//!
//! Around it:
//!
//! - [`images`]: PNG, JPEG and PGM files to grey images;
//! - [`buffer`]: a camera driver's frame buffers (V4L2 pixel formats) to
//!   grey images;
//! - [`source`]: `tag-filter camera`, a camera process publishing frames
//!   (image files, or with feature `v4l2` a live V4L2/UVC camera, `v4l2`);
//! - [`render`]: a synthetic camera rendering tags, parts and hands;
//! - [`bench`](mod@bench): accuracy and cost on rendered scenes (`tag-filter bench`);
//! - [`detect`]: `tag-filter detect IMAGE...`;
//! - [`service`]: the `tag-filter` process on the bus.
//!
//! A tag rendered by the synthetic camera and found by the detector:
//!
//! ```
//! use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
//! use tag_filter::apriltag::{Detector, DetectorConfig, Family};
//! use tag_filter::camera::Intrinsics;
//! use tag_filter::render::{Quad, RenderOptions, Renderer};
//!
//! // A 320×240 camera; tag 7 (5 cm) half a metre in front of it, facing it
//! // (the tag's z out of its face, the camera's z forward).
//! let camera = Intrinsics::ideal(320, 240, 60.0);
//! let facing = Isometry3::from_parts(
//!     Translation3::new(0.02, -0.01, 0.5),
//!     UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
//! );
//! let tag = Quad::tag(facing, Family::Tag36h11.bitmap(7)?, 0.05);
//! let image = Renderer::new(&camera, 2).render(&[tag], &RenderOptions::default());
//!
//! let mut detector = Detector::new(
//!     &[Family::Tag36h11],
//!     DetectorConfig { quad_decimate: 1.0, ..DetectorConfig::default() },
//! )?;
//! let found = detector.detect(image.view())?;
//! assert_eq!(found.len(), 1);
//! assert_eq!(found[0].id, 7);
//! // Its centre where the camera projects the tag's.
//! let centre = camera
//!     .project(&nalgebra::Point3::from(facing.translation.vector))
//!     .expect("in front of the camera");
//! let [u, v] = found[0].center;
//! assert!((u - 0.5 - centre.x).hypot(v - 0.5 - centre.y) < 1.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod apriltag;
pub mod bench;
pub mod buffer;
pub mod bundle;
pub mod calibrate;
pub mod camera;
pub mod detect;
pub mod filter;
pub mod fusion;
pub mod images;
pub mod perception;
pub mod pose;
pub mod render;
pub mod rest;
pub mod ros_image;
pub mod service;
pub mod source;
pub mod track;
#[cfg(feature = "v4l2")]
pub mod v4l2;
