//! Clearance of an arm configuration from the table and from the other arms:
//! each link as a capsule (parry) around the segment between consecutive
//! joint origins, in the table frame. A bridge checks the configuration it
//! is about to command, and the one where the arm would come to rest if it
//! braked from there (`joint_motion::stopping_configuration`), against the
//! table and against each other arm's latest measurement taken the same way
//! (where that arm would stop, from its measured joints and velocities),
//! grown by how far it may have moved since it was measured. When every
//! bridge keeps to this, the arms' resting configurations stay apart by the
//! minimum clearance. Pure math: no I/O, no clock (ages are arguments).

use nalgebra::{Isometry3, Point3};
use parry3d_f64::query;
use parry3d_f64::shape::Capsule;

use crate::gen3::{ArmModel, Joints, DOF};

/// Capsules of one arm: base to joint 1, the six links between the joints,
/// joint 7 to the flange, and the gripper (flange to the grasp point).
pub const LINKS: usize = DOF + 2;

/// Index of the gripper's capsule in [`capsules`].
pub const GRIPPER: usize = LINKS - 1;

/// The radius of each capsule, m, base first. Not Kinova data: chosen to
/// enclose the Gen3's links (about 0.09-0.11 m across) and a 2F-85 (0.085 m
/// wide open) with a few millimetres to spare; measure your arm before
/// trusting them, and raise `min_clearance` rather than shrink these.
pub const GEN3_RADII: [f64; LINKS] = [0.06, 0.06, 0.06, 0.055, 0.055, 0.05, 0.05, 0.05, 0.05];

/// Settings of [`check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClearanceLimits {
    /// Least distance between any two capsules of different arms, m
    /// (default 5 cm).
    pub min_clearance: f64,
    /// The table plane's height in the table frame, m.
    pub table_height: f64,
    /// Least height of any capsule but the gripper's above the table, m.
    pub table_clearance: f64,
    /// Lowest the grasp point may go: the floor under the parts, m (table
    /// frame). The gripper reaches down to parts, so it is held to this
    /// rather than to `table_clearance`.
    pub floor: f64,
    /// How fast any point of another arm may move, m/s: its measured
    /// capsules grow by this times the measurement's age.
    pub peer_speed: f64,
    /// A measurement older than this, s, says nothing: motion stops.
    pub max_peer_age: f64,
}

impl Default for ClearanceLimits {
    fn default() -> Self {
        Self {
            min_clearance: 0.05,
            table_height: 0.0,
            table_clearance: 0.02,
            floor: 0.0,
            // ros2_kortex's Cartesian twist limit (0.5 m/s, kortex_driver's twist controller).
            peer_speed: 0.5,
            max_peer_age: 0.2,
        }
    }
}

/// Why a configuration may not be commanded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Violation {
    /// A link (capsule `link`) is this close to the table, m.
    Table {
        /// Capsule index.
        link: usize,
        /// Its height above the table minus its radius, m.
        clearance: f64,
    },
    /// The grasp point is below the floor.
    Floor {
        /// Its height, m.
        z: f64,
    },
    /// Too close to another arm (index into the peers passed to [`check`]).
    Arm {
        /// Which peer.
        peer: usize,
        /// The predicted distance, m (negative: overlapping).
        clearance: f64,
    },
    /// Another arm's measurement is too old to judge.
    StalePeer {
        /// Which peer.
        peer: usize,
        /// Its age, s.
        age: f64,
    },
    /// The configuration or a measurement is not finite.
    NonFinite,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Table { link, clearance } => {
                write!(f, "link {link} {:.3} m above the table", clearance)
            }
            Self::Floor { z } => write!(f, "grasp point at z = {z:.3} m, below the floor"),
            Self::Arm { peer, clearance } => {
                write!(f, "{:.3} m from arm {peer} (predicted)", clearance)
            }
            Self::StalePeer { peer, age } => {
                write!(f, "arm {peer}'s joints are {:.0} ms old", age * 1e3)
            }
            Self::NonFinite => write!(f, "non-finite configuration"),
        }
    }
}

/// The capsules of an arm at `q` in the table frame (`base`: the arm's base
/// pose in the table frame).
#[must_use]
pub fn capsules(
    model: &ArmModel,
    base: &Isometry3<f64>,
    q: &Joints,
    radii: &[f64; LINKS],
) -> [Capsule; LINKS] {
    let frames = model.frames(q);
    let mut points = [Point3::origin(); LINKS + 1];
    points[0] = base * Point3::origin();
    for (k, f) in frames.iter().enumerate() {
        points[k + 1] = base * Point3::from(f.translation.vector);
    }
    std::array::from_fn(|k| Capsule::new(points[k], points[k + 1], radii[k]))
}

