//! The pinhole camera: intrinsics, lens distortion, calibration files, and
//! the extrinsics of a camera on a pan/tilt head.
//!
//! Pixel convention: OpenCV's and ROS's (the centre of pixel `(i, j)` is at
//! `(i, j)`); [`crate::apriltag::Detection::corners_cv`] converts the
//! detector's corners to it. Camera frame: the optical frame (x right, y
//! down, z forward along the optical axis).
//!
//! Distortion models (the names ROS's `camera_info` uses):
//! - `plumb_bob` (OpenCV's radial-tangential, 4, 5 or 8 coefficients
//!   `k1 k2 p1 p2 [k3 [k4 k5 k6]]`; 8 is ROS's `rational_polynomial`);
//! - `equidistant` (OpenCV's fisheye model, `k1 k2 k3 k4`; also what an
//!   OpenCV file with `fisheye_model: 1` holds).
//!
//! Raw and rectified frames ([`Frames`]), after the field comments of ROS's
//! `sensor_msgs/msg/CameraInfo.msg` (ros2/common_interfaces): `K` and `D`
//! describe the raw (distorted) image; `R` rotates the camera frame to the
//! ideal (rectified) one; `P`'s left 3×3 is the intrinsic matrix of the
//! rectified image. A camera whose frames are raw is undistorted with `K`
//! and `D`, then turned by `R`; a camera whose frames are already
//! rectified (image_proc's `image_rect`) is the pinhole of `P`, with no
//! distortion, and is never undistorted again. Either way a pixel's ray,
//! and so a tag's pose, is in the rectified optical frame, which for a
//! monocular camera (`R` the identity, as the message says they normally
//! have) is the optical frame of the image's `header.frame_id`. `P`'s
//! fourth column (a stereo pair's baseline) is not applied: poses are in
//! this camera's own frame.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Vector2, Vector3};

/// Errors reading or checking a camera model.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The file could not be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The cause (in the message, not a source: printed once).
        error: std::io::Error,
    },
    /// The file is not YAML, or lacks a field.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A value out of range (NaN, non-positive focal length, ...).
    #[error("bad intrinsics: {0}")]
    Invalid(String),
}

/// Lens distortion.
#[derive(Debug, Clone, PartialEq)]
pub enum Distortion {
    /// No distortion (rectified images).
    None,
    /// Radial-tangential: `k1 k2 p1 p2 k3 k4 k5 k6` (missing ones are 0).
    PlumbBob([f64; 8]),
    /// Equidistant (fisheye): `k1 k2 k3 k4`.
    Equidistant([f64; 4]),
}

/// What the frames a camera delivers are: raw from the sensor, or already
/// rectified (see the module's doc). A calibration file says it with a
/// `frames: raw | rectified` line (bgbg's; ROS and OpenCV ignore it),
/// `tag-filter camera --frames` for a ROS topic; raw when unsaid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Frames {
    /// Raw frames: undistorted with `K` and `D`, then turned by `R`.
    #[default]
    Raw,
    /// Rectified frames (image_proc's `image_rect`): the pinhole of `P`.
    Rectified,
}

impl Frames {
    /// The word a calibration file writes.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Raw => "raw",
            Self::Rectified => "rectified",
        }
    }
}

/// The calibration fields of a ROS `sensor_msgs/msg/CameraInfo` (and of the
/// ROS calibration YAML that stores one): one path from a message or a
/// file to [`Intrinsics`] ([`Intrinsics::from_camera_info`]). A message's
/// fields are of the full calibrated resolution; [`Self::of_readout`]
/// turns them into the fields of the image a binned or cropped camera
/// actually sends.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfoFields {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant` (or empty).
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// The raw image's intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major (zero or identity: none).
    pub r: [f64; 9],
    /// The rectified image's projection matrix, 3×4 row-major (zero: none).
    pub p: [f64; 12],
}

/// How a camera reads its sensor out: a `CameraInfo`'s `binning_x`,
/// `binning_y` and `roi` (ros2/common_interfaces,
/// `sensor_msgs/msg/CameraInfo.msg`). Binning 0 is the same as 1 (none);
/// an all-zero region is the full image; the region is in pixels of the
/// full calibrated resolution.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Readout {
    /// Horizontal binning: full-resolution columns summed into one.
    pub binning_x: u32,
    /// Vertical binning: full-resolution rows summed into one.
    pub binning_y: u32,
    /// The region's leftmost column, full-resolution pixels.
    pub x_offset: u32,
    /// The region's topmost row, full-resolution pixels.
    pub y_offset: u32,
    /// The region's columns, full-resolution pixels.
    pub width: u32,
    /// The region's rows, full-resolution pixels.
    pub height: u32,
}

/// The 3×3 identity, row-major.
const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// A number as a YAML float that every YAML reader takes for a float:
/// Rust's `Display` of `f64` (exact, shortest round-trip digits, never an
/// exponent, which PyYAML reads as a string unless it has a dot) with a
/// `.0` where it has no dot; YAML's `.nan`, `.inf`, `-.inf` for the rest.
fn yaml_float(v: f64) -> String {
    if v.is_nan() {
        ".nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { ".inf" } else { "-.inf" }.into()
    } else {
        let text = v.to_string();
        if text.contains('.') {
            text
        } else {
            text + ".0"
        }
    }
}

impl CameraInfoFields {
    /// The fields of the image a camera reading its sensor out by
    /// `readout` sends, after image_geometry's `PinholeCameraModel`
    /// (ros-perception/vision_opencv, `pinhole_camera_model.cpp`,
    /// `fromCameraInfo`): the size is the region's divided by the binning
    /// (rounded down); the principal points of `K` and `P` move by the
    /// region's offset, then `K` and `P`'s first row is divided by
    /// `binning_x` and their second by `binning_y` (`fx`, `cx`, `P`'s `Tx`;
    /// `fy`, `cy`, `Ty`; the skew too, which image_geometry leaves). `D`
    /// and `R` do not depend on pixels. An all-zero `K` or `P` (no
    /// calibration, no projection) stays zero.
    ///
    /// # Errors
    /// A region outside the calibrated image, or one the binning leaves
    /// without pixels.
    pub fn of_readout(&self, readout: &Readout) -> Result<Self, CameraError> {
        let bx = readout.binning_x.max(1);
        let by = readout.binning_y.max(1);
        let (x, y, w, h) = match *readout {
            Readout {
                x_offset: 0,
                y_offset: 0,
                width: 0,
                height: 0,
                ..
            } => (0, 0, self.width, self.height),
            r => (r.x_offset, r.y_offset, r.width, r.height),
        };
        let inside = |offset: u32, len: u32, full: u32| {
            len > 0 && offset.checked_add(len).is_some_and(|end| end <= full)
        };
        if !inside(x, w, self.width) || !inside(y, h, self.height) {
            return Err(CameraError::Invalid(format!(
                "region of interest {w}×{h} at ({x}, {y}) is not inside the calibrated {}×{} image",
                self.width, self.height
            )));
        }
        let (width, height) = (w / bx, h / by);
        if width == 0 || height == 0 {
            return Err(CameraError::Invalid(format!(
                "binning {bx}×{by} of a {w}×{h} region leaves no pixels"
            )));
        }
        let (sx, sy) = (1.0 / f64::from(bx), 1.0 / f64::from(by));
        let (dx, dy) = (f64::from(x), f64::from(y));
        let zero = |m: &[f64]| m.iter().all(|v| *v == 0.0);
        let mut k = self.k;
        if !zero(&k) {
            k[2] -= dx;
            k[5] -= dy;
            for v in &mut k[0..3] {
                *v *= sx;
            }
            for v in &mut k[3..6] {
                *v *= sy;
            }
        }
        let mut p = self.p;
        if !zero(&p) {
            p[2] -= dx;
            p[6] -= dy;
            for v in &mut p[0..4] {
                *v *= sx;
            }
            for v in &mut p[4..8] {
                *v *= sy;
            }
        }
        Ok(Self {
            width,
            height,
            k,
            p,
            ..self.clone()
        })
    }

