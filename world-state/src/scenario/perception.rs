//! The resolved perception of a cell (`[perception]`): its cameras, with
//! the pan/tilt heads some sit on, and the AprilTags on the components.

use std::path::PathBuf;

use nalgebra::{Isometry3, Vector3};

use super::DetectionNoise;
use crate::model::ComponentId;

/// A camera of the cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// Name (a bus key segment).
    pub name: String,
    /// Camera pose in the table frame (extrinsics): the optical frame (x
    /// right, y down, z forward).
    pub pose: Isometry3<f64>,
    /// Image width, pixels (the synthetic camera's, and the frame size
    /// tag-filter expects).
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Horizontal field of view of the ideal pinhole model, degrees.
    pub hfov_deg: f64,
    /// A calibration file (ROS `camera_info` or OpenCV YAML) replacing the
    /// ideal pinhole: focal lengths, principal point and lens distortion,
    /// for tag-filter and for the synthetic camera alike. A relative path
    /// is relative to the scenario file's directory ([`Scenario::load`](super::Scenario::load)).
    pub intrinsics: Option<PathBuf>,
    /// The pan/tilt head the camera sits on, if any: then `pose` is the
    /// camera at the head's configured angles, and each frame's own angles
    /// (`bgbg.Frame` `pan_tilt`) say where it looked.
    pub head: Option<PanTiltHead>,
}

impl CameraSpec {
    /// Where a simulated camera looks from at `t_s` seconds of simulated
    /// time, and its head's angles then (rad; `None` for a fixed camera):
    /// what a synthetic frame taken then is rendered from and carries.
    #[must_use]
    pub fn at(&self, t_s: f64) -> (Isometry3<f64>, Option<[f64; 2]>) {
        match self.head {
            None => (self.pose, None),
            Some(head) => {
                let (pan, tilt) = head.angles_at(t_s);
                (head.camera_in_table(pan, tilt), Some([pan, tilt]))
            }
        }
    }
}

/// A pan/tilt head (the paper's RealSense sits on one): the chain
/// `table → base → pan about the base's z → tilt about the panned y →
/// camera`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanTiltHead {
    /// The head's base in the table frame.
    pub base: Isometry3<f64>,
    /// The camera's optical frame in the tilt link's frame.
    pub camera_in_tilt: Isometry3<f64>,
    /// The angles a simulated head holds (and a camera without angles in
    /// its frames is taken at), rad.
    pub pan: f64,
    /// See `pan`.
    pub tilt: f64,
    /// A simulated head that moves: it sweeps about `pan`, `tilt`
    /// ([`Self::angles_at`]); `None`: it holds them.
    pub sweep: Option<HeadSweep>,
}

/// A simulated head's sweep: `pan + pan_amplitude · sin(2π t / period_s)`
/// and the same for tilt, in phase (a head scanning to and fro).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadSweep {
    /// Pan amplitude, rad.
    pub pan_amplitude: f64,
    /// Tilt amplitude, rad.
    pub tilt_amplitude: f64,
    /// Period, s of simulated time.
    pub period_s: f64,
}

impl PanTiltHead {
    /// The head's angles `(pan, tilt)`, rad, at `t_s` seconds of simulated
    /// time: its configured angles, or along its sweep.
    #[must_use]
    pub fn angles_at(&self, t_s: f64) -> (f64, f64) {
        match self.sweep {
            None => (self.pan, self.tilt),
            Some(sw) => {
                let s = (std::f64::consts::TAU * t_s / sw.period_s).sin();
                (
                    self.pan + sw.pan_amplitude * s,
                    self.tilt + sw.tilt_amplitude * s,
                )
            }
        }
    }

    /// The camera's optical frame in the table frame at head angles
    /// `(pan, tilt)`, rad: `base · Rz(pan) · Ry(tilt) · camera_in_tilt`.
    #[must_use]
    pub fn camera_in_table(&self, pan: f64, tilt: f64) -> Isometry3<f64> {
        let pan = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pan);
        let tilt = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt);
        self.base
            * Isometry3::from_parts(nalgebra::Translation3::identity(), pan * tilt)
            * self.camera_in_tilt
    }
}

/// Most pixels of a camera frame: a mono8 frame travels on the bus in one
/// payload of at most [`bus::MAX_PAYLOAD`], less its header and fields.
pub const MAX_FRAME_PIXELS: u64 = bus::MAX_PAYLOAD as u64 - 64;