/// Least signed distance between two sets of capsules, m: the gap when
/// apart, minus the penetration depth when they overlap (so an arm caught
/// overlapping another can still tell backing out from pushing in).
#[must_use]
pub fn distance(a: &[Capsule], b: &[Capsule]) -> f64 {
    let id = Isometry3::identity();
    let mut least = f64::INFINITY;
    for ca in a {
        for cb in b {
            // Capsule-capsule queries are supported by parry's dispatcher.
            let d = match query::distance(&id, ca, &id, cb) {
                Ok(d) if d > 0.0 => d,
                _ => match query::contact(&id, ca, &id, cb, 0.0) {
                    Ok(Some(c)) => c.dist,
                    _ => 0.0,
                },
            };
            least = least.min(d);
        }
    }
    least
}

fn finite(c: &Capsule) -> bool {
    c.radius.is_finite()
        && c.segment
            .a
            .coords
            .iter()
            .chain(c.segment.b.coords.iter())
            .all(|v| v.is_finite())
}

/// Check a motion from the configuration whose capsules are `from` to the
/// one whose capsules are `mine`, against the table, the floor and the other
/// arms' latest measured capsules with their ages (s). Closer to another arm
/// than `min_clearance`, a link lower than `table_clearance` or the grasp
/// point below the floor is refused only when the motion makes it worse, so
/// an arm that stopped there can always back away. The
/// first violation found, or `None` when the motion may be commanded.
#[must_use]
pub fn check_motion(
    from: &[Capsule; LINKS],
    mine: &[Capsule; LINKS],
    peers: &[(&[Capsule; LINKS], f64)],
    limits: &ClearanceLimits,
) -> Option<Violation> {
    check_against(mine, Some(from), peers, limits)
}

/// Check one configuration's capsules against the table, the floor and the
/// other arms' latest measured capsules with their ages (s). The first
/// violation found, or `None` when the configuration may be held.
#[must_use]
pub fn check(
    mine: &[Capsule; LINKS],
    peers: &[(&[Capsule; LINKS], f64)],
    limits: &ClearanceLimits,
) -> Option<Violation> {
    check_against(mine, None, peers, limits)
}