    /// The ROS calibration YAML of these fields, laid out line for line as
    /// ROS's camera calibrator writes `ost.yaml` (ros-perception/
    /// image_pipeline, `camera_calibration/src/camera_calibration/
    /// calibrator.py`, `lryaml`), with every number written exactly
    /// (shortest round-trip digits, never in exponent form: PyYAML reads
    /// `1e-05` as a string) instead of rounded, then bgbg's `frames` line.
    #[must_use]
    pub fn to_ros_yaml(&self, camera_name: &str, frames: Frames) -> String {
        let mat = |m: &[f64], cols: usize| {
            let rows: Vec<String> = m
                .chunks(cols)
                .map(|r| {
                    r.iter()
                        .map(|v| yaml_float(*v))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .collect();
            format!("[{}]", rows.join(",\n         "))
        };
        let d: Vec<String> = self.d.iter().map(|v| yaml_float(*v)).collect();
        let model = if self.distortion_model.is_empty() {
            "plumb_bob"
        } else {
            &self.distortion_model
        };
        let name = if camera_name.is_empty() {
            "camera"
        } else {
            camera_name
        };
        [
            format!("image_width: {}", self.width),
            format!("image_height: {}", self.height),
            format!("camera_name: {name}"),
            "camera_matrix:".into(),
            "  rows: 3".into(),
            "  cols: 3".into(),
            format!("  data: {}", mat(&self.k, 3)),
            format!("distortion_model: {model}"),
            "distortion_coefficients:".into(),
            "  rows: 1".into(),
            format!("  cols: {}", self.d.len()),
            format!("  data: [{}]", d.join(", ")),
            "rectification_matrix:".into(),
            "  rows: 3".into(),
            "  cols: 3".into(),
            format!("  data: {}", mat(&self.r, 3)),
            "projection_matrix:".into(),
            "  rows: 3".into(),
            "  cols: 4".into(),
            format!("  data: {}", mat(&self.p, 4)),
            format!("frames: {}", frames.as_str()),
            String::new(),
        ]
        .join("\n")
    }

    /// How these fields disagree with `expected` (a scenario camera's
    /// intrinsics, frames as `expected.frames` says): another image size,
    /// focal lengths more than 0.5 % off, the principal point more than 2
    /// pixels off, or fields that are no calibration at all. `None` when
    /// they agree.
    #[must_use]
    pub fn mismatch(&self, expected: &Intrinsics) -> Option<String> {
        let got = match Intrinsics::from_camera_info(self, expected.frames) {
            Ok(got) => got,
            Err(e) => return Some(format!("camera_info is not a calibration: {e}")),
        };
        let mut why = Vec::new();
        if (got.width, got.height) != (expected.width, expected.height) {
            why.push(format!(
                "size {}×{}, not {}×{}",
                got.width, got.height, expected.width, expected.height
            ));
        }
        for (name, a, b) in [("fx", got.fx, expected.fx), ("fy", got.fy, expected.fy)] {
            if (a - b).abs() > 0.005 * b.abs() {
                why.push(format!("{name} {a}, not {b}"));
            }
        }
        for (name, a, b) in [("cx", got.cx, expected.cx), ("cy", got.cy, expected.cy)] {
            if (a - b).abs() > 2.0 {
                why.push(format!("{name} {a}, not {b}"));
            }
        }
        (!why.is_empty()).then(|| why.join("; "))
    }
}

/// Pinhole intrinsics with distortion.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Skew (`K[0][1]`), usually 0.
    pub skew: f64,
    /// Lens distortion.
    pub distortion: Distortion,
    /// ROS's rectification `R`: the rotation from the raw camera frame to
    /// the rectified one a pixel's ray is given in; `None` for the identity.
    /// Only with raw frames.
    pub rectification: Option<Rotation3<f64>>,
    /// Whether the camera's frames are raw or already rectified (then
    /// `fx`..`skew` are `P`'s and there is no distortion).
    pub frames: Frames,
}

impl Intrinsics {
    /// An undistorted pinhole camera with a horizontal field of view of
    /// `hfov_deg`, square pixels and the principal point at the centre.
    #[must_use]
    pub fn ideal(width: u32, height: u32, hfov_deg: f64) -> Self {
        let fx = f64::from(width) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Self {
            width,
            height,
            fx,
            fy: fx,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            skew: 0.0,
            distortion: Distortion::None,
            rectification: None,
            frames: Frames::Raw,
        }
    }

    /// The intrinsics of the frames a camera with these `CameraInfo`
    /// fields delivers: raw frames by `K`, `D` and `R`, rectified ones by
    /// `P` alone (see the module's doc). A missing (all-zero) `R` is the
    /// identity; a missing `P` is `K` (a monocular camera's).
    ///
    /// # Errors
    /// A zero `K` (an uncalibrated camera), an unknown distortion model or
    /// the wrong number of coefficients, an `R` that is not a rotation, or
    /// bad values.
    pub fn from_camera_info(info: &CameraInfoFields, frames: Frames) -> Result<Self, CameraError> {
        let bad = |why: String| CameraError::Invalid(why);
        let zero = |m: &[f64]| m.iter().all(|v| *v == 0.0);
        if zero(&info.k) {
            return Err(bad(
                "the camera matrix K is zero: the camera is not calibrated".into(),
            ));
        }
        let intrinsics = match frames {
            Frames::Rectified => {
                let p = if zero(&info.p) {
                    let k = &info.k;
                    [
                        k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0,
                    ]
                } else {
                    info.p
                };
                if p[8..11] != [0.0, 0.0, 1.0] || p[4] != 0.0 {
                    return Err(bad(format!(
                        "projection matrix {p:?}: not a pinhole's (its rows must end [.., 0, fy, cy, ..] and [0, 0, 1, 0])"
                    )));
                }
                Self {
                    width: info.width,
                    height: info.height,
                    fx: p[0],
                    fy: p[5],
                    cx: p[2],
                    cy: p[6],
                    skew: p[1],
                    distortion: Distortion::None,
                    rectification: None,
                    frames,
                }
            }
            Frames::Raw => {
                let k = &info.k;
                if k[3] != 0.0 || k[6..9] != [0.0, 0.0, 1.0] {
                    return Err(bad(format!(
                        "camera matrix {k:?}: not a pinhole's (its rows must be [0, fy, cy] and [0, 0, 1])"
                    )));
                }
                Self {
                    width: info.width,
                    height: info.height,
                    fx: k[0],
                    fy: k[4],
                    cx: k[2],
                    cy: k[5],
                    skew: k[1],
                    distortion: distortion_of(&info.distortion_model, &info.d).map_err(bad)?,
                    rectification: rotation_of(&info.r).map_err(bad)?,
                    frames,
                }
            }
        };
        intrinsics.validate()?;
        Ok(intrinsics)
    }