/// An AprilTag fixed to a component.
#[derive(Debug, Clone, PartialEq)]
pub struct TagSpec {
    /// Tag id.
    pub id: u32,
    /// The component carrying it.
    pub component: ComponentId,
    /// Tag pose in the component frame (the tag frame: x along the
    /// printed tag's columns, y up its rows, z out of its face).
    pub offset: Isometry3<f64>,
    /// Edge of the tag's black square, m (the printed tag with its white
    /// border is 10/8 of this for tag36h11).
    pub size: f64,
}

/// Perception of the cell: cameras, tags, simulated noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Perception {
    /// Cameras.
    pub cameras: Vec<CameraSpec>,
    /// Tags.
    pub tags: Vec<TagSpec>,
    /// Simulated detection noise.
    pub noise: DetectionNoise,
}

#[cfg(test)]
mod tests {
    use crate::scenario::fixture::MINIMAL;
    use crate::scenario::Scenario;

    #[test]
    fn a_camera_on_a_pan_tilt_head_is_posed_by_the_head_at_its_angles() {
        let head = "[perception.camera.head]\nbase = [0.1, 0.2, 1.4, 0, 0, 90]\ncamera_in_tilt = [0.0, 0.0, 0.05, 180, 0, 0]\npan_deg = 20\ntilt_deg = -10\n";
        let with = |pose: &str, head: &str| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\n{pose}{head}")
        };
        let s = Scenario::parse(&with("", head), "<test>").expect("parses");
        let c = &s.perception.cameras[0];
        let h = c.head.expect("head");
        assert!((h.pan - 20f64.to_radians()).abs() < 1e-12);
        assert!((h.tilt + 10f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.pose, h.camera_in_table(h.pan, h.tilt));
        // At zero angles the camera is the base times its mount.
        let zero = h.camera_in_table(0.0, 0.0);
        assert!(
            ((h.base * h.camera_in_tilt).translation.vector - zero.translation.vector).norm()
                < 1e-12
        );
        // Panning turns the camera's offset about the base's z axis.
        let quarter = h.camera_in_table(std::f64::consts::FRAC_PI_2, 0.0);
        assert!((quarter.translation.vector - h.base.translation.vector).norm() < 0.05 + 1e-9);
        assert!(h.sweep.is_none());
        assert_eq!(h.angles_at(12.3), (h.pan, h.tilt));
        // A sweeping head: ±6° of pan and ±2° of tilt about its angles, in 8 s.
        let sweeping = format!(
            "{head}[perception.camera.head.sweep]\npan_deg = 6\ntilt_deg = 2\nperiod_s = 8\n"
        );
        let swept = Scenario::parse(&with("", &sweeping), "<test>").expect("parses");
        let h = swept.perception.cameras[0].head.expect("head");
        let at = |t: f64| {
            let (p, t) = h.angles_at(t);
            (p.to_degrees(), t.to_degrees())
        };
        let close =
            |(a, b): (f64, f64), (c, d): (f64, f64)| (a - c).abs() < 1e-9 && (b - d).abs() < 1e-9;
        assert!(close(at(0.0), (20.0, -10.0)));
        assert!(close(at(2.0), (26.0, -8.0)));
        assert!(close(at(6.0), (14.0, -12.0)));
        assert!(close(at(8.0), (20.0, -10.0)));
        // The camera is where its head points then, and says so.
        let camera = &swept.perception.cameras[0];
        let (looking_from, angles) = camera.at(2.0);
        let [pan, tilt] = angles.expect("a head's angles");
        assert!(close((pan.to_degrees(), tilt.to_degrees()), (26.0, -8.0)));
        assert_eq!(looking_from, h.camera_in_table(pan, tilt));
        assert_ne!(looking_from, camera.pose);
        assert_eq!(camera.at(0.0).0, camera.pose);
        // A fixed camera has no head and looks from its pose at any time.
        let fixed =
            Scenario::parse(&with("pose = [0, 0, 1.5, 180, 0, 0]\n", ""), "<test>").expect("fixed");
        let fixed = &fixed.perception.cameras[0];
        assert!(fixed.head.is_none());
        assert_eq!(fixed.at(3.0), (fixed.pose, None));
    }
}
