//! `bgbg view`: a cell in Rerun, live from the bus or from an MCAP recording
//! (`docs/view.md`).
//!
//! Built only with the `view` feature (the Rerun SDK, pinned to 0.36.3, is
//! large and needs Rust 1.95): no planner process links it. [`CellLog`]
//! turns the bus's messages into Rerun entities; [`view`] feeds it from a
//! live cell or a recording and sends the result to a viewer or an `.rrd`
//! file.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bus::codec::peek_kind;
use bus::{
    decode, Frame, HandStateMsg, HandTarget, Keys, Message, Node, Phase, Progress, Role,
    SubGoalMsg, WirePose, WorldSnapshot,
};
use nalgebra::{Isometry3, Point3, Vector3};
use re_sdk::blueprint::components::{PanelState, PlayState};
use re_sdk::blueprint::{
    Blueprint, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel, Spatial3DView,
    TextDocumentView, TimePanel, TimeSeriesView, Vertical,
};
use re_sdk::{RecordingStream, RecordingStreamBuilder};
use re_sdk_types::archetypes::{
    Boxes3D, Clear, Ellipsoids3D, Image, LineStrips3D, Points3D, Scalars, SeriesLines,
    TextDocument, Transform3D, TransformAxes3D, ViewCoordinates,
};
use re_sdk_types::components::{Color, FillMode};
use re_sdk_types::datatypes::Quaternion;
use world_state::Scenario;

use crate::cell::{deadline_in, join_as_tool, until, CellArgs};
use crate::recording::SCENARIO_TEXT;

/// The Rerun SDK this program logs with; a viewer of the same version reads
/// what it writes (`pip install rerun-sdk==0.36.3` ships one).
pub const RERUN_VERSION: &str = "0.36.3";

/// Where a viewer listens by default (`rerun` with no arguments).
pub const DEFAULT_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// The timeline of the cell's simulated time, s: the senders' stamps since
/// the first message, times the cell's `--speed`.
pub const SIM_TIME: &str = "sim_time";

/// The timeline of the senders' wall-clock stamps.
pub const STAMP: &str = "stamp";

/// Options of `bgbg view`.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewArgs {
    /// Stream to a running Rerun viewer at this address (default, with
    /// neither this nor `--save`: `rerun+http://127.0.0.1:9876/proxy`, where
    /// `rerun` listens when started with no arguments).
    #[arg(long, conflicts_with = "save")]
    pub connect: Option<String>,
    /// Write an `.rrd` file instead (open it with `rerun FILE.rrd`).
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Read an MCAP recording (`bgbg record`) instead of the live bus.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// The cell's scenario file, for the table, the components' sizes and the
    /// arms' workspace sets (default: the one a recording carries in its
    /// metadata; live: `scenarios/square.toml`).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// The cell's `--speed`, which turns stamps into simulated time (default:
    /// the recording's metadata; live, the world-state's status; else 1).
    #[arg(long)]
    pub speed: Option<f64>,
    /// Also log the cameras' frames (large: a 1280×720 frame is 0.9 MB).
    #[arg(long)]
    pub images: bool,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
    /// Live: stop after this many seconds (default: on SIGINT or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
}

/// What a [`CellLog`] did with the messages it was given.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ViewCounts {
    /// Messages logged, by type name.
    pub logged: std::collections::BTreeMap<&'static str, u64>,
    /// Payloads of a known type that did not decode or validate.
    pub undecodable: u64,
    /// Messages naming a component or arm the scenario does not have.
    pub unknown_ids: u64,
    /// Payloads of no bgbg type (other tools' samples), and types not shown.
    pub ignored: u64,
}

impl std::fmt::Display for ViewCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let logged: Vec<String> = self
            .logged
            .iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect();
        write!(
            f,
            "logged {}; {} undecodable, {} with unknown ids, {} ignored",
            if logged.is_empty() {
                "nothing".to_owned()
            } else {
                logged.join(", ")
            },
            self.undecodable,
            self.unknown_ids,
            self.ignored
        )
    }
}

/// Colour (RGBA) of a free component.
pub const FREE: [u8; 4] = [70, 130, 200, 255];
/// Colour of a component in a gripper.
pub const HELD: [u8; 4] = [240, 150, 40, 255];
/// Colour of a placed component (`g ≤ ε_g`, not held).
pub const PLACED: [u8; 4] = [60, 170, 90, 255];
/// Colour of a component perception has not seen lately.
pub const STALE: [u8; 4] = [150, 150, 150, 255];
/// Colour of a goal's ghost (translucent).
pub const GHOST: [u8; 4] = [200, 200, 200, 60];
/// Colour of the table.
pub const TABLE: [u8; 4] = [120, 95, 70, 255];
/// One colour per arm, in arm id order (repeating).
const ARM_COLOURS: [[u8; 4]; 4] = [
    [220, 60, 60, 255],
    [60, 90, 220, 255],
    [160, 60, 200, 255],
    [30, 160, 160, 255],
];