    /// Check the values.
    ///
    /// # Errors
    /// Non-finite values, non-positive focal lengths or size.
    pub fn validate(&self) -> Result<(), CameraError> {
        let coeffs: Vec<f64> = match &self.distortion {
            Distortion::None => Vec::new(),
            Distortion::PlumbBob(k) => k.to_vec(),
            Distortion::Equidistant(k) => k.to_vec(),
        };
        let all = [self.fx, self.fy, self.cx, self.cy, self.skew];
        if all.iter().chain(&coeffs).any(|v| !v.is_finite()) {
            return Err(CameraError::Invalid(format!(
                "non-finite value in fx {} fy {} cx {} cy {} skew {} distortion {coeffs:?}",
                self.fx, self.fy, self.cx, self.cy, self.skew
            )));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::Invalid(format!(
                "focal lengths must be positive (fx {}, fy {})",
                self.fx, self.fy
            )));
        }
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::Invalid(format!(
                "image size {}×{}",
                self.width, self.height
            )));
        }
        if self.frames == Frames::Rectified
            && (self.distortion != Distortion::None || self.rectification.is_some())
        {
            return Err(CameraError::Invalid(
                "rectified frames have no distortion or rectification left to remove \
                 (they are not undistorted twice)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Distort normalised, undistorted coordinates `(x, y) = (X/Z, Y/Z)`.
    #[must_use]
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        match &self.distortion {
            Distortion::None => p,
            Distortion::PlumbBob([k1, k2, p1, p2, k3, k4, k5, k6]) => {
                let (x, y) = (p.x, p.y);
                let r2 = x * x + y * y;
                let radial = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))
                    / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)));
                Vector2::new(
                    x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                    y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
                )
            }
            Distortion::Equidistant([k1, k2, k3, k4]) => {
                let r = p.norm();
                if r < 1e-15 {
                    return p;
                }
                let th = r.atan();
                let t2 = th * th;
                let thd = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                p * (thd / r)
            }
        }
    }

    /// Project a point of the (rectified) camera frame to pixels of the
    /// camera's frames (`None` behind the camera): turned back by `R`,
    /// distorted, through `K` for raw frames; through `P` for rectified
    /// ones.
    #[must_use]
    pub fn project(&self, p: &Point3<f64>) -> Option<Vector2<f64>> {
        let p = match &self.rectification {
            Some(r) => r.inverse_transform_point(p),
            None => *p,
        };
        if p.z <= 1e-9 {
            return None;
        }
        let d = self.distort(Vector2::new(p.x / p.z, p.y / p.z));
        Some(self.to_pixel(d))
    }

    /// Normalised (distorted) coordinates to pixels.
    #[must_use]
    pub fn to_pixel(&self, d: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.fx * d.x + self.skew * d.y + self.cx,
            self.fy * d.y + self.cy,
        )
    }

    /// Pixels to normalised undistorted coordinates of the (rectified)
    /// camera frame: the inverse of [`Self::project`] up to depth (`None`
    /// for a ray that `R` turns behind the camera). Distortion is removed
    /// by Gauss-Newton
    /// on the distortion model (at most 30 steps, to 1e-12), which also
    /// holds where OpenCV's fixed-point iteration diverges at strong barrel
    /// distortion. `None` where it does not converge (outside the lens
    /// model's valid field).
    #[must_use]
    pub fn undistort(&self, pixel: Vector2<f64>) -> Option<Vector2<f64>> {
        let n = self.undistort_raw(pixel)?;
        let Some(r) = &self.rectification else {
            return Some(n);
        };
        let ray = r * Vector3::new(n.x, n.y, 1.0);
        (ray.z > 1e-9).then(|| Vector2::new(ray.x / ray.z, ray.y / ray.z))
    }

    /// Pixels to normalised undistorted coordinates of the raw camera
    /// frame (before `R`).
    fn undistort_raw(&self, pixel: Vector2<f64>) -> Option<Vector2<f64>> {
        let y = (pixel.y - self.cy) / self.fy;
        let x = (pixel.x - self.cx - self.skew * y) / self.fx;
        let target = Vector2::new(x, y);
        if matches!(self.distortion, Distortion::None) {
            return Some(target);
        }
        let mut p = target;
        let h = 1e-7;
        for _ in 0..30 {
            let r = self.distort(p) - target;
            if r.norm() < 1e-12 {
                return Some(p);
            }
            let jx = (self.distort(p + Vector2::new(h, 0.0)) - self.distort(p)) / h;
            let jy = (self.distort(p + Vector2::new(0.0, h)) - self.distort(p)) / h;
            let j = nalgebra::Matrix2::from_columns(&[jx, jy]);
            let step = j.try_inverse()? * r;
            p -= step;
            if !p.iter().all(|v| v.is_finite()) {
                return None;
            }
        }
        ((self.distort(p) - target).norm() < 1e-9).then_some(p)
    }

    /// Read a calibration file: ROS `camera_info` YAML (the
    /// `camera_calibration` format, `ost.yaml`, or a `camera_info` message
    /// as `ros2 topic echo` prints it: `K`, `D`, `R` and `P` honoured, see
    /// [`Self::from_camera_info`]) or OpenCV FileStorage YAML (`%YAML:1.0`,
    /// `!!opencv-matrix`; keys `camera_matrix`/`K`/`cameraMatrix` and
    /// `distortion_coefficients`/`D`/`dist_coeffs`/`distCoeffs`; a fisheye
    /// calibration by `distortion_model: equidistant` or `fisheye_model:
    /// 1`). A `frames: rectified` line says the camera's frames are
    /// already rectified ([`Frames`]).
    ///
    /// # Errors
    /// Unreadable file, not YAML, missing fields, bad values.
    pub fn load(path: &Path) -> Result<Self, CameraError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| CameraError::Io {
            path: name.clone(),
            error,
        })?;
        Self::parse(&text).map_err(|reason| match reason {
            CameraError::Format { reason, .. } => CameraError::Format { path: name, reason },
            CameraError::Invalid(reason) => CameraError::Format {
                path: name,
                reason: format!("bad intrinsics: {reason}"),
            },
            other => other,
        })
    }

    /// The intrinsics of a scenario's camera: its calibration file
    /// (`intrinsics`, [`Self::load`]) if it names one, else the ideal
    /// pinhole of its size and field of view. One definition for tag-filter
    /// solving the frames and the synthetic camera rendering them.
    ///
    /// # Errors
    /// The file's errors, and a file whose image size is not the camera's
    /// `width` × `height` (the frames tag-filter accepts).
    pub fn of_camera(camera: &world_state::CameraSpec) -> Result<Self, CameraError> {
        let Some(path) = &camera.intrinsics else {
            return Ok(Self::ideal(camera.width, camera.height, camera.hfov_deg));
        };
        let intrinsics = Self::load(path)?;
        if (intrinsics.width, intrinsics.height) != (camera.width, camera.height) {
            return Err(CameraError::Format {
                path: path.display().to_string(),
                reason: format!(
                    "calibrated for {}×{} images, but camera `{}` is {}×{} in the scenario \
                     (set its width and height)",
                    intrinsics.width, intrinsics.height, camera.name, camera.width, camera.height
                ),
            });
        }
        Ok(intrinsics)
    }

    /// Parse a calibration file's text (see [`Self::load`]).
    ///
    /// # Errors
    /// Not YAML, missing fields, bad values.
    pub fn parse(text: &str) -> Result<Self, CameraError> {
        let fail = |reason: String| CameraError::Format {
            path: String::new(),
            reason,
        };
        // OpenCV writes a YAML 1.0 directive YAML 1.2 parsers refuse.
        let body: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with("%YAML"))
            .collect::<Vec<_>>()
            .join("\n");
        let value: serde_yaml::Value =
            serde_yaml::from_str(&body).map_err(|e| fail(format!("not YAML: {e}")))?;
        let map = untag(&value)
            .as_mapping()
            .ok_or_else(|| fail("not a YAML mapping".into()))?;
        let get = |keys: &[&str]| {
            keys.iter()
                .find_map(|k| map.get(serde_yaml::Value::from(*k)))
                .map(untag)
        };
        let size = |keys: &[&str]| -> Result<u32, CameraError> {
            let v = get(keys).ok_or_else(|| fail(format!("no `{}`", keys[0])))?;
            v.as_u64()
                .and_then(|n| u32::try_from(n).ok())
                .ok_or_else(|| fail(format!("`{}` is not a size: {v:?}", keys[0])))
        };
        let width = size(&["image_width", "width"])?;
        let height = size(&["image_height", "height"])?;
        let k = get(&["camera_matrix", "k", "K", "cameraMatrix"])
            .ok_or_else(|| fail("no `camera_matrix` (or `k`, `K`, `cameraMatrix`)".into()))
            .and_then(|v| numbers(v).map_err(|e| fail(format!("camera matrix: {e}"))))?;
        let k: [f64; 9] = k
            .as_slice()
            .try_into()
            .map_err(|_| fail(format!("camera matrix has {} values, not 9", k.len())))?;
        let d = match get(&[
            "distortion_coefficients",
            "d",
            "D",
            "dist_coeffs",
            "distCoeffs",
            "distortion",
        ]) {
            Some(v) => numbers(v).map_err(|e| fail(format!("distortion: {e}")))?,
            None => Vec::new(),
        };
        let matrix = |keys: &[&str], what: &str| -> Result<Vec<f64>, CameraError> {
            match get(keys) {
                Some(v) => numbers(v).map_err(|e| fail(format!("{what}: {e}"))),
                None => Ok(Vec::new()),
            }
        };
        let r = matrix(&["rectification_matrix", "r", "R"], "rectification matrix")?;
        let r: [f64; 9] = match r.len() {
            0 => IDENTITY,
            _ => r.as_slice().try_into().map_err(|_| {
                fail(format!(
                    "rectification matrix has {} values, not 9",
                    r.len()
                ))
            })?,
        };
        let p = matrix(&["projection_matrix", "p", "P"], "projection matrix")?;
        let p: [f64; 12] = match p.len() {
            0 => [0.0; 12],
            _ => p
                .as_slice()
                .try_into()
                .map_err(|_| fail(format!("projection matrix has {} values, not 12", p.len())))?,
        };
        // OpenCV's calibration sample (`camera_calibration.cpp`) marks a
        // fisheye calibration `fisheye_model: 1`, and names no model.
        let fisheye = get(&["fisheye_model"])
            .is_some_and(|v| v.as_bool() == Some(true) || v.as_u64() == Some(1));
        let model = get(&["distortion_model", "camera_model"])
            .map(|v| {
                v.as_str()
                    .map(str::to_owned)
                    .ok_or_else(|| fail(format!("`distortion_model` is not a name: {v:?}")))
            })
            .transpose()?
            .unwrap_or_else(|| if fisheye { "equidistant" } else { "" }.to_owned());
        let frames = match get(&["frames"]).map(|v| v.as_str()) {
            None | Some(Some("raw")) => Frames::Raw,
            Some(Some("rectified")) => Frames::Rectified,
            Some(other) => {
                return Err(fail(format!(
                    "`frames` is `raw` or `rectified`, not {other:?}"
                )))
            }
        };
        let info = CameraInfoFields {
            width,
            height,
            distortion_model: model,
            d,
            k,
            r,
            p,
        };
        Self::from_camera_info(&info, frames)
    }
}

