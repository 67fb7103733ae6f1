//! Message types on the bus. Every message carries a sequence number and a
//! wall-clock stamp in microseconds since the Unix epoch, so processes on one
//! host can compare ages. Each type validates itself after decoding:
//! non-finite or out-of-range numbers are rejected, never acted on.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Largest coordinate accepted on the bus, m. A cell is a few metres; a
/// bigger number is a fault, not a pose.
pub const MAX_COORDINATE: f64 = 100.0;

/// Why a decoded message is rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Invalid {
    /// NaN or infinite number.
    #[error("{0} is not a finite number")]
    NotFinite(&'static str),
    /// Beyond [`MAX_COORDINATE`] or another documented range.
    #[error("{0} is out of range")]
    OutOfRange(&'static str),
    /// A quaternion that is far from unit length.
    #[error("{0} is not a rotation (quaternion norm far from 1)")]
    NotARotation(&'static str),
    /// Text longer than its limit or with control characters.
    #[error("{0} is too long or not printable text")]
    NotPrintable(&'static str),
}

/// A pose on the wire: position (m) and unit quaternion `(w, x, y, z)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WirePose {
    /// Position x, m.
    pub x: f64,
    /// Position y, m.
    pub y: f64,
    /// Position z, m.
    pub z: f64,
    /// Quaternion w.
    pub qw: f64,
    /// Quaternion x.
    pub qx: f64,
    /// Quaternion y.
    pub qy: f64,
    /// Quaternion z.
    pub qz: f64,
}

impl WirePose {
    /// From an isometry.
    #[must_use]
    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion();
        Self {
            x: t.x,
            y: t.y,
            z: t.z,
            qw: q.w,
            qx: q.i,
            qy: q.j,
            qz: q.k,
        }
    }

    /// Check and convert: finite, within range, quaternion within 1e-3 of
    /// unit length (then re-normalised).
    ///
    /// # Errors
    /// [`Invalid`] naming `what`.
    pub fn to_isometry(&self, what: &'static str) -> Result<Isometry3<f64>, Invalid> {
        let all = [self.x, self.y, self.z, self.qw, self.qx, self.qy, self.qz];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(Invalid::NotFinite(what));
        }
        if [self.x, self.y, self.z]
            .iter()
            .any(|v| v.abs() > MAX_COORDINATE)
        {
            return Err(Invalid::OutOfRange(what));
        }
        let q = Quaternion::new(self.qw, self.qx, self.qy, self.qz);
        if (q.norm() - 1.0).abs() > 1e-3 {
            return Err(Invalid::NotARotation(what));
        }
        Ok(Isometry3::from_parts(
            Translation3::new(self.x, self.y, self.z),
            UnitQuaternion::from_quaternion(q),
        ))
    }
}

fn finite(what: &'static str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Invalid::NotFinite(what))
    }
}

/// What a key carries: each message type names its stream
/// ([`Message::STREAM`]), and the session picks the stream's quality of
/// service (`session::qos_for`, `docs/bus.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Hand targets: real-time priority, express, latest value wins.
    HandTarget,
    /// Measured hand state: interactive priority, express, latest value.
    HandState,
    /// Sub-goals: interactive priority, express, latest value.
    SubGoal,
    /// World snapshots and filtered poses: data priority, express, latest
    /// value.
    WorldState,
    /// Raw detections: data priority, latest value.
    Detections,
    /// Camera frames: low data priority (large; a late frame is dropped,
    /// never queued ahead of control traffic).
    Frames,
    /// Progress: background priority, every sample kept.
    Progress,
    /// The e-stop: real-time priority, express, every sample kept.
    Safety,
}

