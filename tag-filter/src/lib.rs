//! tag-filter: turns raw AprilTag detections (tag id, pose in the camera
//! frame, time stamp) into filtered component poses in the table frame.
//! Image-based detection is a later stage; the input here is detections.

pub mod filter;
pub mod fusion;
pub mod service;