/// The distortion of a ROS model name (or OpenCV's `fisheye`, Kalibr's
/// `radtan`) and its coefficients; all zero or none is no distortion.
fn distortion_of(model: &str, d: &[f64]) -> Result<Distortion, String> {
    if d.iter().all(|c| *c == 0.0) {
        return Ok(Distortion::None);
    }
    match model {
        "plumb_bob" | "rational_polynomial" | "radtan" | "" => {
            if !matches!(d.len(), 4 | 5 | 8) {
                return Err(format!(
                    "{} needs 4, 5 or 8 coefficients, not {}",
                    if model.is_empty() { "plumb_bob" } else { model },
                    d.len()
                ));
            }
            let mut c = [0.0; 8];
            c[..d.len()].copy_from_slice(d);
            Ok(Distortion::PlumbBob(c))
        }
        "equidistant" | "fisheye" => {
            let c: [f64; 4] = d
                .try_into()
                .map_err(|_| format!("{model} needs 4 coefficients, not {}", d.len()))?;
            Ok(Distortion::Equidistant(c))
        }
        other => Err(format!("unsupported distortion model `{other}`")),
    }
}

/// ROS's `R` as a rotation: `None` for the identity or an all-zero matrix
/// (an unset field); within 1e-6 of orthonormal with determinant +1
/// (calibration files round it to 8 digits), else an error.
fn rotation_of(r: &[f64; 9]) -> Result<Option<Rotation3<f64>>, String> {
    if r.iter().all(|v| *v == 0.0) {
        return Ok(None);
    }
    if r.iter().any(|v| !v.is_finite()) {
        return Err(format!("non-finite rectification matrix {r:?}"));
    }
    let m = Matrix3::from_row_slice(r);
    if (m.transpose() * m - Matrix3::identity()).amax() > 1e-6 || m.determinant() < 0.0 {
        return Err(format!("rectification matrix {r:?} is not a rotation"));
    }
    if (m - Matrix3::identity()).amax() < 1e-9 {
        return Ok(None);
    }
    // Re-orthonormalised, so round trips are exact to machine precision.
    Ok(Some(Rotation3::from_matrix(&m)))
}

/// A value without its YAML tag (`!!opencv-matrix`).
fn untag(v: &serde_yaml::Value) -> &serde_yaml::Value {
    match v {
        serde_yaml::Value::Tagged(t) => untag(&t.value),
        other => other,
    }
}

/// The numbers of a matrix: a sequence, or a mapping with `data`.
fn numbers(v: &serde_yaml::Value) -> Result<Vec<f64>, String> {
    let v = untag(v);
    let seq = match v {
        serde_yaml::Value::Sequence(s) => s,
        serde_yaml::Value::Mapping(m) => m
            .get(serde_yaml::Value::from("data"))
            .map(untag)
            .and_then(serde_yaml::Value::as_sequence)
            .ok_or("a matrix mapping without a `data` sequence")?,
        other => return Err(format!("not a matrix: {other:?}")),
    };
    seq.iter()
        .map(|x| x.as_f64().ok_or_else(|| format!("not a number: {x:?}")))
        .collect()
}

/// Where a camera is: fixed, or on a pan/tilt head.
///
/// A head is the chain `table → head base → pan (about the base's z) →
/// tilt (about the panned y) → camera`; the head reports its current pan
/// and tilt angles, and the camera pose follows.
#[derive(Debug, Clone, PartialEq)]
pub enum Extrinsics {
    /// The camera's optical frame in the table frame.
    Fixed(Isometry3<f64>),
    /// A pan/tilt head.
    PanTilt {
        /// The head's base in the table frame.
        base: Isometry3<f64>,
        /// The camera's optical frame in the tilt link's frame.
        camera_in_tilt: Isometry3<f64>,
    },
}

impl Extrinsics {
    /// The camera's optical frame in the table frame at head angles
    /// `(pan, tilt)`, rad (ignored for a fixed camera).
    #[must_use]
    pub fn camera_in_table(&self, pan: f64, tilt: f64) -> Isometry3<f64> {
        match self {
            Extrinsics::Fixed(p) => *p,
            Extrinsics::PanTilt {
                base,
                camera_in_tilt,
            } => world_state::PanTiltHead {
                base: *base,
                camera_in_tilt: *camera_in_tilt,
                pan,
                tilt,
                sweep: None,
            }
            .camera_in_table(pan, tilt),
        }
    }
}

/// Whether a camera with `intrinsics` at `camera_in_table` sees the table
/// point `p`: in front of it and projecting inside its image, `margin`
/// pixels in from the border.
#[must_use]
pub fn sees(
    intrinsics: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    p: &Point3<f64>,
    margin: f64,
) -> bool {
    intrinsics
        .project(&(camera_in_table.inverse() * p))
        .is_some_and(|uv| {
            uv.x >= margin
                && uv.y >= margin
                && uv.x <= f64::from(intrinsics.width) - 1.0 - margin
                && uv.y <= f64::from(intrinsics.height) - 1.0 - margin
        })
}

/// How far inside a frame's edge a tag's printed corners must project for
/// the camera to see the tag, pixels (the detector needs a little beyond
/// the white border).
pub const VIEW_MARGIN_PX: f64 = 2.0;