/// Distance between the fingers of an open and a closed gripper, m (the
/// view's picture of it; the simulated gripper has no width).
const OPEN_WIDTH: f64 = 0.08;
const CLOSED_WIDTH: f64 = 0.02;
/// Length of a hand's axes, m.
const AXIS_LENGTH: f32 = 0.06;
/// A component pose that moved less than this since it was last logged is
/// not logged again, m or rad.
const POSE_EPSILON: f64 = 1e-5;

fn arm_colour(arm: u16) -> [u8; 4] {
    ARM_COLOURS[usize::from(arm) % ARM_COLOURS.len()]
}

fn colour(c: [u8; 4]) -> Color {
    Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])
}

#[allow(clippy::cast_possible_truncation)]
fn vec3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

#[allow(clippy::cast_possible_truncation)]
fn quaternion(pose: &Isometry3<f64>) -> Quaternion {
    let q = pose.rotation.quaternion();
    Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

/// Entity paths: one segment per name, escaped as Rerun's path syntax asks.
fn segment(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c.to_string()
            } else {
                format!("\\{c}")
            }
        })
        .collect()
}

/// What was last logged of a component, to skip unchanged poses.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Shown {
    pose: Isometry3<f64>,
    state: [u8; 4],
}

fn moved(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
    (a.translation.vector - b.translation.vector).norm() > POSE_EPSILON
        || a.rotation.angle_to(&b.rotation) > POSE_EPSILON
}

/// The bus's messages as Rerun entities (`docs/view.md` lists them):
/// static ones (table, workspace sets) when made, the rest on the
/// [`SIM_TIME`] and [`STAMP`] timelines, at the sender's stamp.
pub struct CellLog {
    rec: RecordingStream,
    /// Per component id: name, its entity-path segment, half extents.
    components: Vec<(String, String, Vector3<f64>)>,
    /// Per arm id: name and its entity-path segment.
    arms: Vec<(String, String)>,
    speed: f64,
    first_stamp_us: Option<u64>,
    shown: HashMap<u16, Shown>,
    goals: HashMap<u16, Isometry3<f64>>,
    /// Each component's last measured position, for the sub-goal lines.
    positions: HashMap<u16, Point3<f64>>,
    hands: HashMap<u16, Isometry3<f64>>,
    subgoal: HashMap<u16, (Phase, Option<u16>, bool)>,
    images: bool,
    counts: ViewCounts,
}

impl CellLog {
    /// Log the scenario's static scene (the table, each arm's workspace set)
    /// to `rec`; `speed` is the cell's `--speed`; `images`: log camera frames.
    ///
    /// # Errors
    /// `speed` is not a positive number, or Rerun refuses a record.
    pub fn new(
        rec: RecordingStream,
        scenario: &Scenario,
        speed: f64,
        images: bool,
    ) -> Result<Self> {
        if !(speed.is_finite() && speed > 0.0) {
            bail!("--speed must be a positive number, not {speed}");
        }
        let log = Self {
            rec,
            components: scenario
                .components
                .iter()
                .map(|c| (c.name.clone(), segment(&c.name), c.half_extents()))
                .collect(),
            arms: scenario
                .arms
                .iter()
                .map(|a| (a.name.clone(), segment(&a.name)))
                .collect(),
            speed,
            first_stamp_us: None,
            shown: HashMap::new(),
            goals: HashMap::new(),
            positions: HashMap::new(),
            hands: HashMap::new(),
            subgoal: HashMap::new(),
            images,
            counts: ViewCounts::default(),
        };
        log.log_static(scenario)?;
        Ok(log)
    }