/// A message type of the bus.
pub trait Message: Serialize + for<'de> Deserialize<'de> {
    /// Stable type tag, written in every payload header.
    const KIND: u16;
    /// Type name used in the zenoh encoding schema, e.g. `bgbg.SubGoal`.
    const NAME: &'static str;
    /// The stream it travels on: its priority, congestion control and
    /// express flag ([`crate::qos_for`]), for every publisher of it, a
    /// replay's included.
    const STREAM: Stream;
    /// The version of its layout, written in every payload header (the
    /// codec's byte 2): 1 until the type's fields change, then bumped, with
    /// the older bodies read by [`Message::decode_older`].
    const VERSION: u8 = crate::codec::FORMAT_VERSION;
    /// Decode the body of an older `version` (1 ≤ `version` < `VERSION`) into
    /// the current type, e.g. with [`crate::codec::older`] from a legacy
    /// struct. The default reads none.
    ///
    /// # Errors
    /// [`crate::DecodeError::Version`] for a version it has no reader for,
    /// [`crate::DecodeError::Body`] for a malformed body.
    fn decode_older(version: u8, body: &[u8]) -> Result<Self, crate::DecodeError>
    where
        Self: Sized,
    {
        let _ = body;
        Err(crate::DecodeError::Version(version))
    }
    /// Semantic checks after decoding.
    ///
    /// # Errors
    /// [`Invalid`] when a field is not acceptable.
    fn validate(&self) -> Result<(), Invalid>;
    /// Its `stamp_us` (µs since the Unix epoch, set by the sender), which
    /// receivers judge staleness by; a replay may set it anew.
    fn stamp_us_mut(&mut self) -> &mut u64;
}

/// One component in a world snapshot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SnapshotComponent {
    /// Component id (index in the scenario file).
    pub id: u16,
    /// Measured pose.
    pub pose: WirePose,
    /// Goal pose.
    pub goal: WirePose,
    /// Goal loss `g` of equation `eq:goal`.
    pub goal_loss: f64,
    /// `g ≤ ε_g`.
    pub placed: bool,
    /// Arm whose gripper holds it.
    pub held_by: Option<u16>,
    /// Not seen by perception for longer than the staleness limit.
    pub stale: bool,
}

/// `<prefix>/world/snapshot`: one consistent picture of all components.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldSnapshot {
    /// Increases by one per snapshot of this world-state process run.
    pub seq: u64,
    /// Wall-clock stamp, µs since the Unix epoch.
    pub stamp_us: u64,
    /// Every component, by id.
    pub components: Vec<SnapshotComponent>,
}

impl Message for WorldSnapshot {
    const KIND: u16 = 1;
    const NAME: &'static str = "bgbg.WorldSnapshot";
    const STREAM: Stream = Stream::WorldState;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        for c in &self.components {
            c.pose.to_isometry("component pose")?;
            c.goal.to_isometry("component goal")?;
            finite("goal loss", c.goal_loss)?;
        }
        Ok(())
    }
}

/// `<prefix>/world/progress`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Snapshot sequence number this refers to.
    pub seq: u64,
    /// Wall-clock stamp, µs.
    pub stamp_us: u64,
    /// Components placed.
    pub placed: u32,
    /// Components in the cell.
    pub total: u32,
    /// Normalised total goal loss (1.0 = the largest seen this run).
    pub normalised_loss: f64,
    /// Every component placed and none held.
    pub assembled: bool,
}

impl Message for Progress {
    const KIND: u16 = 2;
    const NAME: &'static str = "bgbg.Progress";
    const STREAM: Stream = Stream::Progress;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        finite("normalised loss", self.normalised_loss)?;
        if self.placed > self.total {
            return Err(Invalid::OutOfRange("placed"));
        }
        Ok(())
    }
}

/// What an arm's hand is doing this tick: the planner's phase (`agent_arm::Planner::tick`), or
/// [`Phase::Hold`] when its process did not plan. The one definition, used by the planner, the
/// sub-goal message and every report; bincode writes the variant's index, so the order is part of
/// the wire format (`SubGoal.v1`): append new phases, never reorder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Phase {
    /// Nothing to do: returning to the home pose.
    Idle,
    /// Moving toward the pre-grasp above the sub-goal component.
    Approach,
    /// Aligned above it: descending to the grasp.
    Descend,
    /// In contact (`P = 1`): closing the gripper.
    Grasp,
    /// Carrying the component down its goal-loss gradient.
    Carry,
    /// Opening the gripper: placed, or improved as far as this set allows.
    Release,
    /// The hand is outside its set: moving back in (feasibility restoration).
    Recover,
    /// Not planned: the agent's inputs are stale or missing, and its hand holds still. The planner
    /// never returns it.
    Hold,
}