/// Whether a camera sees a whole tag of the cell's family, tag36h11: the
/// four corners of its print (the black square of edge `size` and its
/// white border, 10/8 of it) at `tag_in_table` project inside the image by
/// [`VIEW_MARGIN_PX`]. [`sees_tag_of`] for another family.
#[must_use]
pub fn sees_tag(
    intrinsics: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    tag_in_table: &Isometry3<f64>,
    size: f64,
) -> bool {
    sees_tag_of(
        crate::apriltag::Family::Tag36h11,
        intrinsics,
        camera_in_table,
        tag_in_table,
        size,
    )
}

/// [`sees_tag`] for a tag of `family`, whose print is
/// [`crate::apriltag::Family::print_per_square`] times its black square
/// (tagStandard41h12: 9/5, its data ring outside the square included).
#[must_use]
pub fn sees_tag_of(
    family: crate::apriltag::Family,
    intrinsics: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    tag_in_table: &Isometry3<f64>,
    size: f64,
) -> bool {
    crate::pose::tag_corners(size * family.print_per_square())
        .iter()
        .all(|corner| {
            sees(
                intrinsics,
                camera_in_table,
                &(tag_in_table * corner),
                VIEW_MARGIN_PX,
            )
        })
}

/// The components none of whose tags any of the scenario's cameras sees
/// (at the cameras' configured poses) with the components at `poses` (by
/// id): a cell perceiving from pixels never sees them there. A component
/// without tags is never seen.
///
/// # Errors
/// A camera whose intrinsics cannot be had ([`Intrinsics::of_camera`]).
pub fn unseen_components(
    scenario: &world_state::Scenario,
    poses: &[Isometry3<f64>],
) -> Result<Vec<usize>, CameraError> {
    let cameras = scenario
        .perception
        .cameras
        .iter()
        .map(|c| Ok((Intrinsics::of_camera(c)?, c.pose)))
        .collect::<Result<Vec<_>, CameraError>>()?;
    Ok((0..scenario.components.len())
        .filter(|&i| {
            let Some(pose) = poses.get(i) else {
                return true;
            };
            !scenario
                .perception
                .tags
                .iter()
                .filter(|t| usize::from(t.component.0) == i)
                .any(|t| {
                    let at = pose * t.offset;
                    cameras.iter().any(|(k, c)| sees_tag(k, c, &at, t.size))
                })
        })
        .collect())
}