    fn log_static(&self, scenario: &Scenario) -> Result<()> {
        let rec = &self.rec;
        rec.log_static("world", &ViewCoordinates::RIGHT_HAND_Z_UP())?;
        // The table: the footprint of every workspace set and goal, 10 cm
        // around, 2 cm thick, its top at the table plane.
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for a in &scenario.arms {
            lo = lo.inf(&a.workspace.min);
            hi = hi.sup(&a.workspace.max);
        }
        for c in &scenario.components {
            lo = lo.inf(&c.goal.translation.vector);
            hi = hi.sup(&c.goal.translation.vector);
        }
        if lo.iter().chain(hi.iter()).all(|v| v.is_finite()) {
            let z = scenario.sim.table_height;
            let thickness = 0.02;
            let centre = Vector3::new(
                (lo.x + hi.x) / 2.0,
                (lo.y + hi.y) / 2.0,
                z - thickness / 2.0,
            );
            let half = Vector3::new(
                (hi.x - lo.x) / 2.0 + 0.1,
                (hi.y - lo.y) / 2.0 + 0.1,
                thickness / 2.0,
            );
            rec.log_static(
                "world/table",
                &Boxes3D::from_centers_and_half_sizes([vec3(&centre)], [vec3(&half)])
                    .with_colors([colour(TABLE)])
                    .with_fill_mode(FillMode::Solid),
            )?;
        }
        rec.log_static(
            "plots/loss",
            &SeriesLines::new()
                .with_names(["normalised goal loss"])
                .with_colors([colour([0, 0, 0, 255])]),
        )?;
        for (i, a) in scenario.arms.iter().enumerate() {
            let arm = segment(&a.name);
            let c = colour(ARM_COLOURS[i % ARM_COLOURS.len()]);
            let w = &a.workspace;
            rec.log_static(
                format!("world/arms/{arm}/workspace"),
                &Boxes3D::from_mins_and_sizes([vec3(&w.min)], [vec3(&(w.max - w.min))])
                    .with_colors([c])
                    .with_fill_mode(FillMode::MajorWireframe)
                    .with_labels([format!("{} workspace", a.name)]),
            )?;
            if let Some(reach) = &w.reach {
                #[allow(clippy::cast_possible_truncation)]
                rec.log_static(
                    format!("world/arms/{arm}/reach"),
                    &Ellipsoids3D::from_centers_and_radii(
                        [vec3(&reach.base)],
                        [reach.radius as f32],
                    )
                    .with_colors([c])
                    .with_fill_mode(FillMode::MajorWireframe),
                )?;
            }
            rec.log_static(
                format!("plots/energy/{arm}"),
                &SeriesLines::new()
                    .with_names([format!("{} energy", a.name)])
                    .with_colors([c]),
            )?;
        }
        Ok(())
    }

    /// What was logged so far.
    #[must_use]
    pub fn counts(&self) -> &ViewCounts {
        &self.counts
    }

    /// The recording stream (to flush it; dropping the log closes it).
    #[must_use]
    pub fn stream(&self) -> &RecordingStream {
        &self.rec
    }

    fn set_time(&mut self, stamp_us: u64) {
        let first = *self.first_stamp_us.get_or_insert(stamp_us);
        #[allow(clippy::cast_precision_loss)]
        let since = if stamp_us >= first {
            (stamp_us - first) as f64
        } else {
            -((first - stamp_us) as f64)
        };
        self.rec
            .set_duration_secs(SIM_TIME, since * 1e-6 * self.speed);
        self.rec.set_timestamp_nanos_since_epoch(
            STAMP,
            i64::try_from(stamp_us.saturating_mul(1000)).unwrap_or(i64::MAX),
        );
    }

    /// The arm's entity-path segment; an unknown id is counted.
    fn arm_name(&mut self, id: u16) -> Option<String> {
        let name = self.arms.get(usize::from(id)).map(|(_, seg)| seg.clone());
        if name.is_none() {
            self.counts.unknown_ids += 1;
        }
        name
    }

    fn count(&mut self, what: &'static str) {
        *self.counts.logged.entry(what).or_default() += 1;
    }

    /// Log one payload as it travelled on `key`: decoded by the type its
    /// header names. Bad payloads and unknown ids are counted, never logged.
    ///
    /// # Errors
    /// Rerun refused a record (its sink is gone).
    pub fn log_payload(&mut self, key: &str, bytes: &[u8]) -> Result<()> {
        fn get<M: Message>(counts: &mut ViewCounts, bytes: &[u8]) -> Option<M> {
            match decode::<M>(bytes) {
                Ok(m) => Some(m),
                Err(e) => {
                    tracing::debug!("undecodable {}: {e}", M::NAME);
                    counts.undecodable += 1;
                    None
                }
            }
        }
        match peek_kind(bytes) {
            Some(WorldSnapshot::KIND) => {
                if let Some(m) = get::<WorldSnapshot>(&mut self.counts, bytes) {
                    self.snapshot(&m)?;
                }
            }
            Some(Progress::KIND) => {
                if let Some(m) = get::<Progress>(&mut self.counts, bytes) {
                    self.set_time(m.stamp_us);
                    self.rec
                        .log("plots/loss", &Scalars::single(m.normalised_loss))?;
                    self.count(Progress::NAME);
                }
            }
            Some(SubGoalMsg::KIND) => {
                if let Some(m) = get::<SubGoalMsg>(&mut self.counts, bytes) {
                    self.subgoal(&m)?;
                }
            }
            Some(HandStateMsg::KIND) => {
                if let Some(m) = get::<HandStateMsg>(&mut self.counts, bytes) {
                    self.hand(&m)?;
                }
            }
            Some(HandTarget::KIND) => {
                if let Some(m) = get::<HandTarget>(&mut self.counts, bytes) {
                    self.target(&m)?;
                }
            }
            Some(Frame::KIND) if self.images => {
                if let Some(m) = get::<Frame>(&mut self.counts, bytes) {
                    let camera = Keys::segment_from_end(key, 1).unwrap_or("camera");
                    self.set_time(m.stamp_us);
                    self.rec.log(
                        format!("cameras/{}/image", segment(camera)),
                        &Image::from_l8(m.pixels, [m.width, m.height]),
                    )?;
                    self.count(Frame::NAME);
                }
            }
            _ => self.counts.ignored += 1,
        }
        Ok(())
    }

