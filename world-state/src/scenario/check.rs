//! Checks of a scenario file: every value of the raw file ([`RawFile`]) is
//! checked, and resolved into a [`Scenario`]; the first bad one is reported
//! by its field path (`component[2].size`) with what is wrong with it,
//! including settings that are each valid but cannot work together.

use std::collections::HashSet;

use nalgebra::{Isometry3, Vector3};

use super::defaults::{default_cameras, default_tag_size, default_tags, DEFAULT_CAMERA};
use super::raw::{RawFile, RawPerception, RawWorkspace};
use super::{
    CameraSpec, Disturbance, HeadSweep, PanTiltHead, Perception, PlannerParams, Randomise,
    RuntimeParams, Scenario, ScenarioError, SimParams, TagSpec, MAX_FRAME_PIXELS,
};
use crate::feature::table_pose;
use crate::model::{ArmId, ArmMount, ArmSpec, ComponentId, ComponentSpec};
use crate::workspace::{Reach, Workspace};

/// The arm models a mount may name.
pub const ARM_MODELS: &[&str] = &["gen3-robotiq-2f85"];

/// Checks values of one scenario text, naming it (`origin`) and the
/// offending field in its errors.
pub(super) struct Checker<'a> {
    pub(super) origin: &'a str,
}

impl Checker<'_> {
    pub(super) fn fail(
        &self,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> ScenarioError {
        ScenarioError::Invalid {
            origin: self.origin.to_owned(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub(super) fn finite(&self, field: &str, values: &[f64]) -> Result<(), ScenarioError> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(self.fail(field, "must contain only finite numbers"))
        }
    }

    pub(super) fn positive(&self, field: &str, value: f64) -> Result<(), ScenarioError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.fail(field, format!("must be a positive number (got {value})")))
        }
    }

    fn non_negative(&self, field: &str, value: f64) -> Result<(), ScenarioError> {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err(self.fail(
                field,
                format!("must be a non-negative number (got {value})"),
            ))
        }
    }

    fn pose(&self, field: &str, p: [f64; 4]) -> Result<Isometry3<f64>, ScenarioError> {
        self.finite(field, &p)?;
        Ok(table_pose(p[0], p[1], p[2], p[3].to_radians()))
    }

    /// `[x, y, z, yaw]` (a base standing upright) or `[x, y, z, roll,
    /// pitch, yaw]` (fixed axes, `Rz(yaw) Ry(pitch) Rx(roll)`, as URDF
    /// writes an origin), angles in degrees.
    pub(super) fn mount_base(
        &self,
        field: &str,
        p: &[f64],
    ) -> Result<Isometry3<f64>, ScenarioError> {
        self.finite(field, p)?;
        match *p {
            [x, y, z, yaw] => Ok(table_pose(x, y, z, yaw.to_radians())),
            [x, y, z, roll, pitch, yaw] => Ok(Isometry3::from_parts(
                nalgebra::Translation3::new(x, y, z),
                nalgebra::UnitQuaternion::from_euler_angles(
                    roll.to_radians(),
                    pitch.to_radians(),
                    yaw.to_radians(),
                ),
            )),
            _ => Err(self.fail(
                field,
                format!(
                    "has {} values: give [x, y, z, yaw] or [x, y, z, roll, pitch, yaw]",
                    p.len()
                ),
            )),
        }
    }

    fn workspace(&self, field: &str, raw: &RawWorkspace) -> Result<Workspace, ScenarioError> {
        let reach = match (raw.reach_base, raw.reach_radius) {
            (Some(base), Some(radius)) => Some(Reach {
                base: Vector3::from(base),
                radius,
            }),
            (None, None) => None,
            _ => return Err(self.fail(field, "needs both reach_base and reach_radius, or neither")),
        };
        let ws = Workspace {
            min: Vector3::from(raw.min),
            max: Vector3::from(raw.max),
            reach,
        };
        ws.validate().map_err(|e| self.fail(field, e.to_string()))?;
        Ok(ws)
    }

    fn planner(&self, p: &PlannerParams) -> Result<(), ScenarioError> {
        self.positive("planner.step_size", p.step_size)?;
        if p.step_size >= 0.5 {
            // 2 t_s ≥ 1 overshoots the quadratic goal loss (eq:goal) and diverges.
            return Err(self.fail("planner.step_size", "must be below 0.5 (2 t_s < 1)"));
        }
        self.positive("planner.contact_threshold", p.contact_threshold)?;
        self.positive("planner.goal_threshold", p.goal_threshold)?;
        self.positive("planner.release_threshold", p.release_threshold)?;
        if p.release_threshold > p.goal_threshold {
            return Err(self.fail(
                "planner.release_threshold",
                "must not exceed planner.goal_threshold",
            ));
        }
        if !(p.reopen_threshold.is_finite() && p.reopen_threshold >= p.goal_threshold) {
            return Err(self.fail(
                "planner.reopen_threshold",
                "must be finite and at least planner.goal_threshold",
            ));
        }
        self.non_negative("planner.pregrasp_height", p.pregrasp_height)?;
        self.positive("planner.pregrasp_switch", p.pregrasp_switch)?;
        self.non_negative("planner.preplace_height", p.preplace_height)?;
        self.positive("planner.preplace_switch", p.preplace_switch)?;
        self.positive("planner.contact_scale", p.contact_scale)?;
        self.positive("planner.barrier_weight", p.barrier_weight)?;
        self.positive("planner.max_translation", p.max_translation)?;
        self.positive("planner.max_rotation", p.max_rotation)?;
        self.non_negative("planner.workspace_margin", p.workspace_margin)?;
        self.non_negative("planner.handover_tolerance", p.handover_tolerance)?;
        if p.stall_ticks == 0 {
            return Err(self.fail("planner.stall_ticks", "must be at least 1"));
        }
        if !(p.repeat_cost.is_finite() && p.repeat_cost >= 1.0) {
            return Err(self.fail("planner.repeat_cost", "must be finite and at least 1"));
        }
        Ok(())
    }

    fn sim(&self, s: &SimParams) -> Result<(), ScenarioError> {
        self.finite("sim.table_height", &[s.table_height])?;
        self.non_negative("sim.contact_slop", s.contact_slop)?;
        self.positive("sim.substep_length", s.substep_length)?;
        self.positive("sim.grasp_threshold", s.grasp_threshold)?;
        self.non_negative("sim.grasp_yaw_tolerance_deg", s.grasp_yaw_tolerance_deg)?;
        if s.grasp_yaw_tolerance_deg > 45.0 {
            return Err(self.fail(
                "sim.grasp_yaw_tolerance_deg",
                "must not exceed 45 (a gripper does not turn a part further into line)",
            ));
        }
        self.positive("sim.slip_distance", s.slip_distance)?;
        if !(1..=4).contains(&s.render_supersample) {
            return Err(self.fail("sim.render_supersample", "must be 1 to 4"));
        }
        if !s.hand_size.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(self.fail("sim.hand_size", "must be three positive numbers"));
        }
        self.non_negative("sim.hand_clearance", s.hand_clearance)
    }

    /// With gravity, every goal must rest on the table or on other goals:
    /// a part released at a goal in the air would fall.
    pub(super) fn goals_supported(
        &self,
        s: &SimParams,
        components: &[ComponentSpec],
    ) -> Result<(), ScenarioError> {
        if !s.gravity {
            return Ok(());
        }
        let supports = crate::support::goal_supports(components, s.contact_slop);
        for (c, under) in components.iter().zip(&supports) {
            let bottom = c.goal.translation.vector.z - c.half_extents().z;
            let gap = bottom - s.table_height;
            if under.is_empty() && gap.abs() > s.contact_slop {
                return Err(self.fail(
                    format!("component[{}].goal", c.id.0),
                    format!(
                        "(`{}`) has its bottom {gap:.4} m from the table and rests on no other \
                         goal: with sim.gravity a part released there would fall",
                        c.name
                    ),
                ));
            }
        }
        Ok(())
    }

    fn runtime(&self, r: &RuntimeParams) -> Result<(), ScenarioError> {
        self.positive("runtime.tick_hz", r.tick_hz)?;
        self.positive("runtime.snapshot_hz", r.snapshot_hz)?;
        self.positive("runtime.control_hz", r.control_hz)?;
        self.positive("runtime.camera_hz", r.camera_hz)?;
        self.positive("runtime.max_speed", r.max_speed)?;
        self.positive("runtime.max_accel", r.max_accel)?;
        self.positive("runtime.max_yaw_rate", r.max_yaw_rate)?;
        for (field, v) in [
            ("runtime.peer_stale_ms", r.peer_stale_ms),
            ("runtime.input_stale_ms", r.input_stale_ms),
            ("runtime.perception_stale_ms", r.perception_stale_ms),
            ("runtime.watchdog_ms", r.watchdog_ms),
        ] {
            if v == 0 {
                return Err(self.fail(field, "must be at least 1"));
            }
        }
        Ok(())
    }

    /// Settings that are each valid but cannot work together; the error names both fields.
    fn together(
        &self,
        p: &PlannerParams,
        s: &SimParams,
        r: &RuntimeParams,
    ) -> Result<(), ScenarioError> {
        if p.contact_threshold > s.grasp_threshold {
            // The planner closes the gripper at P = 1 (eq:contact_dynamics) and waits in the
            // grasp phase; a simulator that grants grasps only closer would never grant it.
            return Err(self.fail(
                "planner.contact_threshold",
                format!(
                    "({}) must not exceed sim.grasp_threshold ({}): the planner would close the \
                     gripper where the simulator grants no grasp, and wait there",
                    p.contact_threshold, s.grasp_threshold
                ),
            ));
        }
        // Each staleness limit must outlast the period of the stream it watches, or every
        // input would count as stale between two messages.
        for (field, limit_ms, rate_field, hz) in [
            (
                "runtime.watchdog_ms",
                r.watchdog_ms,
                "runtime.tick_hz",
                r.tick_hz,
            ),
            (
                "runtime.peer_stale_ms",
                r.peer_stale_ms,
                "runtime.tick_hz",
                r.tick_hz,
            ),
            (
                "runtime.input_stale_ms",
                r.input_stale_ms,
                "runtime.snapshot_hz",
                r.snapshot_hz,
            ),
            (
                "runtime.perception_stale_ms",
                r.perception_stale_ms,
                "runtime.camera_hz",
                r.camera_hz,
            ),
        ] {
            let period_ms = 1000.0 / hz;
            // Limits are whole milliseconds; the cast is exact for any sane value.
            #[allow(clippy::cast_precision_loss)]
            let limit = limit_ms as f64;
            if limit <= period_ms {
                return Err(self.fail(
                    field,
                    format!(
                        "({limit_ms} ms) must be longer than one period of {rate_field} \
                         ({period_ms:.1} ms at {hz} Hz): every message would be stale before the next"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn perception(
        &self,
        raw: &RawPerception,
        components: &[ComponentSpec],
        randomise: &Randomise,
    ) -> Result<Perception, ScenarioError> {
        let n = &raw.noise;
        self.non_negative("perception.noise.position_m", n.position_m)?;
        self.non_negative("perception.noise.yaw_deg", n.yaw_deg)?;
        if !(0.0..1.0).contains(&n.dropout) {
            return Err(self.fail("perception.noise.dropout", "must be in [0, 1)"));
        }
        let mut cameras = Vec::new();
        for (i, c) in raw.camera.iter().enumerate() {
            let field = format!("perception.camera[{i}]");
            let ok = !c.name.is_empty()
                && c.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_');
            if !ok {
                return Err(self.fail(
                    format!("{field}.name"),
                    "must be non-empty ASCII letters, digits, '-' or '_'",
                ));
            }
            let (pose, head) = match (&c.pose, &c.head) {
                (Some(pose), None) => (self.mount_base(&format!("{field}.pose"), pose)?, None),
                (None, Some(h)) => {
                    let base = self.mount_base(&format!("{field}.head.base"), &h.base)?;
                    let camera_in_tilt = self
                        .mount_base(&format!("{field}.head.camera_in_tilt"), &h.camera_in_tilt)?;
                    self.finite(&format!("{field}.head"), &[h.pan_deg, h.tilt_deg])?;
                    if h.pan_deg.abs() > 360.0 || h.tilt_deg.abs() > 180.0 {
                        return Err(self.fail(
                            format!("{field}.head"),
                            "pan_deg must be within ±360 and tilt_deg within ±180",
                        ));
                    }
                    let sweep = match &h.sweep {
                        None => None,
                        Some(sw) => {
                            let at = format!("{field}.head.sweep");
                            self.finite(&at, &[sw.pan_deg, sw.tilt_deg, sw.period_s])?;
                            let ok = (0.0..=180.0).contains(&sw.pan_deg)
                                && (0.0..=90.0).contains(&sw.tilt_deg)
                                && h.pan_deg.abs() + sw.pan_deg <= 360.0
                                && h.tilt_deg.abs() + sw.tilt_deg <= 180.0
                                && sw.period_s >= 0.1;
                            if !ok {
                                return Err(self.fail(
                                    at,
                                    "pan_deg within 0..=180 and tilt_deg within 0..=90 (the \
                                     swept angles staying within ±360 and ±180), period_s at \
                                     least 0.1",
                                ));
                            }
                            Some(HeadSweep {
                                pan_amplitude: sw.pan_deg.to_radians(),
                                tilt_amplitude: sw.tilt_deg.to_radians(),
                                period_s: sw.period_s,
                            })
                        }
                    };
                    let head = PanTiltHead {
                        base,
                        camera_in_tilt,
                        pan: h.pan_deg.to_radians(),
                        tilt: h.tilt_deg.to_radians(),
                        sweep,
                    };
                    (head.camera_in_table(head.pan, head.tilt), Some(head))
                }
                (Some(_), Some(_)) => {
                    return Err(self.fail(
                        format!("{field}.pose"),
                        "a camera on a head has no fixed pose: give `pose` or `[head]`, not both",
                    ));
                }
                (None, None) => {
                    return Err(self.fail(format!("{field}.pose"), "missing (or give a `[head]`)"));
                }
            };
            let (width, height) = (
                c.width.unwrap_or(DEFAULT_CAMERA.0),
                c.height.unwrap_or(DEFAULT_CAMERA.1),
            );
            let hfov_deg = c.hfov_deg.unwrap_or(DEFAULT_CAMERA.2);
            // A mono8 frame must fit the bus's 1 MiB payload bound (its
            // 5-byte header and a few bytes of fields included).
            if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_FRAME_PIXELS
            {
                return Err(self.fail(
                    format!("{field}.width"),
                    format!(
                        "{width}×{height}: a frame must have 1 to {MAX_FRAME_PIXELS} pixels \
                         (a mono8 frame on the bus is at most 1 MiB; 1280×800 fits)"
                    ),
                ));
            }
            if !(hfov_deg.is_finite() && hfov_deg > 1.0 && hfov_deg < 170.0) {
                return Err(self.fail(format!("{field}.hfov_deg"), "must be in (1, 170)"));
            }
            if c.intrinsics
                .as_ref()
                .is_some_and(|p| p.as_os_str().is_empty())
            {
                return Err(self.fail(format!("{field}.intrinsics"), "must name a file"));
            }
            cameras.push(CameraSpec {
                name: c.name.clone(),
                width,
                height,
                hfov_deg,
                intrinsics: c.intrinsics.clone(),
                head,
                pose,
            });
        }
        if cameras.is_empty() {
            cameras = default_cameras(components, randomise);
        }
        let mut tags = Vec::new();
        let mut ids = HashSet::new();
        for (i, t) in raw.tag.iter().enumerate() {
            let field = format!("perception.tag[{i}]");
            let Some(c) = components.iter().find(|c| c.name == t.component) else {
                return Err(self.fail(
                    format!("{field}.component"),
                    format!("names no component: `{}`", t.component),
                ));
            };
            if !ids.insert(t.id) {
                return Err(self.fail(
                    format!("{field}.id"),
                    format!("tag id {} is used twice", t.id),
                ));
            }
            let size = match t.size {
                Some(s) => {
                    self.positive(&format!("{field}.size"), s)?;
                    s
                }
                None => default_tag_size(c),
            };
            tags.push(TagSpec {
                id: t.id,
                component: c.id,
                offset: self.pose(&format!("{field}.offset"), t.offset)?,
                size,
            });
        }
        if tags.is_empty() {
            tags = default_tags(components);
        }
        Ok(Perception {
            cameras,
            tags,
            noise: raw.noise,
        })
    }

    fn randomise(&self, r: &Randomise) -> Result<(), ScenarioError> {
        self.non_negative("randomise.offset_x", r.offset_x)?;
        self.non_negative("randomise.offset_y", r.offset_y)?;
        self.non_negative("randomise.yaw_deg", r.yaw_deg)?;
        if r.yaw_deg > 180.0 {
            return Err(self.fail("randomise.yaw_deg", "must be at most 180"));
        }
        if r.max_tries == 0 {
            return Err(self.fail("randomise.max_tries", "must be at least 1"));
        }
        Ok(())
    }
}

/// Check every value of a raw scenario file and resolve it into a
/// [`Scenario`]: poses from `[x, y, z, yaw_deg]`, names to ids, defaults
/// for the cameras and tags it leaves out. The first bad value is the
/// error, named by its field path.
///
/// # Errors
/// [`ScenarioError::Invalid`].
pub(super) fn resolve(raw: RawFile, origin: &str) -> Result<Scenario, ScenarioError> {
    let ck = Checker { origin };
    if raw.scenario.name.trim().is_empty() {
        return Err(ck.fail("scenario.name", "must not be empty"));
    }
    if raw.scenario.steps == 0 {
        return Err(ck.fail("scenario.steps", "must be at least 1"));
    }
    ck.planner(&raw.planner)?;
    ck.sim(&raw.sim)?;
    ck.randomise(&raw.randomise)?;

    if raw.component.is_empty() {
        return Err(ck.fail("component", "at least one [[component]] is required"));
    }
    if raw.component.len() > usize::from(u16::MAX) {
        return Err(ck.fail("component", "too many components"));
    }
    let mut names = HashSet::new();
    let mut components = Vec::with_capacity(raw.component.len());
    for (i, c) in raw.component.iter().enumerate() {
        let field = |f: &str| format!("component[{i}].{f}");
        if c.name.trim().is_empty() {
            return Err(ck.fail(field("name"), "must not be empty"));
        }
        if !names.insert(c.name.clone()) {
            return Err(ck.fail(field("name"), format!("`{}` is used twice", c.name)));
        }
        for (axis, v) in c.size.iter().enumerate() {
            if !(v.is_finite() && *v > 0.0) {
                return Err(ck.fail(
                    field("size"),
                    format!("must be three positive numbers (entry {axis} is {v})"),
                ));
            }
        }
        let goal = ck.pose(&field("goal"), c.goal)?;
        let start = c.start.map(|s| ck.pose(&field("start"), s)).transpose()?;
        components.push(ComponentSpec {
            id: ComponentId(u16::try_from(i).map_err(|_| ck.fail("component", "too many"))?),
            name: c.name.clone(),
            kind: c.kind,
            size: Vector3::from(c.size),
            goal,
            start,
        });
    }

    if raw.arm.is_empty() {
        return Err(ck.fail("arm", "at least one [[arm]] is required"));
    }
    let mut arm_names = HashSet::new();
    let mut arms = Vec::with_capacity(raw.arm.len());
    for (i, a) in raw.arm.iter().enumerate() {
        let field = |f: &str| format!("arm[{i}].{f}");
        let name_ok = !a.name.is_empty()
            && a.name
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_');
        if !name_ok {
            // Arm names become zenoh key segments: keep them plain.
            return Err(ck.fail(
                field("name"),
                "must be non-empty ASCII letters, digits, '-' or '_'",
            ));
        }
        if !arm_names.insert(a.name.clone()) {
            return Err(ck.fail(field("name"), format!("`{}` is used twice", a.name)));
        }
        let home = ck.pose(&field("home"), a.home)?;
        let workspace = ck.workspace(&field("workspace"), &a.workspace)?;
        let reachable = match &a.reachable {
            Some(r) => ck.workspace(&field("reachable"), r)?,
            None => workspace,
        };
        if !workspace.contains(&home.translation.vector, 0.0) {
            return Err(ck.fail(field("home"), "must lie inside the arm's workspace"));
        }
        let mount = match &a.mount {
            None => None,
            Some(m) => {
                if !ARM_MODELS.contains(&m.model.as_str()) {
                    return Err(ck.fail(
                        field("mount.model"),
                        format!(
                            "names no known arm model: `{}` (known: {})",
                            m.model,
                            ARM_MODELS.join(", ")
                        ),
                    ));
                }
                Some(ArmMount {
                    model: m.model.clone(),
                    base: ck.mount_base(&field("mount.base"), &m.base)?,
                    // Resolved with the calibration, after the tags.
                    tool_tag: None,
                })
            }
        };
        arms.push(ArmSpec {
            id: ArmId(u16::try_from(i).map_err(|_| ck.fail("arm", "too many"))?),
            name: a.name.clone(),
            home,
            workspace,
            reachable,
            mount,
        });
    }

    let mut disturbances = Vec::with_capacity(raw.disturbance.len());
    for (i, d) in raw.disturbance.iter().enumerate() {
        let field = |f: &str| format!("disturbance[{i}].{f}");
        let Some(spec) = components.iter().find(|c| c.name == d.component) else {
            return Err(ck.fail(
                field("component"),
                format!("names no component: `{}`", d.component),
            ));
        };
        if d.step >= raw.scenario.steps {
            return Err(ck.fail(field("step"), "must be below scenario.steps"));
        }
        disturbances.push(Disturbance {
            step: d.step,
            component: spec.id,
            pose: ck.pose(&field("pose"), d.pose)?,
        });
    }
    disturbances.sort_by_key(|d| d.step);
    ck.runtime(&raw.runtime)?;
    ck.together(&raw.planner, &raw.sim, &raw.runtime)?;
    ck.goals_supported(&raw.sim, &components)?;
    let perception = ck.perception(&raw.perception, &components, &raw.randomise)?;
    for (i, (arm, raw_arm)) in arms.iter_mut().zip(&raw.arm).enumerate() {
        let (Some(mount), Some(tool)) = (
            arm.mount.as_mut(),
            raw_arm.mount.as_ref().and_then(|m| m.tool_tag.as_ref()),
        ) else {
            continue;
        };
        mount.tool_tag =
            Some(ck.tool_tag(&format!("arm[{i}].mount.tool_tag"), tool, &perception.tags)?);
    }
    let calibration = ck.calibration(
        &raw.calibration,
        &perception.tags,
        &arms,
        raw.sim.table_height,
    )?;

    Ok(Scenario {
        name: raw.scenario.name,
        description: raw.scenario.description,
        steps: raw.scenario.steps,
        planner: raw.planner,
        sim: raw.sim,
        randomise: raw.randomise,
        components,
        arms,
        disturbances,
        runtime: raw.runtime,
        perception,
        calibration,
    })
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use crate::scenario::fixture::{field_of, MINIMAL};
    use crate::scenario::{Scenario, MAX_FRAME_PIXELS};

    #[test]
    fn bad_values_are_rejected_with_the_field_named() {
        assert_eq!(
            field_of(&MINIMAL.replace("[0.5, 0.042", "[-0.5, 0.042")),
            "component[0].size"
        );
        assert_eq!(
            field_of(&MINIMAL.replace("steps = 10", "steps = 0")),
            "scenario.steps"
        );
        assert_eq!(
            field_of(&MINIMAL.replace("max = [1.0, 1.0, 0.6]", "max = [1.0, -2.0, 0.6]")),
            "arm[0].workspace"
        );
        assert_eq!(
            field_of(&MINIMAL.replace("home = [0.0, 0.0, 0.3", "home = [5.0, 0.0, 0.3")),
            "arm[0].home"
        );
        assert_eq!(
            field_of(&format!("{MINIMAL}\n[planner]\nstep_size = 0.7\n")),
            "planner.step_size"
        );
        assert_eq!(
            field_of(&format!(
                "{MINIMAL}\n[[disturbance]]\nstep = 3\ncomponent = \"nope\"\npose = [0.0, 0.0, 0.0, 0.0]\n"
            )),
            "disturbance[0].component"
        );
    }

    #[test]
    fn with_gravity_a_goal_must_rest_on_the_table_or_on_other_goals() {
        let square = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/square.toml"),
        )
        .expect("square.toml");
        // The square's beams float 2 cm over the table: fine without
        // gravity, refused with it, from the file or from the override.
        let s = Scenario::parse(&square, "square").expect("valid without gravity");
        let e = s
            .clone()
            .with_table_physics(true, false)
            .expect_err("floating goals");
        assert_eq!(e.field(), Some("component[0].goal"), "{e}");
        assert!(e.to_string().contains("beam1"), "{e}");
        assert_eq!(
            field_of(&format!("{square}\n[sim]\ngravity = true\n")),
            "component[0].goal"
        );
        // The hand collider alone needs nothing of the goals.
        assert!(s.with_table_physics(false, true).is_ok());
        // Goals on the table: accepted (pins on beam ends: support.rs).
        let stacked = format!("{MINIMAL}\n[sim]\ngravity = true\n");
        assert!(Scenario::parse(&stacked, "<test>").is_ok(), "{stacked}");
        assert_eq!(
            field_of(&format!("{MINIMAL}\n[sim]\nhand_size = [0.1, 0.0, 0.1]\n")),
            "sim.hand_size"
        );
        for bad in ["-1.0", "46.0", "nan"] {
            assert_eq!(
                field_of(&format!(
                    "{MINIMAL}\n[sim]\ngrasp_yaw_tolerance_deg = {bad}\n"
                )),
                "sim.grasp_yaw_tolerance_deg",
                "{bad}"
            );
        }
        let tolerant = format!("{MINIMAL}\n[sim]\ngrasp_yaw_tolerance_deg = 5.0\n");
        assert!(Scenario::parse(&tolerant, "<test>").is_ok());
    }

    #[test]
    fn a_repeat_cost_below_one_or_not_finite_is_rejected() {
        for bad in ["0.5", "nan", "inf", "-2.0"] {
            assert_eq!(
                field_of(&format!("{MINIMAL}\n[planner]\nrepeat_cost = {bad}\n")),
                "planner.repeat_cost",
                "{bad}"
            );
        }
        for good in ["1.0", "4.0"] {
            let text = format!("{MINIMAL}\n[planner]\nrepeat_cost = {good}\n");
            assert!(Scenario::parse(&text, "<test>").is_ok(), "{good}");
        }
    }

    #[test]
    fn settings_that_cannot_work_together_are_rejected_naming_both_fields() {
        let err = |extra: &str| {
            Scenario::parse(&format!("{MINIMAL}\n{extra}"), "<test>")
                .expect_err("incompatible settings")
                .to_string()
        };
        // The planner would close where the simulator grants no grasp.
        let e = err("[planner]\ncontact_threshold = 2e-4\n[sim]\ngrasp_threshold = 1e-4\n");
        assert!(
            e.contains("planner.contact_threshold") && e.contains("sim.grasp_threshold"),
            "{e}"
        );
        // Equal thresholds work together, and so does a tighter planner.
        for planner in ["1e-4", "5e-5"] {
            let ok = format!(
                "{MINIMAL}\n[planner]\ncontact_threshold = {planner}\n[sim]\ngrasp_threshold = 1e-4\n"
            );
            assert!(Scenario::parse(&ok, "<test>").is_ok(), "{planner}");
        }
        // A watchdog shorter than the interval between targets halts the hand between any two.
        let e = err("[runtime]\ntick_hz = 5.0\nwatchdog_ms = 150\n");
        assert!(
            e.contains("runtime.watchdog_ms") && e.contains("runtime.tick_hz"),
            "{e}"
        );
        let e = err("[runtime]\ncamera_hz = 0.5\n");
        assert!(
            e.contains("runtime.perception_stale_ms") && e.contains("runtime.camera_hz"),
            "{e}"
        );
    }

    #[test]
    fn an_arm_mount_names_a_known_model_and_a_finite_base() {
        let mounted = MINIMAL.replace(
            "[arm.workspace]",
            "[arm.mount]\nmodel = \"gen3-robotiq-2f85\"\nbase = [-0.7, 0.0, 0.3, 90.0]\n[arm.workspace]",
        );
        let s = Scenario::parse(&mounted, "<test>").expect("valid");
        let mount = s.arms[0].mount.as_ref().expect("mount");
        assert_eq!(mount.model, "gen3-robotiq-2f85");
        assert!((mount.base.translation.vector.x + 0.7).abs() < 1e-12);
        assert_eq!(
            Scenario::parse(MINIMAL, "<test>").expect("valid").arms[0].mount,
            None
        );
        assert_eq!(
            field_of(&mounted.replace("gen3-robotiq-2f85", "ur5")),
            "arm[0].mount.model"
        );
        assert_eq!(
            field_of(&mounted.replace("[-0.7, 0.0, 0.3, 90.0]", "[nan, 0.0, 0.3, 90.0]")),
            "arm[0].mount.base"
        );
        assert_eq!(
            field_of(&mounted.replace("[-0.7, 0.0, 0.3, 90.0]", "[-0.7, 0.0, 0.3]")),
            "arm[0].mount.base"
        );
        // Six values: roll, pitch, yaw. A base on its side, pointing at -x.
        let sideways = Scenario::parse(
            &mounted.replace(
                "[-0.7, 0.0, 0.3, 90.0]",
                "[-0.7, 0.0, 0.3, 0.0, -90.0, 0.0]",
            ),
            "<test>",
        )
        .expect("valid");
        let base = sideways.arms[0].mount.as_ref().expect("mount").base;
        let z = base.rotation * Vector3::z();
        assert!((z - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12, "{z}");
    }

    #[test]
    fn a_bad_tag_size_or_a_frame_too_big_for_the_bus_is_refused() {
        let with = |size: &str| {
            format!(
                "{MINIMAL}\n[[perception.tag]]\nid = 4\ncomponent = \"b\"\noffset = [0.1, 0.0, 0.021, 0.0]\n{size}"
            )
        };
        let s = Scenario::parse(&with("size = 0.03\n"), "<test>").expect("parses");
        assert_eq!(s.perception.tags[0].size, 0.03);
        assert_eq!(field_of(&with("size = 0.0\n")), "perception.tag[0].size");
        assert_eq!(field_of(&with("size = nan\n")), "perception.tag[0].size");
        let camera = |w: u32, h: u32| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\npose = [0, 0, 1.5, 180, 0, 0]\nwidth = {w}\nheight = {h}\n")
        };
        assert!(Scenario::parse(&camera(1280, 800), "<test>").is_ok());
        assert_eq!(field_of(&camera(1920, 1080)), "perception.camera[0].width");
        assert_eq!(field_of(&camera(0, 720)), "perception.camera[0].width");
        // The largest frame the scenario allows does travel on the bus.
        let frame = bus::Frame {
            seq: u64::MAX,
            stamp_us: u64::MAX,
            width: 1,
            height: u32::try_from(MAX_FRAME_PIXELS).expect("fits"),
            pan_tilt: Some([1.0, 1.0]),
            pixels: vec![7; usize::try_from(MAX_FRAME_PIXELS).expect("fits")],
        };
        let bytes = bus::encode(&frame).expect("fits the bound");
        assert_eq!(bus::decode::<bus::Frame>(&bytes).expect("decodes"), frame);
    }

    #[test]
    fn a_camera_has_a_pose_or_a_head_within_its_angles_not_both() {
        let head = "[perception.camera.head]\nbase = [0.1, 0.2, 1.4, 0, 0, 90]\ncamera_in_tilt = [0.0, 0.0, 0.05, 180, 0, 0]\npan_deg = 20\ntilt_deg = -10\n";
        let with = |pose: &str, head: &str| {
            format!("{MINIMAL}\n[[perception.camera]]\nname = \"c\"\n{pose}{head}")
        };
        assert!(Scenario::parse(&with("", head), "<test>").is_ok());
        let pose = "pose = [0, 0, 1.5, 180, 0, 0]\n";
        assert_eq!(field_of(&with(pose, head)), "perception.camera[0].pose");
        assert_eq!(field_of(&with("", "")), "perception.camera[0].pose");
        assert_eq!(
            field_of(&with("", &head.replace("tilt_deg = -10", "tilt_deg = 190"))),
            "perception.camera[0].head"
        );
        assert_eq!(
            field_of(&with("", &head.replace("pan_deg = 20", "pan_deg = nan"))),
            "perception.camera[0].head"
        );
        let sweeping = format!(
            "{head}[perception.camera.head.sweep]\npan_deg = 6\ntilt_deg = 2\nperiod_s = 8\n"
        );
        assert!(Scenario::parse(&with("", &sweeping), "<test>").is_ok());
        for bad in [
            "pan_deg = -1",
            "period_s = 0",
            "tilt_deg = 91",
            "pan_deg = nan",
        ] {
            let key = bad.split(' ').next().unwrap_or_default();
            let line = sweeping
                .lines()
                .filter(|l| !l.starts_with(key))
                .collect::<Vec<_>>()
                .join("\n");
            assert_eq!(
                field_of(&with("", &format!("{line}\n{bad}\n"))),
                "perception.camera[0].head.sweep",
                "{bad}"
            );
        }
    }
}
