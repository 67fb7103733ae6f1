//! tag-filter: from camera images (or raw tag detections) to filtered
//! component poses in the table frame.
//!
//! - [`apriltag`]: the AprilTag C library, wrapped safely;
//! - [`images`]: PNG, JPEG and PGM files to grey images;
//! - [`buffer`]: a camera driver's frame buffers (V4L2 pixel formats) to
//!   grey images;
//! - `v4l2` (feature `v4l2`): a live V4L2 (UVC) camera;
//! - [`camera`]: intrinsics, distortion, calibration files, pan/tilt
//!   extrinsics;
//! - [`pose`]: pose of one tag or a bundle of a component's tags (IPPE and
//!   orthogonal iteration, both planar solutions, the table prior);
//! - [`bundle`]: a component's pose from all its visible tags;
//! - [`bench`]: accuracy and cost on rendered scenes (`tag-filter bench`);
//! - [`render`]: a synthetic camera rendering tags, parts and hands;
//! - [`rest`]: which parts rest (by world-state's snapshots) and the
//!   heights they can rest at, for the support prior;
//! - [`fusion`], [`filter`]: consistency, averaging and the α-β filter;
//! - [`detect`]: `tag-filter detect IMAGE...`;
//! - [`service`]: the `tag-filter` process on the bus.

pub mod apriltag;
pub mod bench;
pub mod buffer;
pub mod bundle;
pub mod camera;
pub mod detect;
pub mod filter;
pub mod fusion;
pub mod images;
pub mod pose;
pub mod render;
pub mod rest;
pub mod service;
pub mod source;
pub mod track;
#[cfg(feature = "v4l2")]
pub mod v4l2;
