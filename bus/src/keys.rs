//! Key expressions of a cell: the one place that spells them. They are a
//! public interface (users read them with `z_sub` and Python); see
//! `docs/bus.md`.

use thiserror::Error;

/// Default key prefix of a cell.
pub const DEFAULT_PREFIX: &str = "bgbg";

/// Why a prefix or name cannot be a key segment.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum KeyError {
    /// Empty, or a character outside `[A-Za-z0-9_-]` (and `/` between
    /// segments of a prefix).
    #[error("`{0}` is not a valid key segment: use ASCII letters, digits, '-' or '_'")]
    BadSegment(String),
}

fn valid_segment(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// What kind of process a liveliness token or status queryable belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// An agent-arm planner.
    Arm,
    /// The world-state process.
    WorldState,
    /// The tag filter.
    TagFilter,
    /// An arm bridge (kinova-bridge).
    Bridge,
    /// The simulated world.
    Sim,
    /// The launcher / supervisor.
    Launch,
    /// A tool (`bgbg spy`, benchmarks).
    Tool,
    /// A camera process (`tag-filter camera`), named after its camera.
    Camera,
}

impl Role {
    /// The key segment of the role.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Arm => "arm",
            Self::WorldState => "world-state",
            Self::TagFilter => "tag-filter",
            Self::Bridge => "bridge",
            Self::Sim => "sim",
            Self::Launch => "launch",
            Self::Tool => "tool",
            Self::Camera => "camera",
        }
    }
}

/// The key expressions of one cell, under one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Default for Keys {
    fn default() -> Self {
        Self {
            prefix: DEFAULT_PREFIX.to_owned(),
        }
    }
}

impl Keys {
    /// Keys under `prefix` (one or more segments separated by `/`).
    ///
    /// # Errors
    /// [`KeyError::BadSegment`] for an empty or non-plain segment.
    pub fn new(prefix: &str) -> Result<Self, KeyError> {
        if prefix.split('/').all(valid_segment) {
            Ok(Self {
                prefix: prefix.to_owned(),
            })
        } else {
            Err(KeyError::BadSegment(prefix.to_owned()))
        }
    }

    /// Check a name used as a key segment (arm or camera names).
    ///
    /// # Errors
    /// [`KeyError::BadSegment`].
    pub fn check_name(name: &str) -> Result<(), KeyError> {
        if valid_segment(name) {
            Ok(())
        } else {
            Err(KeyError::BadSegment(name.to_owned()))
        }
    }