    fn snapshot(&mut self, m: &WorldSnapshot) -> Result<()> {
        self.set_time(m.stamp_us);
        let pose = |p: &WirePose| p.to_isometry("pose").ok();
        for c in &m.components {
            let Some((name, path, half)) = self.components.get(usize::from(c.id)).cloned() else {
                self.counts.unknown_ids += 1;
                continue;
            };
            let (Some(now), Some(goal)) = (pose(&c.pose), pose(&c.goal)) else {
                continue;
            };
            if self.goals.get(&c.id).is_none_or(|g| moved(g, &goal)) {
                self.rec.log(
                    format!("world/goals/{path}"),
                    &Boxes3D::from_centers_and_half_sizes(
                        [vec3(&goal.translation.vector)],
                        [vec3(&half)],
                    )
                    .with_quaternions([quaternion(&goal)])
                    .with_colors([colour(GHOST)])
                    .with_fill_mode(FillMode::Solid),
                )?;
                self.goals.insert(c.id, goal);
            }
            let state = if c.stale {
                STALE
            } else if c.held_by.is_some() {
                HELD
            } else if c.placed {
                PLACED
            } else {
                FREE
            };
            self.positions
                .insert(c.id, Point3::from(now.translation.vector));
            let shown = Shown { pose: now, state };
            if self
                .shown
                .get(&c.id)
                .is_none_or(|s| s.state != state || moved(&s.pose, &now))
            {
                self.rec.log(
                    format!("world/components/{path}"),
                    &Boxes3D::from_centers_and_half_sizes(
                        [vec3(&now.translation.vector)],
                        [vec3(&half)],
                    )
                    .with_quaternions([quaternion(&now)])
                    .with_colors([colour(state)])
                    .with_fill_mode(FillMode::Solid)
                    .with_labels([name.clone()]),
                )?;
                self.shown.insert(c.id, shown);
            }
        }
        self.count(WorldSnapshot::NAME);
        Ok(())
    }

    fn hand(&mut self, m: &HandStateMsg) -> Result<()> {
        let Some(arm) = self.arm_name(m.arm) else {
            return Ok(());
        };
        let Ok(pose) = m.pose.to_isometry("hand") else {
            return Ok(());
        };
        self.set_time(m.stamp_us);
        self.hands.insert(m.arm, pose);
        let colour_of_arm = arm_colour(m.arm);
        self.rec.log(
            format!("world/arms/{arm}/hand"),
            &Transform3D::from_translation_rotation(
                vec3(&pose.translation.vector),
                quaternion(&pose),
            ),
        )?;
        self.rec.log(
            format!("world/arms/{arm}/hand"),
            &TransformAxes3D::new(AXIS_LENGTH),
        )?;
        // Two fingers along the hand's y axis, below its origin.
        let width = if m.gripper_closed {
            CLOSED_WIDTH
        } else {
            OPEN_WIDTH
        };
        let finger = [0.008_f32, 0.008, 0.03];
        #[allow(clippy::cast_possible_truncation)]
        let y = (width / 2.0) as f32;
        let fingers = if m.halted {
            [255, 0, 0, 255]
        } else {
            colour_of_arm
        };
        self.rec.log(
            format!("world/arms/{arm}/hand/gripper"),
            &Boxes3D::from_centers_and_half_sizes(
                [[0.0, -y, -0.03], [0.0, y, -0.03]],
                [finger, finger],
            )
            .with_colors([colour(fingers)])
            .with_fill_mode(FillMode::Solid),
        )?;
        self.count(HandStateMsg::NAME);
        Ok(())
    }

