//! The `ros2` backend: a real (or mock) Gen3 under ros2_kortex, spoken to
//! in rmw_zenoh's wire format through a [`Ros2Link`]. The bridge's
//! joint-space Gen3 ([`Gen3Arm`], following the measured joints) plans each
//! cycle; this backend feeds it the joint states, streams its joints to the
//! trajectory controller, stops the arm while it is held, drives the
//! gripper's action, and reports what holds the arm: the controller's
//! internal fault, what is missing from the ROS graph, stale joints, and the
//! arm not following its commands (`docs/kinova.md`).

use nalgebra::Isometry3;

use crate::bridge::{
    ArmBackend, BackendError, Condition, Cycle, FaultResetCall, Flushed, ResetOutcome,
};
use crate::gen3::ArmModel;
use crate::gen3_arm::{Gen3Arm, PeerArm};
use crate::holds::Holds;
use crate::joint_motion::JointState;
use crate::ros2_link::Ros2Link;
use crate::tracking::SetPoint;

/// How long the fault controller's `reset_fault` may take.
const RESET_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(4);

/// A held arm is sent a stop again this often, s (it keeps the arm still
/// whoever else commands it).
const STOP_EVERY_S: f64 = 1.0;

/// How the `ros2` backend streams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamOptions {
    /// Stream at most this often, s (`1 / runtime.control_hz`).
    pub send_period: f64,
    /// The first point of each window is where the plan puts the arm this
    /// many stream periods from now.
    pub lead_periods: f64,
    /// Hold the arm while the trajectory controller's subscription is
    /// missing from the ROS graph.
    pub graph_hold: bool,
}

/// The `ros2` backend: a [`Gen3Arm`] that follows measurements, and the
/// link to its controllers.
pub struct Ros2Arm {
    gen3: Gen3Arm,
    link: Ros2Link,
    model: ArmModel,
    options: StreamOptions,
    fault: Option<bool>,
    last_sent: Option<f64>,
    stops: StopSchedule,
}

/// When a held arm is sent a stop: at once on the cycle it becomes held
/// (the not-held → held edge of [`Cycle::held`]: a hold, or a joint
/// target's watchdog, which is not a hold), then every [`STOP_EVERY_S`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct StopSchedule {
    /// When the last stop went out (wall s).
    last: Option<f64>,
    /// Whether the previous cycle was held.
    held_before: bool,
}

impl StopSchedule {
    /// Take in this cycle's `held`; whether a stop is due at `wall`.
    fn due(&mut self, held: bool, wall: f64) -> bool {
        if held && !self.held_before {
            self.last = None;
        }
        self.held_before = held;
        held && self.last.is_none_or(|t| wall - t >= STOP_EVERY_S)
    }

    /// A stop went out at `wall`.
    fn sent(&mut self, wall: f64) {
        self.last = Some(wall);
    }

    /// A hold was entered: the next held cycle sends a stop at once.
    fn hold_entered(&mut self) {
        self.last = None;
    }
}

impl Ros2Arm {
    /// Drive `gen3` (set to follow its measurements here) through `link`.
    #[must_use]
    pub fn new(mut gen3: Gen3Arm, link: Ros2Link, model: ArmModel, options: StreamOptions) -> Self {
        gen3.follow_measurements();
        Self {
            gen3,
            link,
            model,
            options,
            fault: None,
            last_sent: None,
            stops: StopSchedule::default(),
        }
    }
}

impl ArmBackend for Ros2Arm {
    fn command(
        &mut self,
        set_point: &SetPoint,
        close_gripper: bool,
        dt: f64,
    ) -> Result<(), BackendError> {
        self.gen3.command(set_point, close_gripper, dt)
    }

    fn command_joints(
        &mut self,
        q: &crate::gen3::Joints,
        close_gripper: bool,
        max_tool_speed: f64,
        dt: f64,
    ) -> Result<(), BackendError> {
        self.gen3
            .command_joints(q, close_gripper, max_tool_speed, dt)
    }

    fn joint_model(&self) -> Option<&ArmModel> {
        Some(&self.model)
    }

    fn measured(&self) -> (Isometry3<f64>, bool) {
        self.gen3.measured()
    }

    fn brake(&mut self, dt: f64) {
        self.gen3.brake(dt);
    }