impl Phase {
    /// Lower-case name, as written in CSV files and JSON status.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Approach => "approach",
            Self::Descend => "descend",
            Self::Grasp => "grasp",
            Self::Carry => "carry",
            Self::Release => "release",
            Self::Recover => "recover",
            Self::Hold => "hold",
        }
    }
}

/// `<prefix>/arm/<arm>/subgoal`: what an arm works on, for its peers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubGoalMsg {
    /// The arm.
    pub arm: u16,
    /// Per-process sequence number.
    pub seq: u64,
    /// Wall-clock stamp, µs: peers drop sub-goals older than their limit.
    pub stamp_us: u64,
    /// Selected component.
    pub component: Option<u16>,
    /// Its energy.
    pub energy: f64,
    /// Holding it.
    pub holding: bool,
    /// Phase.
    pub phase: Phase,
    /// The world snapshot this decision was made on.
    pub snapshot_seq: u64,
}

impl Message for SubGoalMsg {
    const KIND: u16 = 3;
    const NAME: &'static str = "bgbg.SubGoal";
    const STREAM: Stream = Stream::SubGoal;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        if self.energy.is_nan() || self.energy < 0.0 {
            return Err(Invalid::OutOfRange("energy"));
        }
        Ok(())
    }
}

/// Gripper command: the planner's output and the hand target's field (the one definition).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Gripper {
    /// Open (release, or approach).
    Open,
    /// Closed (grasp or carry).
    Closed,
}

/// `<prefix>/arm/<arm>/target`: the hand target for the bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandTarget {
    /// The arm.
    pub arm: u16,
    /// Per-process sequence number.
    pub seq: u64,
    /// Wall-clock stamp, µs.
    pub stamp_us: u64,
    /// Target hand pose `h_{t+1}`.
    pub pose: WirePose,
    /// Gripper command.
    pub gripper: Gripper,
}

impl Message for HandTarget {
    const KIND: u16 = 4;
    const NAME: &'static str = "bgbg.HandTarget";
    const STREAM: Stream = Stream::HandTarget;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        self.pose.to_isometry("hand target").map(|_| ())
    }
}

/// `<prefix>/arm/<arm>/state`: measured hand state from the bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandStateMsg {
    /// The arm.
    pub arm: u16,
    /// Per-process sequence number.
    pub seq: u64,
    /// Wall-clock stamp, µs.
    pub stamp_us: u64,
    /// Measured hand pose.
    pub pose: WirePose,
    /// Gripper closed.
    pub gripper_closed: bool,
    /// The bridge is holding still (watchdog or limits), not tracking.
    pub halted: bool,
}

impl Message for HandStateMsg {
    const KIND: u16 = 5;
    const NAME: &'static str = "bgbg.HandState";
    const STREAM: Stream = Stream::HandState;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        self.pose.to_isometry("hand state").map(|_| ())
    }
}

/// Largest number of joints a [`JointStateMsg`] carries.
pub const MAX_JOINTS: usize = 16;

/// `<prefix>/arm/<arm>/joints`: an arm's commanded joints, from a bridge
/// that drives it in joint space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointStateMsg {
    /// The arm.
    pub arm: u16,
    /// Per-process sequence number.
    pub seq: u64,
    /// Wall-clock stamp, µs.
    pub stamp_us: u64,
    /// Joint positions, rad, `joint_1` first.
    pub position: Vec<f64>,
    /// Joint velocities, rad/s (simulated time), one per position.
    pub velocity: Vec<f64>,
}

impl Message for JointStateMsg {
    const KIND: u16 = 8;
    const NAME: &'static str = "bgbg.JointState";
    const STREAM: Stream = Stream::HandState;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        if self.position.len() > MAX_JOINTS || self.velocity.len() != self.position.len() {
            return Err(Invalid::OutOfRange("joint count"));
        }
        for v in self.position.iter().chain(&self.velocity) {
            finite("joint", *v)?;
        }
        Ok(())
    }
}