    fn target(&mut self, m: &HandTarget) -> Result<()> {
        let Some(arm) = self.arm_name(m.arm) else {
            return Ok(());
        };
        let Ok(pose) = m.pose.to_isometry("target") else {
            return Ok(());
        };
        self.set_time(m.stamp_us);
        self.rec.log(
            format!("world/arms/{arm}/target"),
            &Points3D::new([vec3(&pose.translation.vector)])
                .with_radii([0.006])
                .with_colors([colour(arm_colour(m.arm))]),
        )?;
        self.count(HandTarget::NAME);
        Ok(())
    }

    fn subgoal(&mut self, m: &SubGoalMsg) -> Result<()> {
        let Some(arm) = self.arm_name(m.arm) else {
            return Ok(());
        };
        let component = match m.component {
            None => "none".to_owned(),
            Some(c) => match self.components.get(usize::from(c)) {
                Some((name, _, _)) => format!("{name} (id {c})"),
                None => {
                    self.counts.unknown_ids += 1;
                    return Ok(());
                }
            },
        };
        self.set_time(m.stamp_us);
        if m.energy.is_finite() {
            self.rec
                .log(format!("plots/energy/{arm}"), &Scalars::single(m.energy))?;
        }
        let now = (m.phase, m.component, m.holding);
        if self.subgoal.get(&m.arm) != Some(&now) {
            let arm_name = self.arms.get(usize::from(m.arm)).map_or("", |(n, _)| n);
            let text = format!(
                "**{arm_name}** — phase **{}**\n\nsub-goal: {component}{}\n\nenergy: {:.4}\n\nsnapshot: {}",
                m.phase.as_str(),
                if m.holding { ", held" } else { "" },
                m.energy,
                m.snapshot_seq,
            );
            self.rec.log(
                format!("arms/{arm}/subgoal"),
                &TextDocument::from_markdown(text),
            )?;
            self.subgoal.insert(m.arm, now);
        }
        // A line from the hand to its sub-goal component, labelled with the phase.
        let line = format!("world/arms/{arm}/subgoal");
        match (
            m.component.and_then(|c| self.positions.get(&c)),
            self.hands.get(&m.arm),
        ) {
            (Some(part), Some(hand)) => {
                let from = vec3(&hand.translation.vector);
                let to = vec3(&part.coords);
                self.rec.log(
                    line,
                    &LineStrips3D::new([[from, to]])
                        .with_colors([colour(arm_colour(m.arm))])
                        .with_labels([m.phase.as_str()]),
                )?;
            }
            _ => self.rec.log(line, &Clear::flat())?,
        }
        self.count(SubGoalMsg::NAME);
        Ok(())
    }
}

/// The speed a recording's metadata names (`bgbg record --speed`).
fn recorded_speed(metadata: &std::collections::BTreeMap<String, String>) -> Option<f64> {
    metadata.get("speed").and_then(|s| s.parse().ok())
}

/// Run `bgbg view`: from `--from`'s recording, or live until `--duration`,
/// SIGINT or SIGTERM. Prints what it logged.
///
/// # Errors
/// Unreadable scenario or recording, no viewer at `--connect`, an unwritable
/// `--save` file, or a bus failure.
pub async fn view(args: &ViewArgs) -> Result<()> {
    let recording = match &args.from {
        Some(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let inspection = crate::recording::inspect::inspect(&bytes)
                .with_context(|| format!("reading {}", path.display()))?;
            Some((bytes, inspection.metadata))
        }
        None => None,
    };
    let scenario = match (&args.scenario, &recording, &args.from) {
        (Some(path), _, _) => load_scenario(path)?,
        (None, Some((_, metadata)), Some(from)) => {
            if let Some(text) = metadata.get(SCENARIO_TEXT) {
                Scenario::parse(text, &format!("the scenario in {}", from.display()))?
            } else if let Some(path) = metadata.get("scenario") {
                load_scenario(Path::new(path)).context(
                    "the recording names this scenario without its text: give --scenario",
                )?
            } else {
                bail!("the recording names no scenario: give --scenario")
            }
        }
        _ => load_scenario(Path::new("scenarios/square.toml"))?,
    };
    let rec = open_stream(args, &scenario)?;
    let log = match &recording {
        Some((bytes, metadata)) => {
            let speed = args
                .speed
                .or_else(|| recorded_speed(metadata))
                .unwrap_or(1.0);
            let mut log = CellLog::new(rec, &scenario, speed, args.images)?;
            for m in crate::recording::replay::plan(bytes, &[])? {
                log.log_payload(&m.key, &m.payload)?;
            }
            log
        }
        None => live(args, &scenario, rec).await?,
    };
    log.stream()
        .flush_with_timeout(FLUSH_TIMEOUT)
        .map_err(|e| anyhow::anyhow!("sending the last messages to Rerun: {e}"))?;
    let counts = log.counts().clone();
    // Dropping the stream closes its sink: the file is whole from here on.
    drop(log);
    out!("{counts}");
    if let Some(path) = &args.save {
        let summary = rrd_summary(path)?;
        out!(
            "wrote {}: {} entities, {} rows (read back with Rerun's decoder)",
            path.display(),
            summary.entities.len(),
            summary.rows_under("/")
        );
    }
    Ok(())
}

