//! Why a bridge holds its arm instead of driving it, decided once per
//! control cycle from plain inputs (pure: the clock is an argument).
//!
//! A held arm is stopped (braked to rest at the planning deceleration; on
//! `ros2` the controller is sent a stop) and its bridge withdraws its
//! `<prefix>/alive/ready/<arm>` token, so its agent stops planning and the
//! other arms take over its workspace as for a killed arm (`docs/kinova.md`,
//! *Holds*). When every reason is gone the arm rejoins on fresh state: its
//! plan restarts at rest from the measured joints.
//!
//! | reason | enters | released by |
//! |---|---|---|
//! | e-stop | the cell's latched e-stop engaged (`bgbg estop`) | `bgbg estop --reset` only |
//! | fault | the controller reports an internal fault | `bgbg fault-reset ARM` and the fault cleared; never automatically |
//! | controller missing | the trajectory controller's subscription is not in the ROS graph | it appears |
//! | stale joints | no joint state for `--joint-state-stale-ms` | a fresh one |
//! | tracking | measured joints off the commanded ones by more than the tolerance for longer than the grace | after the retry time, on fresh joints (the plan restarts from them) |

use serde::Serialize;

/// Why the arm is held.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum HoldReason {
    /// The cell's e-stop is engaged.
    Estop {
        /// Who engaged it.
        by: String,
    },
    /// The arm's controller reports an internal fault.
    Fault,
    /// What the bridge drives is missing from the ROS graph.
    ControllerMissing {
        /// What is missing.
        what: String,
    },
    /// No fresh joint states.
    StaleJoints,
    /// The arm did not follow its commands.
    Tracking {
        /// The joint furthest off (`joint_1` is 1).
        joint: usize,
        /// How far off it was, rad.
        error: f64,
    },
}

impl std::fmt::Display for HoldReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Estop { by } => write!(f, "e-stop engaged by {by}"),
            Self::Fault => write!(
                f,
                "the controller reports an internal fault (clear the cause, then `bgbg fault-reset`)"
            ),
            Self::ControllerMissing { what } => write!(f, "not in the ROS graph: {what}"),
            Self::StaleJoints => write!(f, "no fresh joint states"),
            Self::Tracking { joint, error } => write!(
                f,
                "the arm does not follow its commands: joint_{joint} {error:.3} rad off"
            ),
        }
    }
}

/// What the bridge sees this cycle.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HoldInputs {
    /// The e-stop engaged, and by whom.
    pub estop: Option<String>,
    /// The controller's internal fault is set.
    pub fault: bool,
    /// What is missing from the ROS graph, if anything.
    pub missing: Option<String>,
    /// The joint states are missing or stale.
    pub joints_stale: bool,
    /// The joint furthest from its command (index from 0) and by how much,
    /// rad, on fresh joints.
    pub tracking: Option<(usize, f64)>,
}

/// Tracking bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingBounds {
    /// Largest |measured − commanded| of any joint that is not a
    /// divergence, rad.
    pub tolerance: f64,
    /// How long a divergence may last before the arm is held, s.
    pub grace: f64,
    /// How long a tracking hold lasts before the arm tries again from
    /// fresh joints, s.
    pub retry: f64,
}

impl Default for TrackingBounds {
    fn default() -> Self {
        Self {
            tolerance: 0.1,
            grace: 0.25,
            retry: 2.0,
        }
    }
}

/// What changed this cycle.
#[derive(Debug, Clone, PartialEq)]
pub enum Transition {
    /// Driving, as before.
    Driving,
    /// Started holding for this reason: stop the arm.
    Entered(HoldReason),
    /// Still holding (the reason may have changed).
    Holding(HoldReason),
    /// Released: rejoin on fresh state.
    Released,
}

/// The hold state machine of one bridge.
#[derive(Debug, Clone, Default)]
pub struct Holds {
    bounds: TrackingBounds,
    diverging_since: Option<f64>,
    tracking_hold: Option<(f64, usize, f64)>,
    current: Option<HoldReason>,
    /// Tracking holds so far.
    pub tracking_holds: u64,
}

impl Holds {
    /// A bridge driving its arm.
    #[must_use]
    pub fn new(bounds: TrackingBounds) -> Self {
        Self {
            bounds,
            ..Self::default()
        }
    }

    /// The reason in force, if any.
    #[must_use]
    pub fn reason(&self) -> Option<&HoldReason> {
        self.current.as_ref()
    }