/// `<prefix>/camera/<camera>/head`: the measured angles of the pan/tilt
/// head a camera sits on, from the head's driver; `tag-filter camera
/// --head-from-bus` stamps each frame with them (`docs/perception.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeadAngles {
    /// Per-process sequence number.
    pub seq: u64,
    /// When the head was at these angles, µs since the Unix epoch.
    pub stamp_us: u64,
    /// Pan, rad (within ±2π).
    pub pan: f64,
    /// Tilt, rad (within ±π).
    pub tilt: f64,
}

impl Message for HeadAngles {
    const KIND: u16 = 10;
    const NAME: &'static str = "bgbg.HeadAngles";
    const STREAM: Stream = Stream::HandState;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        pan_tilt_in_range(self.pan, self.tilt)
    }
}

/// The angles a head may report: finite, pan within ±2π, tilt within ±π.
fn pan_tilt_in_range(pan: f64, tilt: f64) -> Result<(), Invalid> {
    finite("pan", pan)?;
    finite("tilt", tilt)?;
    if pan.abs() > 2.0 * std::f64::consts::PI || tilt.abs() > std::f64::consts::PI {
        return Err(Invalid::OutOfRange("pan/tilt"));
    }
    Ok(())
}

/// `<prefix>/camera/<camera>/image`: one grey camera frame, 8 bits per
/// pixel (mono8), rows top to bottom, no padding. A frame must fit the
/// codec's bound ([`crate::MAX_PAYLOAD`], 1 MiB): mono8 up to 1280×800.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Per-camera frame sequence number.
    pub seq: u64,
    /// Capture stamp, µs since the Unix epoch.
    pub stamp_us: u64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// The camera head's pan and tilt at capture, rad (a fixed camera:
    /// `None`).
    pub pan_tilt: Option<[f64; 2]>,
    /// `width × height` grey levels.
    #[serde(with = "serde_bytes")]
    pub pixels: Vec<u8>,
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Frame")
            .field("seq", &self.seq)
            .field("stamp_us", &self.stamp_us)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("pan_tilt", &self.pan_tilt)
            .field("pixels", &format_args!("<{} bytes>", self.pixels.len()))
            .finish()
    }
}

impl Message for Frame {
    const KIND: u16 = 9;
    const NAME: &'static str = "bgbg.Frame";
    const STREAM: Stream = Stream::Frames;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        if self.width == 0 || self.height == 0 {
            return Err(Invalid::OutOfRange("frame size"));
        }
        let n = u64::from(self.width) * u64::from(self.height);
        if n != self.pixels.len() as u64 {
            return Err(Invalid::OutOfRange("frame pixel count"));
        }
        if let Some([pan, tilt]) = self.pan_tilt {
            pan_tilt_in_range(pan, tilt)?;
        }
        Ok(())
    }
}

/// One AprilTag detection in the camera frame, with how well its pose fits
/// (version 2 of `bgbg.Detections`; version 1 had no `reprojection_px` and
/// `ambiguity`, [`TagDetectionV1`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TagDetection {
    /// Tag id (AprilTag family id).
    pub tag_id: u32,
    /// Tag pose in the camera frame.
    pub pose: WirePose,
    /// Detector decision margin or equivalent confidence, ≥ 0.
    pub quality: f64,
    /// RMS reprojection error of the pose over the tag's corners, pixels,
    /// ≥ 0 (0: not known, as in a version-1 payload).
    pub reprojection_px: f64,
    /// The ratio of the image errors of the planar pose's two solutions,
    /// best / second (`tag_filter::pose::Solutions::ambiguity`), in [0, 1]:
    /// near 0 the fit decides, near 1 it cannot (0: not known).
    pub ambiguity: f64,
}