fn check_against(
    mine: &[Capsule; LINKS],
    from: Option<&[Capsule; LINKS]>,
    peers: &[(&[Capsule; LINKS], f64)],
    limits: &ClearanceLimits,
) -> Option<Violation> {
    if !mine.iter().all(finite) {
        return Some(Violation::NonFinite);
    }
    let above_table =
        |c: &Capsule| c.segment.a.z.min(c.segment.b.z) - c.radius - limits.table_height;
    for (link, c) in mine.iter().enumerate().take(GRIPPER) {
        let clearance = above_table(c);
        // The base capsule starts on the arm's mount, which may sit on the
        // table: only the links above it are held off the table. A link
        // already too low may still rise (or stay), never sink further:
        // otherwise an arm that got there could never leave.
        let rising = from.is_some_and(|f| clearance >= above_table(&f[link]) - 1e-9);
        if link > 0 && clearance < limits.table_clearance && !rising {
            return Some(Violation::Table { link, clearance });
        }
    }
    let tip = mine[GRIPPER].segment.b.z;
    let tip_rising = from.is_some_and(|f| tip >= f[GRIPPER].segment.b.z - 1e-9);
    if tip < limits.floor && !tip_rising {
        return Some(Violation::Floor { z: tip });
    }
    for (peer, (theirs, age)) in peers.iter().enumerate() {
        let fresh = age.is_finite() && *age <= limits.max_peer_age;
        if !fresh || !theirs.iter().all(finite) {
            return Some(Violation::StalePeer { peer, age: *age });
        }
        let grown = limits.peer_speed * age.max(0.0);
        let predicted = distance(mine, &theirs[..]) - grown;
        if predicted < limits.min_clearance {
            let backing_away =
                from.is_some_and(|f| predicted >= distance(f, &theirs[..]) - grown - 1e-9);
            if !backing_away {
                return Some(Violation::Arm {
                    peer,
                    clearance: predicted,
                });
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gen3::HOME;
    use crate::ik::{hand_target_in_base, solve, IkParams};
    use crate::joint_motion::{brake, step, stopping_configuration, JointState};

    fn model() -> ArmModel {
        ArmModel::gen3().expect("shipped model")
    }

    /// Two arms mounted on the table 0.6 m apart, both facing +x.
    fn bases() -> (Isometry3<f64>, Isometry3<f64>) {
        (
            Isometry3::translation(0.0, 0.3, 0.0),
            Isometry3::translation(0.0, -0.3, 0.0),
        )
    }

    #[test]
    fn an_arm_too_low_may_rise_but_not_sink() {
        let limits = ClearanceLimits::default();
        // Links high up, the gripper reaching down to `tip`; or every link
        // down to `z` (its lowest capsule surface `z − 0.05`).
        let reaching = |tip: f64| -> [Capsule; LINKS] {
            std::array::from_fn(|k| {
                if k == GRIPPER {
                    Capsule::new(Point3::new(0.5, 0.0, 0.3), Point3::new(0.5, 0.0, tip), 0.03)
                } else {
                    Capsule::new(Point3::new(0.0, 0.0, 0.5), Point3::new(0.5, 0.0, 0.3), 0.05)
                }
            })
        };
        let low = reaching(-0.01);
        assert!(matches!(
            check(&low, &[], &limits),
            Some(Violation::Floor { .. })
        ));
        assert!(
            check_motion(&low, &reaching(0.005), &[], &limits).is_none(),
            "rising"
        );
        assert!(check_motion(&low, &low, &[], &limits).is_none(), "staying");
        assert!(
            matches!(
                check_motion(&low, &reaching(-0.02), &[], &limits),
                Some(Violation::Floor { .. })
            ),
            "sinking"
        );
        let scraping = |z: f64| -> [Capsule; LINKS] {
            std::array::from_fn(|_| {
                Capsule::new(Point3::new(0.0, 0.0, z), Point3::new(0.5, 0.0, z), 0.05)
            })
        };
        assert!(matches!(
            check_motion(&scraping(0.06), &scraping(0.055), &[], &limits),
            Some(Violation::Table { .. })
        ));
        assert!(check_motion(&scraping(0.06), &scraping(0.08), &[], &limits).is_none());
        // From nowhere (a configuration on its own) nothing is excused.
        assert!(check(&scraping(0.06), &[], &limits).is_some());
    }

    #[test]
    fn capsules_follow_the_forward_kinematics() {
        let m = model();
        let base = Isometry3::translation(1.0, 2.0, 0.5);
        let q = nalgebra::SVector::<f64, DOF>::from(HOME);
        let c = capsules(&m, &base, &q, &GEN3_RADII);
        let tool = base * Point3::from(m.fk(&q).translation.vector);
        assert!((c[GRIPPER].segment.b - tool).norm() < 1e-12);
        assert_eq!(c[0].segment.a, Point3::new(1.0, 2.0, 0.5));
        for k in 1..LINKS {
            assert_eq!(c[k].segment.a, c[k - 1].segment.b);
        }
    }

    #[test]
    fn a_link_on_the_table_or_a_grasp_point_under_the_floor_is_refused() {
        let m = model();
        let limits = ClearanceLimits::default();
        let (left, _) = bases();
        // Reaching down to a part on the table is fine.
        let low = hand_target_in_base(&left, 0.5, 0.3, 0.03, 0.0);
        let s = solve(&m, &low, &HOME.into(), &HOME.into(), &IkParams::default());
        assert!(s.reached);
        let caps = capsules(&m, &left, &s.q, &GEN3_RADII);
        assert_eq!(check(&caps, &[], &limits), None);
        // The same arm mounted 0.35 m lower: its links would be in the table.
        let sunk = left * Isometry3::translation(0.0, 0.0, -0.35);
        let caps = capsules(&m, &sunk, &s.q, &GEN3_RADII);
        assert!(matches!(
            check(&caps, &[], &limits),
            Some(Violation::Table { .. } | Violation::Floor { .. })
        ));
    }

    /// One bridge's cycle: IK toward the goal, joint limits, and the
    /// clearance check of both the next configuration and where the arm
    /// would stop from it, against the other arm's measurement (one cycle
    /// old). A refused motion brakes instead. Returns whether it held.
    fn cycle(
        m: &ArmModel,
        base: &Isometry3<f64>,
        state: &mut JointState,
        goal: &Isometry3<f64>,
        other: &[Capsule; LINKS],
        dt: f64,
    ) -> bool {
        let home: Joints = HOME.into();
        let q = solve(m, goal, &state.q, &home, &IkParams::default()).q;
        let next = step(m, state, &q, dt);
        let limits = ClearanceLimits::default();
        let from = capsules(m, base, &stopping_configuration(m, state), &GEN3_RADII);
        let clear = [next.q, stopping_configuration(m, &next)].iter().all(|q| {
            let to = capsules(m, base, q, &GEN3_RADII);
            check_motion(&from, &to, &[(other, dt)], &limits).is_none()
        });
        *state = if clear { next } else { brake(m, state, dt) };
        !clear
    }

    /// Both hands driven to points 10 cm apart between the arms: each arm
    /// stops before the minimum clearance and the left one resumes and
    /// reaches its goal when the right arm goes back.
    #[test]
    fn two_arms_driven_toward_each_other_stop_at_the_minimum_clearance_and_resume() {
        let m = model();
        let (lb, rb) = bases();
        let dt = 0.01;
        let home: Joints = HOME.into();
        let (mut left, mut right) = (JointState::at_rest(home), JointState::at_rest(home));
        let goal_left = hand_target_in_base(&lb, 0.55, 0.05, 0.25, 0.0);
        let goal_right = hand_target_in_base(&rb, 0.55, -0.05, 0.25, 0.0);
        let away = hand_target_in_base(&rb, 0.35, -0.6, 0.35, 0.0);
        let (mut held, mut least) = (0usize, f64::INFINITY);
        for k in 0..2000 {
            // Each bridge sees the other's measured joints and velocities,
            // and judges the other arm where it would come to rest.
            let seen_left = capsules(&m, &lb, &stopping_configuration(&m, &left), &GEN3_RADII);
            let seen_right = capsules(&m, &rb, &stopping_configuration(&m, &right), &GEN3_RADII);
            let right_goal = if k < 1000 { goal_right } else { away };
            held += usize::from(cycle(&m, &rb, &mut right, &right_goal, &seen_left, dt));
            held += usize::from(cycle(&m, &lb, &mut left, &goal_left, &seen_right, dt));
            let now = distance(
                &capsules(&m, &lb, &left.q, &GEN3_RADII),
                &capsules(&m, &rb, &right.q, &GEN3_RADII),
            );
            least = least.min(now);
        }
        let min = ClearanceLimits::default().min_clearance;
        assert!(
            held > 100,
            "the arms never came close: the test drove nothing ({held})"
        );
        assert!(least >= min - 0.005, "clearance went down to {least:.4} m");
        let tool = lb * m.fk(&left.q);
        let want = lb * goal_left;
        assert!(
            (tool.translation.vector - want.translation.vector).norm() < 0.005,
            "left hand at {:?}",
            tool.translation.vector
        );
    }

    #[test]
    fn overlapping_capsules_have_a_negative_distance() {
        let a = Capsule::new(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), 0.1);
        let apart = Capsule::new(Point3::new(0.0, 0.5, 0.0), Point3::new(1.0, 0.5, 0.0), 0.1);
        let deep = Capsule::new(
            Point3::new(0.0, 0.05, 0.0),
            Point3::new(1.0, 0.05, 0.0),
            0.1,
        );
        let shallow = Capsule::new(
            Point3::new(0.0, 0.15, 0.0),
            Point3::new(1.0, 0.15, 0.0),
            0.1,
        );
        assert!((distance(&[a], &[apart]) - 0.3).abs() < 1e-9);
        assert!((distance(&[a], &[deep]) + 0.15).abs() < 1e-9);
        assert!(distance(&[a], &[deep]) < distance(&[a], &[shallow]));
    }

    #[test]
    fn an_old_or_broken_peer_measurement_stops_motion() {
        let m = model();
        let limits = ClearanceLimits::default();
        let (lb, rb) = bases();
        let q: Joints = HOME.into();
        let mine = capsules(&m, &lb, &q, &GEN3_RADII);
        let theirs = capsules(&m, &rb, &q, &GEN3_RADII);
        assert_eq!(check(&mine, &[(&theirs, 0.01)], &limits), None);
        assert!(matches!(
            check(&mine, &[(&theirs, 0.5)], &limits),
            Some(Violation::StalePeer { peer: 0, .. })
        ));
        assert!(matches!(
            check(&mine, &[(&theirs, f64::NAN)], &limits),
            Some(Violation::StalePeer { .. })
        ));
        // The age grows the prediction: 0.1 s at 0.5 m/s is 5 cm.
        let d = distance(&mine, &theirs);
        let near = ClearanceLimits {
            min_clearance: d - 0.03,
            ..limits
        };
        assert_eq!(check(&mine, &[(&theirs, 0.0)], &near), None);
        assert!(matches!(
            check(&mine, &[(&theirs, 0.1)], &near),
            Some(Violation::Arm { .. })
        ));
        let mut nan = q;
        nan[2] = f64::NAN;
        let broken = capsules(&m, &lb, &nan, &GEN3_RADII);
        assert_eq!(check(&broken, &[], &limits), Some(Violation::NonFinite));
    }
}
