//! The `tag-filter` process: detections and frames from every camera in,
//! filtered component poses out on `<prefix>/tags/components`. A thin loop:
//! it moves messages between the bus and [`Perception::step`], where all of
//! the filtering is.

use std::path::PathBuf;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{ComponentPoses, Detections, Frame, Keys, Node, Queue, Role, WorldSnapshot};
use clap::Parser;
use world_state::Scenario;

use crate::camera::Intrinsics;
use crate::perception::{Input, Output, Perception, Settings, SettingsError};

/// tag-filter: AprilTag detections to filtered component poses.
#[derive(Debug, Parser)]
#[command(
    name = "tag-filter",
    version,
    about,
    after_help = "Images: `tag-filter detect IMAGE... [--json]`; figures: `tag-filter bench` (each has --help)."
)]
pub struct Args {
    /// Scenario file (TOML): cameras, tags and their offsets.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Largest disagreement of a tag with its component's consensus, m.
    #[arg(long, default_value_t = 0.02)]
    pub max_position_error: f64,
    /// Largest angular disagreement, degrees.
    #[arg(long, default_value_t = 5.0)]
    pub max_angle_error_deg: f64,
    /// Detector decimation for camera frames (1 = full resolution).
    #[arg(long, default_value_t = 2.0)]
    pub decimate: f32,
    /// The AprilTag library's worker threads for camera frames (1 to 64).
    #[arg(long, default_value_t = 1)]
    pub threads: u16,
    /// Track: detect in camera frames only around the tags of components
    /// whose pose is known (their last estimate; world-state's, from the
    /// hand, for a carried part), and in the whole frame every
    /// `--full-frame-every` frames of a camera and while a component has no
    /// pose yet (docs/perception.md).
    #[arg(long)]
    pub track: bool,
    /// With `--track`: every how many frames of a camera the whole frame is
    /// read.
    #[arg(long, default_value_t = 5)]
    pub full_frame_every: u32,
    /// With `--track`: how far a resting part may have moved since its last
    /// estimate and still be found in its region, m.
    #[arg(long, default_value_t = 0.03)]
    pub track_margin: f64,
    /// With `--track`: the same for a carried part, from world-state's pose
    /// of it (its hand's, at the last snapshot), m.
    #[arg(long, default_value_t = 0.12)]
    pub held_margin: f64,
    /// Tags detected in a frame with a lower decision margin (the C
    /// library's, grey levels) are left out.
    #[arg(long, default_value_t = crate::perception::MIN_DECISION_MARGIN)]
    pub min_decision_margin: f64,
    /// Estimates whose RMS reprojection error is larger are refused, pixels.
    #[arg(long, default_value_t = 3.0)]
    pub max_reprojection_px: f64,
    /// Estimates at least this ambiguous (best / second planar solution's
    /// error) are refused when nothing but the fit chose between the two.
    #[arg(long, default_value_t = 0.8)]
    pub max_ambiguity: f64,
    /// A bundle's tags whose distance between centres differs from the
    /// model's by more are dropped before the joint solve, m.
    #[arg(long, default_value_t = 0.02)]
    pub bundle_max_distance_error: f64,
    /// The same for the angle between tags' rotations of their component,
    /// degrees.
    #[arg(long, default_value_t = 20.0)]
    pub bundle_max_angle_error_deg: f64,
    /// The filter's outlier gate on position, m.
    #[arg(long, default_value_t = 0.05)]
    pub gate_position: f64,
    /// The filter's outlier gate on yaw, degrees.
    #[arg(long, default_value_t = 20.0)]
    pub gate_yaw_deg: f64,
    /// Gate rejections in a row after which a component's filter starts
    /// again at the measurement (the part moved); 0, the default: no gate
    /// (3 is the gate's own setting; docs/perception.md says why it is off).
    #[arg(long, default_value_t = 0)]
    pub gate_reinit_after: u32,
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

impl Args {
    /// The filter's settings from the flags, for `scenario` (whose camera
    /// rate, at `--speed`, is the filter's nominal frame period), checked.
    ///
    /// # Errors
    /// [`SettingsError`] naming the first flag out of range.
    pub fn settings(&self, scenario: &Scenario) -> Result<Settings, SettingsError> {
        let settings = Settings {
            max_position_error: self.max_position_error,
            max_angle_error_deg: self.max_angle_error_deg,
            decimate: self.decimate,
            threads: self.threads,
            track: self.track,
            full_frame_every: self.full_frame_every,
            track_margin: self.track_margin,
            held_margin: self.held_margin,
            frame_period_s: self.bus.period(scenario.runtime.camera_hz).as_secs_f64(),
            min_decision_margin: self.min_decision_margin,
            max_reprojection_px: self.max_reprojection_px,
            max_ambiguity: self.max_ambiguity,
            bundle_max_distance_error: self.bundle_max_distance_error,
            bundle_max_angle_error_deg: self.bundle_max_angle_error_deg,
            gate_position: self.gate_position,
            gate_yaw_deg: self.gate_yaw_deg,
            gate_reinit_after: self.gate_reinit_after,
        };
        settings.validate()?;
        Ok(settings)
    }
}

/// Each camera's intrinsics, in the scenario's order (reading calibration
/// files).
///
/// # Errors
/// [`SettingsError::Camera`] for the first camera without usable ones.
pub fn intrinsics(scenario: &Scenario) -> Result<Vec<Intrinsics>, SettingsError> {
    scenario
        .perception
        .cameras
        .iter()
        .map(|c| {
            Intrinsics::of_camera(c).map_err(|source| SettingsError::Camera {
                camera: c.name.clone(),
                source,
            })
        })
        .collect()
}

/// The camera a message came from: its key's segment before the last
/// (`<prefix>/camera/<camera>/detections`, `.../image`).
fn camera_of(key: &str) -> String {
    Keys::segment_from_end(key, 1).unwrap_or("").to_owned()
}

/// A step's status into the node's.
fn report(node: &Node, out: &Output) {
    for (counter, n) in &out.counts {
        for _ in 0..*n {
            node.count(counter);
        }
    }
    for e in &out.errors {
        node.set_error(e.clone());
    }
}

/// Run the filter.
///
/// # Errors
/// Bad scenario or flags, or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let settings = args.settings(&scenario)?;
    let period = args.bus.period(scenario.runtime.camera_hz);
    let cameras = scenario.perception.cameras.len();
    let lenses = intrinsics(&scenario)?;
    let mut perception = Perception::new(scenario, lenses, settings)?;
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::TagFilter, "main")
        .await
        .context("joining the bus")?;
    let detections = node
        .subscriber::<Detections>(keys.all_detections(), Queue::Fifo(256))
        .await
        .context("subscribing to detections")?;
    // Camera frames (`--camera synthetic` in a simulated cell, or a camera
    // process): only the latest frame of each camera is kept. A ring, not a
    // queue: while a frame is being detected, newer ones replace older ones
    // instead of waiting behind them (a queue of 4 made poses 0.6 s old).
    let images = node
        .subscriber::<Frame>(keys.all_images(), Queue::Latest(2 * cameras.max(1)))
        .await
        .context("subscribing to frames")?;
    // What world-state holds: parts no hand holds are solved at rest on a
    // support (crate::rest); the newest few snapshots are enough.
    let snapshots = node
        .subscriber::<WorldSnapshot>(keys.world_snapshot(), Queue::Latest(4))
        .await
        .context("subscribing to snapshots")?;
    let publisher = node
        .publisher::<ComponentPoses>(keys.tags_components())
        .await?;
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let mut publish_every = tokio::time::interval(period);
    publish_every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tracing::info!(
        tags = perception.tag_count(),
        cameras = perception.camera_count(),
        "tag filter running"
    );
    // Woken by the first detections or frame to arrive, so that a pose is
    // published as soon as its frame is solved (waiting for a fixed tick
    // instead cost up to a camera period: 46 ms median at 10 Hz,
    // docs/perception.md); the tick only publishes the staleness of a cell
    // whose cameras have gone quiet.
    let (mut detections_open, mut images_open) = (true, true);
    loop {
        let mut input = Input::default();
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = publish_every.tick() => {}
            m = detections.recv_keyed(), if detections_open => match m {
                Some((key, m)) => input.detections.push((camera_of(&key), m)),
                None => detections_open = false,
            },
            m = images.recv_keyed(), if images_open => match m {
                Some((key, m)) => input.frames.push((camera_of(&key), m)),
                None => images_open = false,
            },
        }
        if !input.is_empty() {
            publish_every.reset();
        }
        input.detections.extend(
            std::iter::from_fn(|| detections.try_recv_keyed()).map(|(k, m)| (camera_of(&k), m)),
        );
        input.snapshots.extend(snapshots.drain());
        input.frames.extend(
            std::iter::from_fn(|| images.try_recv_keyed()).map(|(k, m)| (camera_of(&k), m)),
        );
        let out = perception.step(input, bus::now_us);
        report(&node, &out);
        let Some(poses) = &out.poses else {
            continue;
        };
        if let Err(e) = publisher.put(poses).await {
            node.set_error(format!("publish: {e}"));
        }
        for (field, value) in out.fields() {
            node.set_field(field, value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Scenario {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/square.toml");
        Scenario::load(std::path::Path::new(path)).expect("square")
    }

    fn args(flags: &[&str]) -> Args {
        let mut line = vec!["tag-filter", "--scenario", "square.toml"];
        line.extend_from_slice(flags);
        Args::try_parse_from(line).expect("flags parse")
    }

    #[test]
    fn flags_become_settings_at_the_cells_speed_and_bad_ones_are_named() {
        let s = square();
        let settings = args(&["--track", "--decimate", "1", "--speed", "2"])
            .settings(&s)
            .expect("settings");
        assert!(settings.track);
        assert!((settings.decimate - 1.0).abs() < f32::EPSILON);
        let period = 1.0 / (2.0 * s.runtime.camera_hz);
        assert!(
            (settings.frame_period_s - period).abs() < 1e-9,
            "nanoseconds"
        );
        assert_eq!(
            settings.max_position_error,
            Settings::default().max_position_error
        );
        let e = args(&["--held-margin=-1"])
            .settings(&s)
            .expect_err("a negative margin");
        assert_eq!(
            e.to_string(),
            "--held-margin: -1 is not a distance in metres"
        );
        // The quality flags' defaults are the settings' defaults.
        let defaults = args(&[]).settings(&s).expect("settings");
        let expected = Settings {
            frame_period_s: defaults.frame_period_s,
            ..Settings::default()
        };
        assert_eq!(defaults, expected);
        let e = args(&["--max-ambiguity", "1.5"])
            .settings(&s)
            .expect_err("an ambiguity above 1");
        assert!(e.to_string().starts_with("--max-ambiguity: 1.5"), "{e}");
        let e = args(&["--min-decision-margin=-1"])
            .settings(&s)
            .expect_err("a negative floor");
        assert!(
            e.to_string().starts_with("--min-decision-margin: -1"),
            "{e}"
        );
        let e = args(&["--max-position-error", "NaN"])
            .settings(&s)
            .expect_err("NaN");
        assert!(
            e.to_string().starts_with("--max-position-error: NaN"),
            "{e}"
        );
    }
}