/// A tag detection as version 1 of `bgbg.Detections` carried it: what a
/// recording of that version holds, read into [`TagDetection`] with its
/// fit unknown (0 px, ambiguity 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TagDetectionV1 {
    /// Tag id.
    pub tag_id: u32,
    /// Tag pose in the camera frame.
    pub pose: WirePose,
    /// Detector decision margin or equivalent confidence.
    pub quality: f64,
}

impl From<TagDetectionV1> for TagDetection {
    fn from(t: TagDetectionV1) -> Self {
        Self {
            tag_id: t.tag_id,
            pose: t.pose,
            quality: t.quality,
            reprojection_px: 0.0,
            ambiguity: 0.0,
        }
    }
}

/// `bgbg.Detections` version 1 (tags without their fit).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionsV1 {
    /// Per-camera frame sequence number.
    pub seq: u64,
    /// Capture stamp, µs.
    pub stamp_us: u64,
    /// Detections of this frame.
    pub tags: Vec<TagDetectionV1>,
}

impl From<DetectionsV1> for Detections {
    fn from(d: DetectionsV1) -> Self {
        Self {
            seq: d.seq,
            stamp_us: d.stamp_us,
            tags: d.tags.into_iter().map(Into::into).collect(),
        }
    }
}

/// `<prefix>/camera/<camera>/detections`: one frame's detections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detections {
    /// Per-camera frame sequence number.
    pub seq: u64,
    /// Capture stamp, µs since the Unix epoch.
    pub stamp_us: u64,
    /// Detections of this frame.
    pub tags: Vec<TagDetection>,
}

impl Message for Detections {
    const KIND: u16 = 6;
    const NAME: &'static str = "bgbg.Detections";
    const STREAM: Stream = Stream::Detections;
    const VERSION: u8 = 2;
    fn decode_older(version: u8, body: &[u8]) -> Result<Self, crate::DecodeError> {
        match version {
            1 => crate::codec::older::<DetectionsV1, Self>(body),
            v => Err(crate::DecodeError::Version(v)),
        }
    }
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        for t in &self.tags {
            t.pose.to_isometry("tag pose")?;
            if t.quality.is_nan() || t.quality < 0.0 {
                return Err(Invalid::OutOfRange("tag quality"));
            }
            if !(t.reprojection_px.is_finite() && t.reprojection_px >= 0.0) {
                return Err(Invalid::OutOfRange("tag reprojection error"));
            }
            if !(0.0..=1.0).contains(&t.ambiguity) {
                return Err(Invalid::OutOfRange("tag ambiguity"));
            }
        }
        Ok(())
    }
}

/// One filtered component pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentPose {
    /// Component id.
    pub id: u16,
    /// Filtered pose in the table frame.
    pub pose: WirePose,
    /// Stamp of the last detection used, µs.
    pub last_seen_us: u64,
    /// Not seen for longer than the staleness limit.
    pub stale: bool,
}

/// `<prefix>/tags/components`: filtered poses of the components.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentPoses {
    /// Per-process sequence number.
    pub seq: u64,
    /// Wall-clock stamp, µs.
    pub stamp_us: u64,
    /// Known components.
    pub components: Vec<ComponentPose>,
}

impl Message for ComponentPoses {
    const KIND: u16 = 7;
    const NAME: &'static str = "bgbg.ComponentPoses";
    const STREAM: Stream = Stream::WorldState;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        for c in &self.components {
            c.pose.to_isometry("component pose")?;
        }
        Ok(())
    }
}

/// Longest [`EStopMsg::by`], bytes.
pub const MAX_ESTOP_BY: usize = 64;

/// `<prefix>/estop`: the cell's e-stop, engaged or reset by an operator
/// (`bgbg estop`). Every `EStopLatch` (the `session` feature) holds the newest one it
/// has seen: a message applies only if its `stamp_us` is not older than the
/// one held, so a delayed reset cannot release a newer engage.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EStopMsg {
    /// Per-sender sequence number.
    pub seq: u64,
    /// When the operator acted, µs since the Unix epoch: the order of e-stop
    /// messages.
    pub stamp_us: u64,
    /// Engaged (`true`) or reset (`false`).
    pub engaged: bool,
    /// Who acted (`user@host`): at most [`MAX_ESTOP_BY`] bytes, printable.
    pub by: String,
}