    /// The prefix.
    #[must_use]
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Everything of the cell: `<prefix>/**`.
    #[must_use]
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }

    /// `<prefix>/world/snapshot`: the consistent component picture.
    #[must_use]
    pub fn world_snapshot(&self) -> String {
        format!("{}/world/snapshot", self.prefix)
    }

    /// `<prefix>/world/progress`: assembly progress.
    #[must_use]
    pub fn world_progress(&self) -> String {
        format!("{}/world/progress", self.prefix)
    }

    /// `<prefix>/arm/<arm>/subgoal`.
    #[must_use]
    pub fn arm_subgoal(&self, arm: &str) -> String {
        format!("{}/arm/{arm}/subgoal", self.prefix)
    }

    /// `<prefix>/arm/*/subgoal`: every arm's sub-goal.
    #[must_use]
    pub fn all_subgoals(&self) -> String {
        format!("{}/arm/*/subgoal", self.prefix)
    }

    /// `<prefix>/arm/<arm>/target`: hand target for the bridge.
    #[must_use]
    pub fn arm_target(&self, arm: &str) -> String {
        format!("{}/arm/{arm}/target", self.prefix)
    }

    /// `<prefix>/arm/*/target`: every arm's hand target.
    #[must_use]
    pub fn all_targets(&self) -> String {
        format!("{}/arm/*/target", self.prefix)
    }

    /// `<prefix>/arm/<arm>/state`: measured hand state from the bridge.
    #[must_use]
    pub fn arm_state(&self, arm: &str) -> String {
        format!("{}/arm/{arm}/state", self.prefix)
    }

    /// `<prefix>/arm/*/state`: every arm's measured state.
    #[must_use]
    pub fn all_arm_states(&self) -> String {
        format!("{}/arm/*/state", self.prefix)
    }

    /// `<prefix>/arm/<arm>/joints`: the joints of an arm driven in joint
    /// space, from its bridge (for the other bridges' clearance checks).
    #[must_use]
    pub fn arm_joints(&self, arm: &str) -> String {
        format!("{}/arm/{arm}/joints", self.prefix)
    }

    /// `<prefix>/arm/*/joints`: every arm's joints.
    #[must_use]
    pub fn all_arm_joints(&self) -> String {
        format!("{}/arm/*/joints", self.prefix)
    }

    /// `<prefix>/arm/<arm>/joint-target`: joints for the arm's bridge to
    /// go to ([`crate::JointTarget`]; `bgbg calibrate arm`).
    #[must_use]
    pub fn arm_joint_target(&self, arm: &str) -> String {
        format!("{}/arm/{arm}/joint-target", self.prefix)
    }

    /// `<prefix>/camera/<camera>/image`: grey camera frames.
    #[must_use]
    pub fn camera_image(&self, camera: &str) -> String {
        format!("{}/camera/{camera}/image", self.prefix)
    }

    /// `<prefix>/camera/<camera>/head`: the camera's pan/tilt head angles.
    #[must_use]
    pub fn camera_head(&self, camera: &str) -> String {
        format!("{}/camera/{camera}/head", self.prefix)
    }

    /// `<prefix>/camera/*/image`.
    #[must_use]
    pub fn all_images(&self) -> String {
        format!("{}/camera/*/image", self.prefix)
    }

    /// `<prefix>/camera/<camera>/detections`: raw tag detections.
    #[must_use]
    pub fn camera_detections(&self, camera: &str) -> String {
        format!("{}/camera/{camera}/detections", self.prefix)
    }

    /// `<prefix>/camera/*/detections`.
    #[must_use]
    pub fn all_detections(&self) -> String {
        format!("{}/camera/*/detections", self.prefix)
    }

    /// `<prefix>/tags/components`: filtered component poses.
    #[must_use]
    pub fn tags_components(&self) -> String {
        format!("{}/tags/components", self.prefix)
    }

    /// `<prefix>/alive/<role>/<name>`: liveliness token of a process.
    #[must_use]
    pub fn alive(&self, role: Role, name: &str) -> String {
        format!("{}/alive/{}/{name}", self.prefix, role.as_str())
    }

    /// `<prefix>/alive/<role>/*`.
    #[must_use]
    pub fn alive_role(&self, role: Role) -> String {
        format!("{}/alive/{}/*", self.prefix, role.as_str())
    }

    /// `<prefix>/alive/**`: every liveliness token of the cell.
    #[must_use]
    pub fn alive_all(&self) -> String {
        format!("{}/alive/**", self.prefix)
    }

    /// `<prefix>/status/<role>/<name>`: JSON status queryable.
    #[must_use]
    pub fn status(&self, role: Role, name: &str) -> String {
        format!("{}/status/{}/{name}", self.prefix, role.as_str())
    }

    /// `<prefix>/status/**`: every process's status.
    #[must_use]
    pub fn all_statuses(&self) -> String {
        format!("{}/status/**", self.prefix)
    }

    /// `<prefix>/estop`: the cell's e-stop ([`crate::EStopMsg`]), engaged or
    /// reset, latched by every `EStopLatch` (the `session` feature).
    #[must_use]
    pub fn estop(&self) -> String {
        format!("{}/estop", self.prefix)
    }

    /// `<prefix>/estop/latch/<role>/<name>`: the queryable of one latch
    /// holder, replying the latest [`crate::EStopMsg`] it holds (nothing when
    /// it has seen none).
    #[must_use]
    pub fn estop_latch(&self, role: Role, name: &str) -> String {
        format!("{}/estop/latch/{}/{name}", self.prefix, role.as_str())
    }

    /// `<prefix>/estop/latch/**`: every latch holder's queryable.
    #[must_use]
    pub fn all_estop_latches(&self) -> String {
        format!("{}/estop/latch/**", self.prefix)
    }

    /// The latch key of the process whose liveliness token is `alive_key`
    /// (`<prefix>/alive/<role>/<name>` → `<prefix>/estop/latch/<role>/<name>`);
    /// `None` for a key of another prefix or shape.
    #[must_use]
    pub fn estop_latch_of_alive(&self, alive_key: &str) -> Option<String> {
        let rest = alive_key
            .strip_prefix(self.prefix.as_str())?
            .strip_prefix("/alive/")?;
        let (role, name) = rest.split_once('/')?;
        (valid_segment(role) && valid_segment(name))
            .then(|| format!("{}/estop/latch/{role}/{name}", self.prefix))
    }

    /// `<prefix>/alive/ready/<arm>`: liveliness token the arm's bridge
    /// declares while it drives its arm (undeclared while it holds it, for
    /// any reason).
    #[must_use]
    pub fn arm_ready(&self, arm: &str) -> String {
        format!("{}/alive/ready/{arm}", self.prefix)
    }

    /// `<prefix>/arm/<arm>/fault-reset`: the bridge's queryable that asks
    /// the arm's controller to reset a fault; it replies
    /// [`crate::FaultResetReply`] as JSON.
    #[must_use]
    pub fn arm_fault_reset(&self, arm: &str) -> String {
        format!("{}/arm/{arm}/fault-reset", self.prefix)
    }

    /// The last segment of a key, e.g. the arm name of
    /// `bgbg/arm/left/subgoal` at `from_end = 1`.
    #[must_use]
    pub fn segment_from_end(key: &str, from_end: usize) -> Option<&str> {
        key.rsplit('/').nth(from_end)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_the_documented_ones() {
        let k = Keys::default();
        assert_eq!(k.world_snapshot(), "bgbg/world/snapshot");
        assert_eq!(k.world_progress(), "bgbg/world/progress");
        assert_eq!(k.arm_subgoal("left"), "bgbg/arm/left/subgoal");
        assert_eq!(k.arm_target("left"), "bgbg/arm/left/target");
        assert_eq!(k.arm_state("left"), "bgbg/arm/left/state");
        assert_eq!(k.arm_joints("left"), "bgbg/arm/left/joints");
        assert_eq!(k.arm_joint_target("left"), "bgbg/arm/left/joint-target");
        assert_eq!(k.camera_detections("top"), "bgbg/camera/top/detections");
        assert_eq!(k.tags_components(), "bgbg/tags/components");
        assert_eq!(k.alive(Role::Arm, "left"), "bgbg/alive/arm/left");
        assert_eq!(
            k.status(Role::WorldState, "main"),
            "bgbg/status/world-state/main"
        );
        assert_eq!(k.estop(), "bgbg/estop");
        assert_eq!(
            k.estop_latch(Role::Arm, "left"),
            "bgbg/estop/latch/arm/left"
        );
        assert_eq!(k.all_estop_latches(), "bgbg/estop/latch/**");
        assert_eq!(k.arm_ready("left"), "bgbg/alive/ready/left");
        assert_eq!(
            k.estop_latch_of_alive("bgbg/alive/world-state/main")
                .as_deref(),
            Some("bgbg/estop/latch/world-state/main")
        );
        assert_eq!(k.estop_latch_of_alive("other/alive/arm/left"), None);
        assert_eq!(k.estop_latch_of_alive("bgbg/alive/arm/left/x"), None);
        assert_eq!(k.arm_fault_reset("left"), "bgbg/arm/left/fault-reset");
        assert_eq!(
            Keys::segment_from_end("bgbg/arm/left/subgoal", 1),
            Some("left")
        );
    }

    #[test]
    fn prefixes_and_names_are_checked() {
        assert!(Keys::new("cell-2/lab").is_ok());
        assert!(Keys::new("").is_err());
        assert!(Keys::new("bgbg/**").is_err());
        assert!(Keys::new("a//b").is_err());
        assert!(Keys::check_name("left").is_ok());
        assert!(Keys::check_name("le ft").is_err());
        assert!(Keys::check_name("*").is_err());
    }
}