/// The viewer's layout: the 3D view of `world` on the left, two thirds of
/// the width; on the right the loss, the arms' energies and each arm's
/// sub-goal text; the `sim_time` timeline selected, its cursor following the
/// newest data (a file opens at its end, the assembled cell).
fn layout(scenario: &Scenario) -> Blueprint {
    let texts: Vec<ContainerLike> = scenario
        .arms
        .iter()
        .map(|a| {
            TextDocumentView::new(format!("{} sub-goal", a.name))
                .with_origin(format!("/arms/{}/subgoal", segment(&a.name)))
                .into()
        })
        .collect();
    let right = Vertical::new([
        TimeSeriesView::new("normalised goal loss")
            .with_origin("/plots/loss")
            .into(),
        TimeSeriesView::new("energy of each arm's sub-goal")
            .with_origin("/plots/energy")
            .into(),
        Horizontal::new(texts).into(),
    ]);
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("cell").with_origin("/world").into(),
            right.into(),
        ])
        .with_column_shares([2.0, 1.0]),
    )
    .with_time_panel(
        TimePanel::new()
            .with_timeline(SIM_TIME)
            .with_play_state(PlayState::Following),
    )
    .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
    .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
}

/// How long the view waits for its last messages to reach the viewer.
const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

/// A viewer listens at `url` (`rerun+http://HOST:PORT/proxy`): else a clear
/// error now, rather than an SDK that retries while the view's messages are
/// dropped.
fn viewer_listens(url: &str) -> Result<()> {
    use std::net::ToSocketAddrs as _;
    let authority = url
        .split_once("://")
        .map_or(url, |(_, rest)| rest)
        .split('/')
        .next()
        .unwrap_or_default();
    let addrs: Vec<_> = authority
        .to_socket_addrs()
        .with_context(|| format!("{url} names no host and port"))?
        .collect();
    let timeout = std::time::Duration::from_secs(2);
    if addrs
        .iter()
        .any(|a| std::net::TcpStream::connect_timeout(a, timeout).is_ok())
    {
        Ok(())
    } else {
        bail!(
            "no Rerun viewer listens at {url}: start one (`rerun`, of rerun-sdk=={RERUN_VERSION}) \
             or write a file with --save"
        )
    }
}

fn load_scenario(path: &Path) -> Result<Scenario> {
    Scenario::load(path).with_context(|| format!("loading the scenario {}", path.display()))
}

fn open_stream(args: &ViewArgs, scenario: &Scenario) -> Result<RecordingStream> {
    let builder = RecordingStreamBuilder::new("bgbg")
        .recording_name(format!("bgbg {}", scenario.name))
        .with_blueprint(layout(scenario));
    Ok(match (&args.save, &args.connect) {
        (Some(path), _) => builder
            .save(path)
            .with_context(|| format!("creating {}", path.display()))?,
        (None, url) => {
            let url = url.clone().unwrap_or_else(|| DEFAULT_VIEWER.to_owned());
            viewer_listens(&url)?;
            builder
                .connect_grpc_opts(url.clone())
                .with_context(|| format!("connecting to a Rerun viewer at {url}"))?
        }
    })
}

/// The speed the cell's world-state runs at (its status field `speed`),
/// asked for at most `timeout`.
async fn cell_speed(node: &Node, keys: &Keys, timeout: std::time::Duration) -> Option<f64> {
    let statuses = crate::cell::statuses(node.session(), keys, timeout)
        .await
        .ok()?;
    statuses.iter().find_map(|(_, text)| {
        let v: serde_json::Value = serde_json::from_str(text).ok()?;
        if v.get("role")?.as_str()? != Role::WorldState.as_str() {
            return None;
        }
        v.get("speed")?.as_f64()
    })
}