impl Message for EStopMsg {
    const KIND: u16 = 11;
    const NAME: &'static str = "bgbg.EStop";
    const STREAM: Stream = Stream::Safety;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        if self.by.len() > MAX_ESTOP_BY || self.by.chars().any(char::is_control) {
            return Err(Invalid::NotPrintable("e-stop by"));
        }
        Ok(())
    }
}

/// The JSON reply of a bridge's fault-reset queryable
/// (`<prefix>/arm/<arm>/fault-reset`, [`crate::Keys::arm_fault_reset`]):
/// whether the controller's fault reset succeeded, and what it said.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultResetReply {
    /// The controller reset its fault.
    pub success: bool,
    /// The controller's or the bridge's words on it.
    pub message: String,
}

// --- bgbg.JointTarget (kind 12) ---

/// `<prefix>/arm/<arm>/joint-target`: joints for a bridge that drives its
/// arm in joint space to go to (`bgbg calibrate arm` visits poses with
/// them). While a joint target is fresher than the arm's last hand target
/// the bridge follows it instead of the hand target's inverse kinematics,
/// through the same joint limits, clearance, watchdog and e-stop; the next
/// hand target takes over again (`docs/kinova.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointTarget {
    /// The arm.
    pub arm: u16,
    /// Per-sender sequence number.
    pub seq: u64,
    /// Wall-clock stamp, µs.
    pub stamp_us: u64,
    /// Joint positions to go to, rad, `joint_1` first.
    pub position: Vec<f64>,
}

impl Message for JointTarget {
    const KIND: u16 = 12;
    const NAME: &'static str = "bgbg.JointTarget";
    const STREAM: Stream = Stream::HandTarget;
    fn stamp_us_mut(&mut self) -> &mut u64 {
        &mut self.stamp_us
    }
    fn validate(&self) -> Result<(), Invalid> {
        if self.position.is_empty() || self.position.len() > MAX_JOINTS {
            return Err(Invalid::OutOfRange("joint count"));
        }
        for v in &self.position {
            finite("joint target", *v)?;
        }
        Ok(())
    }
}

// --- end bgbg.JointTarget ---

#[cfg(test)]
mod tests {
    use super::*;
    fn table_pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    #[test]
    fn wire_pose_round_trips_and_rejects_bad_numbers() {
        let p = table_pose(0.3, -0.2, 0.1, 1.2);
        let w = WirePose::from_isometry(&p);
        let back = w.to_isometry("p").expect("valid");
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
        assert_eq!(
            WirePose { x: f64::NAN, ..w }.to_isometry("p"),
            Err(Invalid::NotFinite("p"))
        );
        assert_eq!(
            WirePose { y: 1e6, ..w }.to_isometry("p"),
            Err(Invalid::OutOfRange("p"))
        );
        assert_eq!(
            WirePose { qw: 3.0, ..w }.to_isometry("p"),
            Err(Invalid::NotARotation("p"))
        );
    }

    #[test]
    fn head_angles_round_trip_and_bad_angles_are_refused() {
        let a = HeadAngles {
            seq: 3,
            stamp_us: 1_700_000_000_000_000,
            pan: -1.2,
            tilt: 0.4,
        };
        let bytes = crate::encode(&a).expect("encode");
        assert_eq!(crate::codec::peek_kind(&bytes), Some(HeadAngles::KIND));
        assert_eq!(crate::decode::<HeadAngles>(&bytes).expect("decode"), a);
        // The layout docs/bus.md gives a head driver written without this
        // crate: header, varint seq (< 251: one byte), varint stamp (≥ 2³²:
        // 0xFD and 8 bytes), then pan and tilt as little-endian f64.
        let mut by_hand = b"BG\x01".to_vec();
        by_hand.extend_from_slice(&10u16.to_le_bytes());
        by_hand.push(3);
        by_hand.push(0xFD);
        by_hand.extend_from_slice(&a.stamp_us.to_le_bytes());
        by_hand.extend_from_slice(&a.pan.to_le_bytes());
        by_hand.extend_from_slice(&a.tilt.to_le_bytes());
        assert_eq!(bytes, by_hand);
        for (pan, tilt) in [
            (f64::NAN, 0.0),
            (0.0, f64::INFINITY),
            (7.0, 0.0),
            (0.0, -3.2),
        ] {
            let bad = HeadAngles {
                pan,
                tilt,
                ..a.clone()
            };
            assert!(bad.validate().is_err(), "{pan} {tilt}");
            // Encoding does not judge; the receiving end refuses it.
            let bytes = crate::encode(&bad).expect("encode");
            assert!(crate::decode::<HeadAngles>(&bytes).is_err());
        }
    }