    fn name(&self) -> &'static str {
        "ros2"
    }

    /// The latest joint state (aged on the wall clock: this backend runs at
    /// `--speed 1`) and the fault controller's `internal_fault`.
    fn sense(&mut self) {
        if let Some((measured, at)) = self.link.poll(&self.model, &self.gen3.joints().q) {
            self.gen3.set_measured(measured, at.elapsed().as_secs_f64());
        }
        self.fault = self.link.fault();
    }

    fn set_peers(&mut self, peers: &[PeerArm]) {
        self.gen3.set_peers(peers);
    }

    fn condition(&self) -> Condition {
        Condition {
            fault: self.fault,
            missing: if self.options.graph_hold {
                self.link.graph().and_then(|g| g.blocking())
            } else {
                None
            },
            ..self.gen3.condition()
        }
    }

    fn hold_entered(&mut self) {
        self.stops.hold_entered();
    }

    fn rejoin(&mut self) {
        self.gen3.rejoin();
    }

    /// The gripper goal (none while held or while the driver is not heard),
    /// then either a stop (held: once on becoming held, a hold or a joint
    /// target's watchdog, then every
    /// second; never from stale joints) or the cycle's joints as a window
    /// (only when planned from fresh measurements, at most once per stream
    /// period).
    fn flush(&mut self, cycle: &Cycle) -> Flushed {
        let mut out = Flushed::default();
        let stale = self.gen3.measurement_stale();
        // The gripper the cell sees is the one the controller reports.
        self.link
            .gripper
            .update(cycle.close_gripper, !stale && !cycle.held);
        self.gen3
            .set_gripper_measured(self.link.gripper.reported_closed().unwrap_or(false));
        let period = self.options.send_period;
        let due = self.stops.due(cycle.held, cycle.wall);
        if cycle.held {
            if let (true, Some(measured), false) = (due, self.gen3.measured_state(), stale) {
                self.stops.sent(cycle.wall);
                match self.link.stop(&self.model, &measured, 2.0 * period) {
                    Ok(()) => out.stop_sent_us = Some(bus::now_us()),
                    Err(e) => out.error = Some(BackendError::Ros2(e)),
                }
            }
        } else {
            match self.gen3.take_command() {
                // Half a period: the tick and this gate share the period,
                // and a gate of a whole one would skip every other tick.
                Some(cmd)
                    if self
                        .last_sent
                        .is_none_or(|t| cycle.wall - t >= 0.5 * period) =>
                {
                    self.last_sent = Some(cycle.wall);
                    let lead = self.options.lead_periods * period;
                    match self.link.send(&self.model, &cmd, lead) {
                        Ok(()) => out.moving_sent_us = Some(bus::now_us()),
                        Err(e) => out.error = Some(BackendError::Ros2(e)),
                    }
                }
                Some(_) => {}
                None => out.held_stale_joints = true,
            }
        }
        out
    }

    fn joint_state(&self) -> Option<JointState> {
        self.gen3.joint_state()
    }

    fn status(&self, holds: &Holds) -> Vec<(&'static str, serde_json::Value)> {
        let link = &self.link;
        let mut fields = self.gen3.status(holds);
        fields.push((
            "joints_stale",
            serde_json::json!(self.gen3.measurement_stale()),
        ));
        fields.push((
            "ros2",
            serde_json::json!({
                "sent": link.counters.sent,
                "stops": link.counters.stops,
                "not_sent": link.counters.not_sent,
                "last_not_sent": link.last_not_sent,
                "joint_states": link.counters.joint_states,
                "refused": link.counters.refused,
                "gripper": link.gripper.counters,
                "gripper_busy": link.gripper.busy(),
                "gripper_error": link.gripper.last_error,
                "fault": self.fault,
                "graph": link.graph(),
                "tracking_error": self.gen3.tracking_error().map(|t| serde_json::json!({
                    "joint": t.joint + 1, "rad": t.error,
                })),
                "tracking_holds": holds.tracking_holds,
            }),
        ));
        fields
    }

    fn has_fault_controller(&self) -> bool {
        true
    }

    fn at_rest(&self) -> bool {
        self.gen3.at_rest()
    }

    /// On the real driver a reset applies an emergency stop before clearing
    /// faults (ros2_kortex `hardware_interface.cpp`): the bridge asks only
    /// for an arm at rest ([`Self::at_rest`]).
    fn reset_fault(&mut self) -> Result<FaultResetCall, BackendError> {
        let rx = self.link.reset_fault(RESET_TIMEOUT);
        Ok(Box::pin(async move {
            match rx.await {
                Ok(Ok(r)) => Ok(ResetOutcome {
                    success: r.success,
                    message: r.message,
                }),
                Ok(Err(e)) => Err(BackendError::Call(e)),
                Err(_) => Err(BackendError::CallDropped),
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_is_due_at_once_on_each_held_edge_then_every_second() {
        let mut stops = StopSchedule::default();
        assert!(!stops.due(false, 0.0), "driving: no stop");
        assert!(stops.due(true, 0.1), "held: at once");
        stops.sent(0.1);
        assert!(!stops.due(true, 0.5));
        assert!(stops.due(true, 1.1), "again a second later");
        stops.sent(1.1);
        // Driven again briefly, then held again (a joint target's watchdog,
        // which is no hold): the stop goes out at once, not a second after
        // the last one.
        assert!(!stops.due(false, 1.2));
        assert!(stops.due(true, 1.3));
        stops.sent(1.3);
        assert!(!stops.due(true, 1.4));
        // A hold entered while already held (the watchdog's stop, then an
        // e-stop) sends one at once too.
        stops.hold_entered();
        assert!(stops.due(true, 1.5));
    }
}