/// Where a scenario camera looked when it took a frame: a fixed camera's
/// pose, or for a camera on a head the head at the frame's own angles
/// (`pan_tilt`, rad, as `bgbg.Frame` carries them).
///
/// # Errors
/// A camera on a head whose frame has no angles: its pose is unknown, and
/// solving with the configured angles would put every part wrong by
/// wherever the head had turned.
pub fn frame_camera_pose(
    camera: &world_state::CameraSpec,
    pan_tilt: Option<[f64; 2]>,
) -> Result<Isometry3<f64>, CameraError> {
    match (&camera.head, pan_tilt) {
        (None, _) => Ok(camera.pose),
        (Some(head), Some([pan, tilt])) => Ok(head.camera_in_table(pan, tilt)),
        (Some(_), None) => Err(CameraError::Invalid(format!(
            "camera {} is on a pan/tilt head, but its frame has no head angles",
            camera.name
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_sees_what_projects_into_its_image_and_the_launcher_names_the_parts_it_does_not() {
        let k = Intrinsics::ideal(1280, 720, 70.0);
        let down = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 1.5),
            nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        assert!(sees(&k, &down, &Point3::new(0.0, 0.0, 0.0), 10.0));
        // 70° across 1280 pixels at 1.5 m: ±1.05 m in x, ±0.59 m in y.
        assert!(sees(&k, &down, &Point3::new(1.0, 0.0, 0.0), 10.0));
        assert!(!sees(&k, &down, &Point3::new(1.1, 0.0, 0.0), 10.0));
        assert!(!sees(&k, &down, &Point3::new(0.0, 0.62, 0.0), 10.0));
        assert!(
            !sees(&k, &down, &Point3::new(0.0, 0.0, 2.0), 10.0),
            "behind it"
        );
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/two-arrows.toml");
        let s = world_state::Scenario::load(std::path::Path::new(path)).expect("scenario");
        let mut poses: Vec<Isometry3<f64>> = s.components.iter().map(|c| c.goal).collect();
        assert_eq!(
            unseen_components(&s, &poses).expect("cameras"),
            Vec::<usize>::new()
        );
        poses[2] = Isometry3::translation(3.0, 0.0, 0.021);
        assert_eq!(unseen_components(&s, &poses).expect("cameras"), vec![2]);
        // A tag whose centre is in the image but whose print crosses the
        // edge is not seen: at 1.5 m a 33.6 mm tag's print is 26 pixels.
        let edge_x = 1.05 * (1.0 - 8.0 / 640.0);
        let tag = |x: f64| Isometry3::translation(x, 0.0, 0.0);
        assert!(sees(&k, &down, &Point3::new(edge_x, 0.0, 0.0), 2.0));
        assert!(!sees_tag(&k, &down, &tag(edge_x), 0.0336));
        assert!(sees_tag(&k, &down, &tag(edge_x - 0.03), 0.0336));
        assert_eq!(
            unseen_components(&s, &poses[..1]).expect("cameras"),
            vec![1, 2, 3]
        );
    }
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// A scenario camera `top`, 640×480, 70°, fixed at `pose`, ideal.
    fn fixed_camera(pose: Isometry3<f64>) -> world_state::CameraSpec {
        world_state::CameraSpec {
            name: "top".into(),
            pose,
            width: 640,
            height: 480,
            hfov_deg: 70.0,
            intrinsics: None,
            head: None,
        }
    }

    #[test]
    fn a_frame_from_a_head_is_posed_by_its_own_angles_a_fixed_camera_ignores_them() {
        let head = world_state::PanTiltHead {
            base: Isometry3::translation(0.0, 0.2, 1.4),
            camera_in_tilt: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.05),
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            ),
            pan: 0.3,
            tilt: -0.1,
            sweep: None,
        };
        let mut camera = fixed_camera(head.camera_in_table(head.pan, head.tilt));
        assert_eq!(
            frame_camera_pose(&camera, Some([1.0, 0.5])).expect("fixed"),
            camera.pose
        );
        camera.head = Some(head);
        assert_eq!(
            frame_camera_pose(&camera, Some([0.5, 0.2])).expect("head"),
            head.camera_in_table(0.5, 0.2)
        );
        assert_ne!(
            frame_camera_pose(&camera, Some([0.5, 0.2])).expect("head"),
            camera.pose
        );
        let e = frame_camera_pose(&camera, None)
            .expect_err("no angles")
            .to_string();
        assert!(e.contains("head angles"), "{e}");
    }

    #[test]
    fn a_scenario_camera_takes_its_calibration_file_or_the_ideal_pinhole() {
        let dir = tempfile::tempdir().expect("dir");
        let file = dir.path().join("top.yaml");
        std::fs::write(&file, ROS).expect("write");
        let mut camera = fixed_camera(Isometry3::identity());
        assert_eq!(
            Intrinsics::of_camera(&camera).expect("ideal"),
            Intrinsics::ideal(640, 480, 70.0)
        );
        camera.intrinsics = Some(file.clone());
        let calibrated = Intrinsics::of_camera(&camera).expect("calibrated");
        assert_eq!(calibrated, Intrinsics::load(&file).expect("load"));
        assert!((calibrated.fx - 615.1).abs() < 1e-12);
        // A calibration of another image size is refused, naming both.
        camera.width = 1280;
        camera.height = 720;
        let e = Intrinsics::of_camera(&camera)
            .expect_err("size")
            .to_string();
        assert!(e.contains("640×480") && e.contains("1280×720"), "{e}");
        camera.intrinsics = Some(dir.path().join("missing.yaml"));
        assert!(matches!(
            Intrinsics::of_camera(&camera),
            Err(CameraError::Io { .. })
        ));
    }

    const ROS: &str = "image_width: 640
image_height: 480
camera_name: top
camera_matrix:
  rows: 3
  cols: 3
  data: [615.1, 0, 322.5, 0, 615.9, 241.2, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.11, -0.23, 0.001, -0.002, 0.05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [615.1, 0, 322.5, 0, 0, 615.9, 241.2, 0, 0, 0, 1, 0]
";

    const OPENCV: &str = "%YAML:1.0
---
image_width: 1280
image_height: 720
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.1e+02, 0., 6.4e+02, 0., 9.1e+02, 3.6e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.05, 0.02, 0., 0., 0. ]
";

    const ROS2_MESSAGE: &str = "header:
  stamp: {sec: 0, nanosec: 0}
  frame_id: camera_color_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
d: [0.0, 0.0, 0.0, 0.0, 0.0]
k: [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]
r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
p: [600.0, 0.0, 320.0, 0.0, 0.0, 600.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
";

    #[test]
    fn ros_opencv_and_message_files_read() {
        let ros = Intrinsics::parse(ROS).expect("ros");
        assert_eq!((ros.width, ros.height), (640, 480));
        assert_eq!(
            (ros.fx, ros.fy, ros.cx, ros.cy),
            (615.1, 615.9, 322.5, 241.2)
        );
        assert_eq!(
            ros.distortion,
            Distortion::PlumbBob([0.11, -0.23, 0.001, -0.002, 0.05, 0.0, 0.0, 0.0])
        );
        let cv = Intrinsics::parse(OPENCV).expect("opencv");
        assert_eq!((cv.width, cv.fx, cv.cy), (1280, 910.0, 360.0));
        assert!(matches!(cv.distortion, Distortion::PlumbBob(_)));
        let msg = Intrinsics::parse(ROS2_MESSAGE).expect("message");
        assert_eq!(
            (msg.width, msg.fx, msg.distortion),
            (640, 600.0, Distortion::None)
        );
    }

    #[test]
    fn broken_files_say_what_is_wrong() {
        let cases = [
            ("[1, 2", "not YAML"),
            ("- 1\n- 2\n", "mapping"),
            ("image_width: 640\n", "image_height"),
            (
                "image_width: 640\nimage_height: 480\ncamera_matrix: [1, 0, 0]\n",
                "3 values",
            ),
            (
                "image_width: 640\nimage_height: 480\ncamera_matrix: [.nan, 0, 1, 0, 1, 1, 0, 0, 1]\n",
                "non-finite",
            ),
            (
                "image_width: 640\nimage_height: 480\ncamera_matrix: [-5, 0, 1, 0, 1, 1, 0, 0, 1]\n",
                "positive",
            ),
            (
                "image_width: 640\nimage_height: 480\ncamera_matrix: [5, 0, 1, 0, 5, 1, 0, 0, 1]\ndistortion_model: kannala\ndistortion_coefficients: [0.1, 0, 0, 0]\n",
                "unsupported",
            ),
        ];
        for (text, needle) in cases {
            let e = Intrinsics::parse(text).expect_err(text).to_string();
            assert!(e.contains(needle), "{text:?}: {e}");
        }
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        for distortion in [
            Distortion::PlumbBob([-0.35, 0.15, 0.001, -0.0008, -0.03, 0.0, 0.0, 0.0]),
            Distortion::PlumbBob([0.2, -0.1, 0.0, 0.0, 0.01, 0.1, 0.01, 0.0]),
            Distortion::Equidistant([0.05, -0.01, 0.002, 0.0]),
        ] {
            let cam = Intrinsics {
                distortion,
                ..Intrinsics::ideal(640, 480, 70.0)
            };
            for u in (0..=640).step_by(40) {
                for v in (0..=480).step_by(40) {
                    let px = Vector2::new(f64::from(u), f64::from(v));
                    let n = cam.undistort(px).expect("converges");
                    let back = cam.to_pixel(cam.distort(n));
                    assert!((back - px).norm() < 1e-6, "{px:?} → {n:?} → {back:?}");
                }
            }
        }
    }

    #[test]
    fn a_pan_tilt_head_moves_the_camera() {
        let head = Extrinsics::PanTilt {
            base: Isometry3::translation(0.0, 0.0, 1.0),
            camera_in_tilt: Isometry3::translation(0.1, 0.0, 0.0),
        };
        let p = head.camera_in_table(std::f64::consts::FRAC_PI_2, 0.0);
        assert!((p.translation.vector - Vector3::new(0.0, 0.1, 1.0)).norm() < 1e-12);
        let p = head.camera_in_table(0.0, std::f64::consts::FRAC_PI_2);
        assert!((p.translation.vector - Vector3::new(0.0, 0.0, 0.9)).norm() < 1e-12);
    }

    fn fixture(name: &str) -> String {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(name);
        std::fs::read_to_string(&path).expect("fixture")
    }

    #[test]
    fn the_ros_camera_calibrator_s_files_parse_to_their_numbers() {
        // tests/data/ost-*.yaml: the layout of camera_calibration's `lryaml` (image_pipeline).
        let k = Intrinsics::parse(&fixture("ost-plumb-bob.yaml")).expect("plumb_bob");
        assert_eq!((k.width, k.height, k.frames), (1280, 720, Frames::Raw));
        assert_eq!(
            (k.fx, k.fy, k.cx, k.cy, k.skew),
            (912.71838, 911.07593, 651.41254, 362.62939, 0.0)
        );
        assert_eq!(
            k.distortion,
            Distortion::PlumbBob([
                0.112341, -0.231567, 0.001234, -0.000871, 0.084512, 0.0, 0.0, 0.0
            ])
        );
        assert_eq!(k.rectification, None);
        // The same file for rectified frames: P's pinhole, nothing to undistort.
        let rect = Intrinsics::parse(&(fixture("ost-plumb-bob.yaml") + "frames: rectified\n"))
            .expect("rectified");
        assert_eq!(
            (rect.fx, rect.fy, rect.cx, rect.cy, rect.frames),
            (921.34521, 922.11963, 650.77783, 362.1333, Frames::Rectified)
        );
        assert_eq!(
            (rect.distortion, rect.rectification),
            (Distortion::None, None)
        );

        let fish = Intrinsics::parse(&fixture("ost-equidistant.yaml")).expect("equidistant");
        assert_eq!(
            (fish.width, fish.height, fish.fx, fish.cy),
            (848, 800, 285.72, 404.02)
        );
        assert_eq!(
            fish.distortion,
            Distortion::Equidistant([-0.0071, 0.0431, -0.0408, 0.0076])
        );
        // The calibrator's fisheye P (calibrator.py, `set_alpha`): K's left
        // 3×3 with both focal lengths divided by 1 + alpha, alpha 0 here.
        let fish_rect =
            Intrinsics::parse(&(fixture("ost-equidistant.yaml") + "frames: rectified\n"))
                .expect("equidistant rectified");
        assert_eq!(
            (fish_rect.fx, fish_rect.fy, fish_rect.cx, fish_rect.cy),
            (fish.fx, fish.fy, fish.cx, fish.cy)
        );
        assert_eq!(
            (fish_rect.fx, fish_rect.fy, fish_rect.cx, fish_rect.cy),
            (285.72, 286.11, 418.54, 404.02)
        );

        let left = Intrinsics::parse(&fixture("ost-stereo-left.yaml")).expect("rational");
        assert_eq!(
            left.distortion,
            Distortion::PlumbBob([0.41, -0.12, 0.0011, -0.0009, 0.015, 0.62, -0.05, 0.07])
        );
        let r = left.rectification.expect("a stereo camera's R");
        let (roll, pitch, yaw) = r.euler_angles();
        assert!((roll - 0.01).abs() < 1e-6 && pitch.abs() < 1e-6 && (yaw - 0.02).abs() < 1e-6);
    }

    #[test]
    fn an_opencv_fisheye_file_is_read_as_fisheye() {
        // cv::fisheye::calibrate's results as OpenCV's calibration sample saves them
        // (`fisheye_model: 1`, a 4×1 distortion matrix, no model name).
        let k = Intrinsics::parse(&fixture("opencv-fisheye.yaml")).expect("fisheye");
        assert_eq!((k.width, k.height), (1280, 800));
        assert!((k.fx - 431.223_162_841_796_88).abs() < 1e-12);
        assert_eq!(
            k.distortion,
            Distortion::Equidistant(
                [
                    "-1.2435172498226166e-02",
                    "4.4123239815235138e-02",
                    "-3.9731368422508240e-02",
                    "9.8513606935739517e-03",
                ]
                .map(|v| v.parse::<f64>().expect("a number"))
            )
        );
        // A 5-coefficient file marked fisheye is refused, not read as plumb_bob.
        let five = fixture("opencv-fisheye.yaml")
            .replace("rows: 4\n   cols: 1", "rows: 5\n   cols: 1")
            .replace("9.8513606935739517e-03 ]", "9.8513606935739517e-03, 0.1 ]");
        let e = Intrinsics::parse(&five)
            .expect_err("5 coefficients")
            .to_string();
        assert!(e.contains("equidistant needs 4 coefficients"), "{e}");
    }

    /// A camera's (rectified-frame) ray of a pixel projects back to it, and
    /// a point's pixel back to its ray.
    fn assert_round_trips(cam: &Intrinsics) {
        for u in (0..=cam.width).step_by(64) {
            for v in (0..=cam.height).step_by(60) {
                let px = Vector2::new(f64::from(u), f64::from(v));
                let Some(n) = cam.undistort(px) else {
                    continue;
                };
                let back = cam.project(&Point3::new(n.x, n.y, 1.0)).expect("in front");
                assert!((back - px).norm() < 1e-6, "{px:?} → {n:?} → {back:?}");
            }
        }
        for (x, y) in [(0.0, 0.0), (0.2, -0.1), (-0.3, 0.25)] {
            let p = Point3::new(x * 2.0, y * 2.0, 2.0);
            let px = cam.project(&p).expect("in front");
            let n = cam.undistort(px).expect("converges");
            assert!(
                (n - Vector2::new(x, y)).norm() < 1e-9,
                "{p:?} → {px:?} → {n:?}"
            );
        }
    }

    #[test]
    fn projection_and_undistortion_round_trip_for_every_model_and_rectification() {
        for name in [
            "ost-plumb-bob.yaml",
            "ost-stereo-left.yaml",
            "ost-equidistant.yaml",
            "opencv-fisheye.yaml",
        ] {
            let raw = Intrinsics::parse(&fixture(name)).expect(name);
            assert_round_trips(&raw);
            let rect = Intrinsics::parse(&(fixture(name) + "frames: rectified\n")).expect(name);
            assert_round_trips(&rect);
        }
    }

    #[test]
    fn raw_and_rectified_frames_of_one_camera_give_the_same_ray_and_are_not_undistorted_twice() {
        let text = fixture("ost-stereo-left.yaml");
        let raw = Intrinsics::parse(&text).expect("raw");
        let rect = Intrinsics::parse(&(text + "frames: rectified\n")).expect("rectified");
        // A point of the rectified camera frame: its raw pixel (K, D, R) and
        // its rectified pixel (P) both lead back to it.
        let p = Point3::new(0.11, -0.07, 0.9);
        let raw_px = raw.project(&p).expect("raw pixel");
        let rect_px = rect.project(&p).expect("rectified pixel");
        assert!(
            (rect_px - Vector2::new(600.0 * 0.11 / 0.9 + 318.0, 600.0 * -0.07 / 0.9 + 244.0))
                .norm()
                < 1e-9
        );
        assert!(
            (raw_px - rect_px).norm() > 5.0,
            "distortion and R move the raw pixel"
        );
        let ray = Vector2::new(p.x / p.z, p.y / p.z);
        assert!((raw.undistort(raw_px).expect("raw") - ray).norm() < 1e-9);
        // A rectified pixel is P's pinhole: no distortion removed from it again.
        let rect_ray = rect.undistort(rect_px).expect("rect");
        assert!((rect_ray - ray).norm() < 1e-12);
        assert_eq!(
            rect.undistort(Vector2::new(318.0 + 600.0, 244.0)),
            Some(Vector2::new(1.0, 0.0))
        );
        // Distortion on a rectified camera is refused outright.
        let twice = Intrinsics {
            distortion: raw.distortion.clone(),
            ..rect.clone()
        };
        let e = twice.validate().expect_err("undistorted twice").to_string();
        assert!(e.contains("not undistorted twice"), "{e}");
    }

    #[test]
    fn camera_info_fields_write_the_calibrator_s_layout_and_read_back_exactly() {
        let fields = CameraInfoFields {
            width: 640,
            height: 480,
            distortion_model: "rational_polynomial".into(),
            d: vec![0.41, -0.12, 0.0011, -0.0009, 0.015, 0.62, -0.05, 0.07],
            k: [615.12, 0.0, 322.51, 0.0, 615.93, 241.22, 0.0, 0.0, 1.0],
            r: Rotation3::from_euler_angles(0.01, 0.0, 0.02)
                .matrix()
                .transpose()
                .as_slice()
                .try_into()
                .expect("9"),
            p: [
                600.0, 0.0, 318.0, 0.0, 0.0, 600.0, 244.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
        };
        let text = fields.to_ros_yaml("stereo/left", Frames::Raw);
        // Line for line the calibrator's keys and shape.
        let calibrators = fixture("ost-stereo-left.yaml");
        let keys: Vec<&str> = calibrators
            .lines()
            .filter(|l| !l.starts_with(' '))
            .map(|l| l.split(':').next().unwrap_or_default())
            .collect();
        let ours: Vec<&str> = text
            .lines()
            .filter(|l| !l.starts_with(' '))
            .map(|l| l.split(':').next().unwrap_or_default())
            .collect();
        assert_eq!(&ours[..ours.len() - 1], &keys[..]);
        assert!(
            text.contains("  data: [615.12, 0.0, 322.51,\n         0.0, 615.93, 241.22,\n"),
            "{text}"
        );
        for frames in [Frames::Raw, Frames::Rectified] {
            let back = Intrinsics::parse(&fields.to_ros_yaml("c", frames)).expect("parse");
            assert_eq!(
                back,
                Intrinsics::from_camera_info(&fields, frames).expect("fields")
            );
        }
    }

    #[test]
    fn a_camera_info_that_disagrees_with_the_scenario_says_how() {
        let fields = CameraInfoFields {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [615.1, 0.0, 322.5, 0.0, 615.9, 241.2, 0.0, 0.0, 1.0],
            r: IDENTITY,
            p: [
                615.1, 0.0, 322.5, 0.0, 0.0, 615.9, 241.2, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
        };
        let expected = Intrinsics::parse(ROS).expect("scenario's");
        assert_eq!(fields.mismatch(&expected), None);
        let off = CameraInfoFields {
            width: 1280,
            k: [640.0, 0.0, 330.0, 0.0, 615.9, 241.2, 0.0, 0.0, 1.0],
            ..fields.clone()
        };
        let why = off.mismatch(&expected).expect("mismatch");
        assert!(
            why.contains("1280×480") && why.contains("fx 640") && why.contains("cx 330"),
            "{why}"
        );
        assert!(!why.contains("fy"), "{why}");
        let uncalibrated = CameraInfoFields {
            k: [0.0; 9],
            ..fields
        };
        let why = uncalibrated.mismatch(&expected).expect("uncalibrated");
        assert!(why.contains("not calibrated"), "{why}");
    }

    #[test]
    fn bad_rectification_projection_and_frames_say_what_is_wrong() {
        let base = "image_width: 640\nimage_height: 480\ncamera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n";
        let cases = [
            ("rectification_matrix: [1, 0, 0, 0, 2, 0, 0, 0, 1]\n", "not a rotation"),
            ("rectification_matrix: [-1, 0, 0, 0, 1, 0, 0, 0, 1]\n", "not a rotation"),
            ("rectification_matrix: [1, 0, 0]\n", "not 9"),
            ("projection_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n", "not 12"),
            ("frames: undistorted\n", "`raw` or `rectified`"),
            ("frames: rectified\nprojection_matrix: [500, 0, 320, 0, 0, 500, 240, 0, 0, 0, 0, 1]\n", "not a pinhole"),
            ("distortion_model: 7\n", "not a name"),
        ];
        for (extra, needle) in cases {
            let text = format!("{base}{extra}");
            let e = Intrinsics::parse(&text).expect_err(extra).to_string();
            assert!(e.contains(needle), "{extra:?}: {e}");
        }
        let zero =
            "image_width: 640\nimage_height: 480\ncamera_matrix: [0, 0, 0, 0, 0, 0, 0, 0, 0]\n";
        let e = Intrinsics::parse(zero).expect_err("zero K").to_string();
        assert!(e.contains("not calibrated"), "{e}");
        // The file's name in the message when loaded.
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("bad.yaml");
        std::fs::write(
            &path,
            format!("{base}rectification_matrix: [1, 0, 0, 0, 2, 0, 0, 0, 1]\n"),
        )
        .expect("write");
        let e = Intrinsics::load(&path).expect_err("bad").to_string();
        assert!(
            e.contains("bad.yaml") && e.contains("not a rotation"),
            "{e}"
        );
        // Rectified frames without a P take K's pinhole.
        let k = Intrinsics::parse(&format!("{base}frames: rectified\n")).expect("K as P");
        assert_eq!((k.fx, k.cx, k.frames), (500.0, 320.0, Frames::Rectified));
    }

    #[test]
    fn numbers_are_written_without_exponents_and_read_back_exactly() {
        assert_eq!(yaml_float(1e-5), "0.00001");
        assert_eq!(yaml_float(1.0), "1.0");
        assert_eq!(yaml_float(-0.0009), "-0.0009");
        assert_eq!(yaml_float(1.234_5e20), "123450000000000000000.0");
        assert_eq!(
            (
                yaml_float(f64::NAN),
                yaml_float(f64::INFINITY),
                yaml_float(f64::NEG_INFINITY)
            ),
            (".nan".to_owned(), ".inf".to_owned(), "-.inf".to_owned())
        );
        let fields = CameraInfoFields {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            d: vec![1e-5, -2.5e-7, 3e-12, 0.0, 1e-300],
            k: [615.12, 0.0, 322.51, 0.0, 615.93, 241.22, 0.0, 0.0, 1.0],
            r: IDENTITY,
            p: [
                600.0,
                0.0,
                318.0,
                -1.234_5e20,
                0.0,
                600.0,
                244.0,
                7e19,
                0.0,
                0.0,
                1.0,
                0.0,
            ],
        };
        let text = fields.to_ros_yaml("c", Frames::Raw);
        let numbers: Vec<&str> = text
            .lines()
            .filter(|l| l.contains("data:") || l.starts_with("         "))
            .collect();
        assert_eq!(numbers.len(), 10, "{text}");
        assert!(numbers.iter().all(|l| !l.contains(['e', 'E'])), "{text}");
        assert!(text.contains("[0.00001, -0.00000025, "), "{text}");
        assert!(text.contains("-123450000000000000000.0,"), "{text}");
        let value: serde_yaml::Value = serde_yaml::from_str(&text).expect("yaml");
        let d = &value["distortion_coefficients"]["data"];
        assert!(d[0].is_f64() && d[1].is_f64(), "{d:?}");
        let p = &value["projection_matrix"]["data"];
        assert_eq!(p[3].as_f64(), Some(-1.234_5e20));
        for frames in [Frames::Raw, Frames::Rectified] {
            let back = Intrinsics::parse(&fields.to_ros_yaml("c", frames)).expect("parse");
            assert_eq!(
                back,
                Intrinsics::from_camera_info(&fields, frames).expect("fields")
            );
        }
        let raw = Intrinsics::parse(&text).expect("parse");
        assert_eq!(
            raw.distortion,
            Distortion::PlumbBob([1e-5, -2.5e-7, 3e-12, 0.0, 1e-300, 0.0, 0.0, 0.0])
        );
    }

    #[test]
    fn binning_and_a_region_of_interest_give_the_sent_image_s_intrinsics() {
        // Calibrated at 1280×720; the camera sends a 640×400 region at (100, 60), binned 2×2.
        let full = CameraInfoFields {
            width: 1280,
            height: 720,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.001, 0.002, 0.03],
            k: [900.0, 0.0, 640.0, 0.0, 902.0, 360.0, 0.0, 0.0, 1.0],
            r: IDENTITY,
            p: [
                910.0, 0.0, 642.0, -60.0, 0.0, 912.0, 358.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
        };
        let readout = Readout {
            binning_x: 2,
            binning_y: 2,
            x_offset: 100,
            y_offset: 60,
            width: 640,
            height: 400,
        };
        let sent = full.of_readout(&readout).expect("inside");
        assert_eq!((sent.width, sent.height), (320, 200));
        assert_eq!(
            sent.k,
            [450.0, 0.0, 270.0, 0.0, 451.0, 150.0, 0.0, 0.0, 1.0]
        );
        assert_eq!(
            sent.p,
            [455.0, 0.0, 271.0, -30.0, 0.0, 456.0, 149.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        );
        assert_eq!((&sent.d, sent.r), (&full.d, full.r));
        // A point projects to the same place of the sensor either way.
        let p = Point3::new(0.2, -0.1, 1.5);
        for frames in [Frames::Raw, Frames::Rectified] {
            let a = Intrinsics::from_camera_info(&full, frames).expect("full");
            let b = Intrinsics::from_camera_info(&sent, frames).expect("sent");
            let (pa, pb) = (a.project(&p).expect("a"), b.project(&p).expect("b"));
            let back = Vector2::new(pb.x * 2.0 + 100.0, pb.y * 2.0 + 60.0);
            assert!((back - pa).norm() < 1e-9, "{frames:?}: {pa:?} {back:?}");
        }
        // Binning 0 is none, an all-zero region the full image: unchanged.
        assert_eq!(full.of_readout(&Readout::default()).expect("none"), full);
        // Binning alone: half the size, K and P halved along that axis.
        let binned = full
            .of_readout(&Readout {
                binning_x: 2,
                ..Readout::default()
            })
            .expect("binned");
        assert_eq!((binned.width, binned.height), (640, 720));
        assert_eq!(
            (binned.k[0], binned.k[2], binned.k[4]),
            (450.0, 320.0, 902.0)
        );
        // It is what the scenario camera is compared with.
        let expected = Intrinsics::from_camera_info(&sent, Frames::Raw).expect("expected");
        assert_eq!(sent.mismatch(&expected), None);
        assert!(full.mismatch(&expected).is_some());
        // Outside the image, or binned to nothing: errors that say so.
        for (bad, needle) in [
            (
                Readout {
                    x_offset: 1000,
                    width: 640,
                    height: 400,
                    ..readout
                },
                "not inside",
            ),
            (
                Readout {
                    x_offset: 5,
                    y_offset: 0,
                    width: 0,
                    height: 0,
                    ..readout
                },
                "not inside",
            ),
            (
                Readout {
                    x_offset: u32::MAX,
                    ..readout
                },
                "not inside",
            ),
            (
                Readout {
                    binning_x: 1000,
                    ..readout
                },
                "no pixels",
            ),
        ] {
            let e = full.of_readout(&bad).expect_err(needle).to_string();
            assert!(e.contains(needle), "{bad:?}: {e}");
        }
        // No calibration stays no calibration.
        let uncalibrated = CameraInfoFields {
            k: [0.0; 9],
            p: [0.0; 12],
            ..full
        };
        let u = uncalibrated.of_readout(&readout).expect("zero");
        assert_eq!((u.k, u.p), ([0.0; 9], [0.0; 12]));
    }
}