    #[test]
    fn a_frames_pixels_go_on_the_wire_as_they_did_byte_by_byte() {
        use bincode::Options;
        // The frame as it was serialised before its pixels were one run of
        // bytes: a sequence of u8.
        #[derive(Serialize)]
        struct ByteByByte {
            seq: u64,
            stamp_us: u64,
            width: u32,
            height: u32,
            pan_tilt: Option<[f64; 2]>,
            pixels: Vec<u8>,
        }
        let f = Frame {
            seq: 9,
            stamp_us: 1_700_000_000_000_000,
            width: 300,
            height: 2,
            pan_tilt: Some([0.5, -0.25]),
            pixels: (0..600).map(|i| (i % 251) as u8).collect(),
        };
        let old = bincode::DefaultOptions::new()
            .serialize(&ByteByByte {
                seq: f.seq,
                stamp_us: f.stamp_us,
                width: f.width,
                height: f.height,
                pan_tilt: f.pan_tilt,
                pixels: f.pixels.clone(),
            })
            .expect("serialise");
        let bytes = crate::encode(&f).expect("encode");
        assert_eq!(&bytes[5..], &old[..]);
        assert_eq!(crate::decode::<Frame>(&bytes).expect("decode"), f);
    }

    #[test]
    fn an_estop_names_who_in_printable_text_of_at_most_64_bytes() {
        let m = EStopMsg {
            seq: 1,
            stamp_us: 1_700_000_000_000_000,
            engaged: true,
            by: "ops@cell-1".into(),
        };
        let bytes = crate::encode(&m).expect("encode");
        assert_eq!(crate::codec::peek_kind(&bytes), Some(EStopMsg::KIND));
        assert_eq!(crate::decode::<EStopMsg>(&bytes).expect("decode"), m);
        let with = |by: &str| EStopMsg {
            by: by.into(),
            ..m.clone()
        };
        assert!(with(&"x".repeat(MAX_ESTOP_BY)).validate().is_ok());
        assert!(with("").validate().is_ok());
        for bad in [
            "x".repeat(MAX_ESTOP_BY + 1),
            "a\nb".into(),
            "\u{1b}[31m".into(),
        ] {
            let bytes = crate::encode(&with(&bad)).expect("encode");
            assert_eq!(
                crate::decode::<EStopMsg>(&bytes),
                Err(crate::DecodeError::Invalid(Invalid::NotPrintable(
                    "e-stop by"
                ))),
                "{bad:?}"
            );
        }
        let reply: FaultResetReply =
            serde_json::from_str(r#"{"success": false, "message": "no fault"}"#).expect("json");
        assert!(!reply.success);
    }

    #[test]
    fn every_message_kind_is_its_own() {
        let kinds = [
            WorldSnapshot::KIND,
            Progress::KIND,
            SubGoalMsg::KIND,
            HandTarget::KIND,
            HandStateMsg::KIND,
            Detections::KIND,
            ComponentPoses::KIND,
            JointStateMsg::KIND,
            Frame::KIND,
            HeadAngles::KIND,
            EStopMsg::KIND,
            JointTarget::KIND,
        ];
        let unique: std::collections::BTreeSet<u16> = kinds.iter().copied().collect();
        assert_eq!(unique.len(), kinds.len());
    }
}