    /// One cycle at `now` (s, monotonic).
    pub fn update(&mut self, now: f64, inputs: &HoldInputs) -> Transition {
        // Tracking: a divergence that lasts past the grace holds the arm for
        // the retry time; a tracking error means nothing on stale joints.
        let diverging = !inputs.joints_stale
            && inputs
                .tracking
                // NaN is a divergence, never a pass.
                .is_some_and(|(_, e)| e.is_nan() || e > self.bounds.tolerance);
        if diverging {
            let since = *self.diverging_since.get_or_insert(now);
            if now - since >= self.bounds.grace && self.tracking_hold.is_none() {
                let (joint, error) = inputs.tracking.unwrap_or((0, f64::NAN));
                self.tracking_hold = Some((now, joint + 1, error));
                self.tracking_holds += 1;
            }
        } else {
            self.diverging_since = None;
        }
        if let Some((at, ..)) = self.tracking_hold {
            if now - at >= self.bounds.retry && !inputs.joints_stale {
                self.tracking_hold = None;
                self.diverging_since = None;
            }
        }
        let reason = if let Some(by) = &inputs.estop {
            Some(HoldReason::Estop { by: by.clone() })
        } else if inputs.fault {
            Some(HoldReason::Fault)
        } else if let Some(what) = &inputs.missing {
            Some(HoldReason::ControllerMissing { what: what.clone() })
        } else if inputs.joints_stale {
            Some(HoldReason::StaleJoints)
        } else {
            self.tracking_hold
                .map(|(_, joint, error)| HoldReason::Tracking { joint, error })
        };
        let was = std::mem::replace(&mut self.current, reason.clone());
        match (was.is_some(), reason) {
            (false, None) => Transition::Driving,
            (true, None) => Transition::Released,
            (false, Some(r)) => Transition::Entered(r),
            (true, Some(r)) => Transition::Holding(r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(holds: &mut Holds, from: f64, to: f64, inputs: &HoldInputs) -> Vec<Transition> {
        let mut out = Vec::new();
        let mut t = from;
        while t < to - 1e-9 {
            out.push(holds.update(t, inputs));
            t += 0.01;
        }
        out
    }

    #[test]
    fn a_divergence_past_the_grace_holds_for_the_retry_time_then_rejoins() {
        let mut h = Holds::new(TrackingBounds::default());
        let ok = HoldInputs {
            tracking: Some((2, 0.01)),
            ..HoldInputs::default()
        };
        assert!(run(&mut h, 0.0, 1.0, &ok)
            .iter()
            .all(|t| *t == Transition::Driving));
        let off = HoldInputs {
            tracking: Some((2, 0.5)),
            ..HoldInputs::default()
        };
        let seen = run(&mut h, 1.0, 1.5, &off);
        let entered = seen
            .iter()
            .position(|t| {
                matches!(
                    t,
                    Transition::Entered(HoldReason::Tracking { joint: 3, .. })
                )
            })
            .expect("held");
        // 0.25 s of grace at 10 ms a cycle.
        assert!((24..=26).contains(&entered), "{entered}");
        // The plan restarts from the measurement while held, so the error
        // drops; still held until the retry time has passed.
        let seen = run(&mut h, 1.5, 3.5, &ok);
        assert!(seen[..150]
            .iter()
            .all(|t| matches!(t, Transition::Holding(_))));
        assert!(seen.contains(&Transition::Released));
        assert_eq!(h.reason(), None);
        assert_eq!(h.tracking_holds, 1);
        // A NaN error is a divergence, never a pass.
        let nan = HoldInputs {
            tracking: Some((0, f64::NAN)),
            ..HoldInputs::default()
        };
        assert!(run(&mut h, 4.0, 4.5, &nan)
            .iter()
            .any(|t| matches!(t, Transition::Entered(HoldReason::Tracking { .. }))));
    }

    #[test]
    fn the_estop_outranks_every_reason_and_releases_only_when_reset() {
        let mut h = Holds::new(TrackingBounds::default());
        let mut inputs = HoldInputs {
            estop: Some("op@host".into()),
            fault: true,
            joints_stale: true,
            ..HoldInputs::default()
        };
        assert_eq!(
            h.update(0.0, &inputs),
            Transition::Entered(HoldReason::Estop {
                by: "op@host".into()
            })
        );
        inputs.estop = None;
        assert_eq!(
            h.update(0.01, &inputs),
            Transition::Holding(HoldReason::Fault)
        );
        inputs.fault = false;
        assert_eq!(
            h.update(0.02, &inputs),
            Transition::Holding(HoldReason::StaleJoints)
        );
        inputs.joints_stale = false;
        assert_eq!(h.update(0.03, &inputs), Transition::Released);
        assert_eq!(h.update(0.04, &inputs), Transition::Driving);
        inputs.missing = Some("trajectory controller".into());
        assert!(matches!(
            h.update(0.05, &inputs),
            Transition::Entered(HoldReason::ControllerMissing { .. })
        ));
        // Stale joints never count as a tracking divergence.
        let mut h = Holds::new(TrackingBounds::default());
        let stale = HoldInputs {
            joints_stale: true,
            tracking: Some((0, 3.0)),
            ..HoldInputs::default()
        };
        run(&mut h, 0.0, 1.0, &stale);
        assert_eq!(h.tracking_holds, 0);
        assert!(h
            .reason()
            .expect("held")
            .to_string()
            .contains("joint states"));
    }
}