async fn live(args: &ViewArgs, scenario: &Scenario, rec: RecordingStream) -> Result<CellLog> {
    let keys = args.cell.keys()?;
    let node = join_as_tool(&keys, &args.cell.hub, "view").await?;
    // The cell's speed from its world-state, which may still be starting:
    // asked for up to 10 s before the view subscribes.
    let speed = match args.speed {
        Some(s) => s,
        None => {
            let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(10);
            loop {
                if let Some(s) =
                    cell_speed(&node, &keys, std::time::Duration::from_millis(300)).await
                {
                    break s;
                }
                if tokio::time::Instant::now() > deadline {
                    tracing::warn!(
                        "no world-state answered with its speed in 10 s: sim_time at speed 1 \
                         (give --speed)"
                    );
                    break 1.0;
                }
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            }
        }
    };
    let key = keys.all();
    let sub = node
        .session()
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("subscribe {key}: {e}"))?;
    let mut log = CellLog::new(rec, scenario, speed, args.images)?;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    let deadline = deadline_in(args.duration);
    loop {
        tokio::select! {
            () = until(deadline) => break,
            _ = tokio::signal::ctrl_c() => break,
            _ = term.recv() => break,
            sample = sub.recv_async() => {
                let Ok(sample) = sample else { break };
                let bytes = sample.payload().to_bytes();
                log.log_payload(sample.key_expr().as_str(), &bytes)?;
                node.count("logged");
            }
        }
    }
    Ok(log)
}

/// Rows of one entity in an `.rrd` file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EntityRows {
    /// Static rows (timeless: the table, the workspace sets).
    pub static_rows: usize,
    /// Rows on the timelines.
    pub temporal_rows: usize,
}

/// What an `.rrd` file's recording holds (its blueprint, the layout, not
/// counted), read with Rerun's own decoder.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RrdSummary {
    /// Rows per entity path (`/world/table`, …).
    pub entities: std::collections::BTreeMap<String, EntityRows>,
    /// Names of the timelines.
    pub timelines: std::collections::BTreeSet<String>,
    /// Earliest and latest time of each timeline, in its unit (ns for
    /// [`SIM_TIME`] and [`STAMP`]).
    pub spans: std::collections::BTreeMap<String, (i64, i64)>,
}

impl RrdSummary {
    /// All rows of entities whose path starts with `prefix`.
    #[must_use]
    pub fn rows_under(&self, prefix: &str) -> usize {
        self.entities
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, r)| r.static_rows + r.temporal_rows)
            .sum()
    }
}

/// Read an `.rrd` file with Rerun's decoder (`re_log_encoding`, the one its
/// viewer uses) and count rows per entity.
///
/// # Errors
/// The file cannot be read or is not an `.rrd` file of a version this SDK
/// reads.
pub fn rrd_summary(path: &std::path::Path) -> Result<RrdSummary> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut summary = RrdSummary::default();
    for msg in re_log_encoding::DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg = msg.with_context(|| format!("decoding {}", path.display()))?;
        summary
            .add(&msg)
            .with_context(|| format!("a chunk of {}", path.display()))?;
    }
    Ok(summary)
}

impl RrdSummary {
    /// Count one of Rerun's log messages (a chunk of rows; other messages
    /// carry no rows).
    ///
    /// # Errors
    /// A chunk that does not decode.
    pub fn add(&mut self, msg: &re_log_types::LogMsg) -> Result<()> {
        if let re_log_types::LogMsg::ArrowMsg(store, arrow) = msg {
            // The viewer's layout travels in a blueprint store of its own.
            if store.kind() != re_log_types::StoreKind::Recording {
                return Ok(());
            }
            let chunk = re_chunk::Chunk::from_arrow_msg(arrow)?;
            let rows = self
                .entities
                .entry(chunk.entity_path().to_string())
                .or_default();
            if chunk.is_static() {
                rows.static_rows += chunk.num_rows();
            } else {
                rows.temporal_rows += chunk.num_rows();
            }
            for (name, column) in chunk.timelines() {
                let range = column.time_range();
                let (lo, hi) = (range.min().as_i64(), range.max().as_i64());
                self.timelines.insert(name.to_string());
                let span = self.spans.entry(name.to_string()).or_insert((lo, hi));
                *span = (span.0.min(lo), span.1.max(hi));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{encode, SnapshotComponent};

    fn square() -> Scenario {
        Scenario::load(&PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/square.toml"
        )))
        .expect("the square")
    }

    fn logged(f: impl FnOnce(&mut CellLog)) -> (ViewCounts, RrdSummary) {
        let (rec, storage) = RecordingStreamBuilder::new("test")
            .memory()
            .expect("stream");
        let mut log = CellLog::new(rec, &square(), 10.0, false).expect("log");
        f(&mut log);
        let counts = log.counts().clone();
        let mut summary = RrdSummary::default();
        for m in storage.take() {
            summary.add(&m).expect("chunk");
        }
        (counts, summary)
    }

    fn snapshot(scenario: &Scenario, stamp_us: u64, dx: f64) -> WorldSnapshot {
        WorldSnapshot {
            seq: 1,
            stamp_us,
            components: scenario
                .components
                .iter()
                .map(|c| {
                    let mut pose = c.goal;
                    pose.translation.vector.x += dx;
                    SnapshotComponent {
                        id: c.id.0,
                        pose: WirePose::from_isometry(&pose),
                        goal: WirePose::from_isometry(&c.goal),
                        goal_loss: 0.0,
                        placed: dx == 0.0,
                        held_by: None,
                        stale: false,
                    }
                })
                .collect(),
        }
    }

    #[test]
    fn a_snapshot_logs_every_component_and_its_goal_and_unchanged_ones_are_skipped() {
        let scenario = square();
        let n = scenario.components.len();
        let (counts, summary) = logged(|log| {
            for (i, dx) in [(0, 0.1), (1, 0.1), (2, 0.0)] {
                let m = snapshot(&scenario, 1_000_000 + i * 100_000, dx);
                log.log_payload("bgbg/world/snapshot", &encode(&m).expect("encode"))
                    .expect("logged");
            }
        });
        assert_eq!(counts.logged.get(WorldSnapshot::NAME), Some(&3));
        // First pose, the same again (skipped), then moved onto the goal.
        assert_eq!(summary.rows_under("/world/components/"), 2 * n);
        // Goals never moved: logged once each.
        assert_eq!(summary.rows_under("/world/goals/"), n);
        let first = &scenario.components[0].name;
        assert_eq!(
            summary.entities[&format!("/world/components/{first}")].temporal_rows,
            2
        );
        assert!(summary.timelines.contains(SIM_TIME), "{summary:?}");
        assert!(summary.timelines.contains(STAMP), "{summary:?}");
        for arm in &scenario.arms {
            let rows = summary.entities[&format!("/world/arms/{}/workspace", arm.name)];
            assert_eq!(rows.static_rows, 1, "{rows:?}");
        }
        assert_eq!(summary.entities["/world/table"].static_rows, 1);
    }

    #[test]
    fn bad_payloads_and_unknown_ids_are_counted_and_not_logged() {
        let scenario = square();
        let (counts, summary) = logged(|log| {
            let good = SubGoalMsg {
                arm: 0,
                seq: 1,
                stamp_us: 5,
                component: Some(1),
                energy: 0.5,
                holding: false,
                phase: Phase::Approach,
                snapshot_seq: 1,
            };
            let mut bytes = encode(&good).expect("encode");
            log.log_payload("k", &bytes).expect("logged");
            // The same again: energy logged, the text not (nothing changed).
            log.log_payload("k", &bytes).expect("logged");
            // Cut short, garbage, another tool's sample.
            bytes.truncate(bytes.len() - 3);
            log.log_payload("k", &bytes).expect("logged");
            log.log_payload("k", b"hello").expect("logged");
            let unknown_arm = SubGoalMsg {
                arm: 7,
                ..good.clone()
            };
            log.log_payload("k", &encode(&unknown_arm).expect("e"))
                .expect("logged");
            let unknown_part = SubGoalMsg {
                component: Some(999),
                ..good.clone()
            };
            log.log_payload("k", &encode(&unknown_part).expect("e"))
                .expect("logged");
            let nan = SubGoalMsg {
                energy: f64::NAN,
                ..good
            };
            log.log_payload("k", &encode(&nan).expect("e"))
                .expect("logged");
        });
        assert_eq!(counts.logged.get(SubGoalMsg::NAME), Some(&2), "{counts}");
        assert_eq!(counts.undecodable, 2, "{counts}");
        assert_eq!(counts.unknown_ids, 2, "{counts}");
        assert_eq!(counts.ignored, 1, "{counts}");
        let arm = &scenario.arms[0].name;
        assert_eq!(
            summary.entities[&format!("/plots/energy/{arm}")].temporal_rows,
            2
        );
        assert_eq!(
            summary.entities[&format!("/arms/{arm}/subgoal")].temporal_rows,
            1
        );
    }

    #[test]
    fn a_bad_speed_is_refused() {
        let (rec, _storage) = RecordingStreamBuilder::new("test")
            .memory()
            .expect("stream");
        for speed in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(CellLog::new(rec.clone(), &square(), speed, false).is_err());
        }
    }
}
