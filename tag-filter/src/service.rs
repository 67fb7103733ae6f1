//! The `tag-filter` process: detections from every camera in, filtered
//! component poses out on `<prefix>/tags/components`.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{
    ComponentPose, ComponentPoses, Detections, Frame, Keys, Node, Role, WirePose, WorldSnapshot,
};
use clap::Parser;
use nalgebra::Isometry3;
use world_state::{ComponentId, Scenario};
use zenoh::handlers::{FifoChannel, RingChannel};

use crate::apriltag::{Detector, DetectorConfig, Family, GreyView};
use crate::bundle::{estimate, TablePrior, TagModel};
use crate::camera::{frame_camera_pose, Intrinsics};
use crate::detect::reject_duplicates;
use crate::filter::{AlphaBeta, Gains};
use crate::fusion::{component_from_tag, fuse, Consistency};
use crate::pose::Choice;
use crate::rest::{support_prior, Holds};
use crate::track::{detect_in, merge, tag_regions, Schedule};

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
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// One frame's estimates of each component's pose, weighted.
type Estimates = HashMap<ComponentId, Vec<(Isometry3<f64>, f64)>>;

/// Run the filter.
///
/// # Errors
/// Bad scenario or a bus failure at start.
pub async fn run(args: Args) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let keys = args.bus.keys()?;
    let node = Node::open(&args.bus.member(), keys.clone(), Role::TagFilter, "main")
        .await
        .context("joining the bus")?;
    let detections = node
        .session()
        .declare_subscriber(keys.all_detections())
        .with(FifoChannel::new(256))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    // Camera frames (`--camera synthetic` in a simulated cell, or a camera
    // process): only the latest frame of each camera is kept. A ring, not a
    // queue: while a frame is being detected, newer ones replace older ones
    // instead of waiting behind them (a queue of 4 made poses 0.6 s old).
    let images = node
        .session()
        .declare_subscriber(keys.all_images())
        .with(RingChannel::new(
            2 * scenario.perception.cameras.len().max(1),
        ))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    // What world-state holds: parts no hand holds are solved at rest on a
    // support (crate::rest); the newest few snapshots are enough.
    let snapshots = node
        .session()
        .declare_subscriber(keys.world_snapshot())
        .with(RingChannel::new(4))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let mut holds = Holds::default();
    // With `--track`: when to read whole frames.
    let mut schedule = Schedule::new(args.full_frame_every);
    for (name, value) in [
        ("track_margin", args.track_margin),
        ("held_margin", args.held_margin),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            anyhow::bail!(
                "--{}: {value} is not a distance in metres",
                name.replace('_', "-")
            );
        }
    }
    let mut detector = Detector::new(
        &[Family::Tag36h11],
        DetectorConfig {
            quad_decimate: args.decimate,
            ..DetectorConfig::default()
        },
    )?;
    let intrinsics: HashMap<&str, Intrinsics> = scenario
        .perception
        .cameras
        .iter()
        .map(|c| {
            Intrinsics::of_camera(c)
                .map(|i| (c.name.as_str(), i))
                .with_context(|| format!("camera {}", c.name))
        })
        .collect::<Result<_>>()?;
    // Each component's tags, as the bundle solver wants them.
    let mut models: Vec<Vec<TagModel>> = vec![Vec::new(); scenario.components.len()];
    for t in &scenario.perception.tags {
        models[usize::from(t.component.0)].push(TagModel {
            id: t.id,
            size: t.size,
            offset: t.offset,
        });
    }
    let choice = Choice::default();
    let publisher = node
        .publisher::<ComponentPoses>(keys.tags_components())
        .await?;
    let tags: HashMap<u32, (ComponentId, Isometry3<f64>)> = scenario
        .perception
        .tags
        .iter()
        .map(|t| (t.id, (t.component, t.offset)))
        .collect();
    let cameras: HashMap<&str, &world_state::CameraSpec> = scenario
        .perception
        .cameras
        .iter()
        .map(|c| (c.name.as_str(), c))
        .collect();
    let limits = Consistency {
        max_position_error: args.max_position_error,
        max_angle_error: args.max_angle_error_deg.to_radians(),
    };
    // Frame stamps are wall-clock: at `--speed K` frames come K times as
    // often, and the gains are meant for that period.
    let gains = Gains {
        period_s: args.bus.period(scenario.runtime.camera_hz).as_secs_f64(),
        ..Gains::default()
    };
    let stale_us = scenario.runtime.perception_stale_ms * 1000;
    // A part is stale when not seen for `perception_stale_ms`, or for three
    // frame intervals of the camera that saw it last, whichever is longer:
    // a camera at 2 frames a second (six synthetic cameras sharing two
    // cores) looks at a part every half second, and one dropped frame must
    // not stop the arms.
    let mut frame_interval_us: HashMap<String, (u64, f64)> = HashMap::new();
    let mut seen_by: Vec<Option<String>> = vec![None; scenario.components.len()];
    let mut filters: Vec<Option<(AlphaBeta, u64)>> = vec![None; scenario.components.len()];
    let mut seq = 0u64;
    let gone = launcher_gone(&node, args.bus.exit_with_launcher);
    tokio::pin!(gone);
    let mut publish_every = tokio::time::interval(args.bus.period(scenario.runtime.camera_hz));
    publish_every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tracing::info!(
        tags = tags.len(),
        cameras = cameras.len(),
        "tag filter running"
    );
    // Woken by the first detections or frame to arrive, so that a pose is
    // published as soon as its frame is solved (waiting for a fixed tick
    // instead cost up to a camera period: 46 ms median at 10 Hz,
    // docs/perception.md); the tick only publishes the staleness of a cell
    // whose cameras have gone quiet.
    let (mut detections_open, mut images_open) = (true, true);
    let mut last_frame: HashMap<String, u64> = HashMap::new();
    loop {
        let mut first_detections = None;
        let mut first_image = None;
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = publish_every.tick() => {}
            s = detections.recv_async(), if detections_open => match s {
                Ok(s) => first_detections = Some(s),
                Err(_) => detections_open = false,
            },
            s = images.recv_async(), if images_open => match s {
                Ok(s) => first_image = Some(s),
                Err(_) => images_open = false,
            },
        }
        if first_detections.is_some() || first_image.is_some() {
            publish_every.reset();
        }
        // Estimates per frame: (stamp, the camera when tag-filter detected
        // the frame itself, per component [(pose, weight)]).
        let mut frames: Vec<(u64, Option<String>, Estimates)> = Vec::new();
        let pending = std::iter::from_fn(|| detections.try_recv().ok().flatten());
        for sample in first_detections.into_iter().chain(pending) {
            let Some(frame) = node.decode_sample::<Detections>(&sample) else {
                continue;
            };
            let camera_name = Keys::segment_from_end(sample.key_expr().as_str(), 1).unwrap_or("");
            let Some(camera) = cameras.get(camera_name).map(|c| &c.pose) else {
                node.count("unknown_camera");
                continue;
            };
            let mut per_component = Estimates::new();
            for tag in &frame.tags {
                let Some((component, offset)) = tags.get(&tag.tag_id) else {
                    node.count("unknown_tag");
                    continue;
                };
                let Ok(in_camera) = tag.pose.to_isometry("tag") else {
                    continue;
                };
                per_component.entry(*component).or_default().push((
                    component_from_tag(camera, &in_camera, offset),
                    tag.quality.max(1e-3),
                ));
            }
            frames.push((frame.stamp_us, None, per_component));
        }
        for sample in std::iter::from_fn(|| snapshots.try_recv().ok().flatten()) {
            if let Some(snapshot) = node.decode_sample::<WorldSnapshot>(&sample) {
                holds.on_snapshot(&snapshot, scenario.components.len());
            }
        }
        // Frames: the latest per camera; older ones are dropped (counted).
        let mut latest: HashMap<String, Frame> = HashMap::new();
        let pending = std::iter::from_fn(|| images.try_recv().ok().flatten());
        for sample in first_image.into_iter().chain(pending) {
            let Some(frame) = node.decode_sample::<Frame>(&sample) else {
                continue;
            };
            let camera_name = Keys::segment_from_end(sample.key_expr().as_str(), 1)
                .unwrap_or("")
                .to_owned();
            latest.insert(camera_name, frame);
        }
        let mut names: Vec<String> = latest.keys().cloned().collect();
        names.sort();
        for name in names {
            let Some(frame) = latest.remove(&name) else {
                continue;
            };
            // Frames skipped for this one: replaced in the ring or in the
            // batch, or lost on the way (the camera numbers its frames).
            let last = last_frame.entry(name.clone()).or_insert(frame.seq);
            for _ in last.saturating_add(1)..frame.seq {
                node.count("dropped_frames");
            }
            *last = (*last).max(frame.seq);
            // The camera's frame interval (smoothed), from its stamps.
            let interval = frame_interval_us
                .entry(name.clone())
                .or_insert((frame.stamp_us, 0.0));
            if frame.stamp_us > interval.0 {
                #[allow(clippy::cast_precision_loss)]
                let dt = (frame.stamp_us - interval.0) as f64;
                interval.1 = if interval.1 > 0.0 {
                    0.8 * interval.1 + 0.2 * dt
                } else {
                    dt
                };
                interval.0 = frame.stamp_us;
            }
            let (Some(spec), Some(intrinsics)) =
                (cameras.get(name.as_str()), intrinsics.get(name.as_str()))
            else {
                node.count("unknown_camera");
                continue;
            };
            // Where it looked: a head's camera from the frame's own angles.
            let camera_in_table = match frame_camera_pose(spec, frame.pan_tilt) {
                Ok(pose) => pose,
                Err(e) => {
                    node.count("no_head_angles");
                    node.set_error(e.to_string());
                    continue;
                }
            };
            if (frame.width, frame.height) != (intrinsics.width, intrinsics.height) {
                node.set_error(format!(
                    "camera {name}: frame {}×{} but the scenario says {}×{}",
                    frame.width, frame.height, intrinsics.width, intrinsics.height
                ));
                continue;
            }
            let now_poses: Vec<Option<Isometry3<f64>>> = filters
                .iter()
                .map(|f| f.as_ref().map(|(f, _)| f.pose()))
                .collect();
            let view = GreyView {
                width: frame.width as usize,
                height: frame.height as usize,
                pixels: &frame.pixels,
            };
            // Where each component's tags should be: a carried part's from
            // its hand, else its last estimate; `None` if it has no pose.
            let predicted = |c: usize| match (holds.carried(c), now_poses[c]) {
                (Some(p), _) => Some((p, args.held_margin)),
                (None, Some(p)) => Some((p, args.track_margin)),
                (None, None) => None,
            };
            let found = if args.track {
                let unknown =
                    (0..models.len()).any(|c| !models[c].is_empty() && predicted(c).is_none());
                if schedule.whole(&name, unknown) {
                    node.count("whole_frames");
                    detector.detect(view)
                } else {
                    node.count("tracked_frames");
                    let regions: Vec<_> = models
                        .iter()
                        .enumerate()
                        .filter_map(|(c, model)| Some((model, predicted(c)?)))
                        .flat_map(|(model, (pose, margin))| {
                            tag_regions(intrinsics, &camera_in_table, &pose, model, margin)
                        })
                        .collect();
                    detect_in(
                        &mut detector,
                        view,
                        &merge(&regions, view.width, view.height),
                    )
                }
            } else {
                detector.detect(view)
            };
            let found = match found {
                Ok(f) => f,
                Err(e) => {
                    node.set_error(format!("camera {name}: {e}"));
                    continue;
                }
            };
            let (found, rejected) = reject_duplicates(found);
            for _ in &rejected {
                node.count("duplicated_tag");
            }
            node.count("frames_detected");
            for _ in &found {
                node.count("tags_detected");
            }
            let mut per_component = Estimates::new();
            for (c, model) in models.iter().enumerate() {
                if model.is_empty() {
                    continue;
                }
                let previous = now_poses[c];
                // At rest (no hand held it around the frame, by
                // world-state): on a support, where its height is known;
                // else flat with z free (a carried part is anywhere; the
                // support prior snapped carried parts passing a support's
                // height onto it).
                let prior = if holds.rested(c, frame.stamp_us) {
                    node.count("resting_estimates");
                    support_prior(
                        c,
                        &scenario.components,
                        &now_poses,
                        scenario.sim.table_height,
                        scenario.sim.gravity,
                    )
                } else {
                    TablePrior::Flat
                };
                match estimate(
                    model,
                    &found,
                    intrinsics,
                    &camera_in_table,
                    previous.as_ref(),
                    prior,
                    &choice,
                ) {
                    Ok(e) => {
                        let id = ComponentId(u16::try_from(c).unwrap_or(u16::MAX));
                        // Weight: tags seen, less for a poor fit.
                        let weight = e.tags_seen as f64 / (1.0 + e.reprojection_px);
                        per_component.entry(id).or_default().push((e.pose, weight));
                    }
                    Err(crate::bundle::BundleError::NotSeen) => {}
                    Err(_) => node.count("unsolved_component"),
                }
            }
            frames.push((frame.stamp_us, Some(name.clone()), per_component));
        }
        for (stamp_us, camera, per_component) in frames {
            // Fixed order: the filter state must not depend on hash order.
            let mut ids: Vec<ComponentId> = per_component.keys().copied().collect();
            ids.sort();
            for id in ids {
                let Some((pose, used)) = fuse(&per_component[&id], &limits) else {
                    continue;
                };
                let rejected = per_component[&id].len() - used;
                for _ in 0..rejected {
                    node.count("rejected_tag");
                }
                let t = stamp_us as f64 / 1e6;
                if let Some(by) = seen_by.get_mut(usize::from(id.0)) {
                    by.clone_from(&camera);
                }
                let slot = &mut filters[usize::from(id.0)];
                match slot {
                    Some((f, seen)) => {
                        f.update(&pose, t, &gains);
                        *seen = (*seen).max(stamp_us);
                    }
                    None => *slot = Some((AlphaBeta::new(&pose, t), stamp_us)),
                }
            }
        }
        let now = bus::now_us();
        let components: Vec<ComponentPose> = filters
            .iter()
            .enumerate()
            .filter_map(|(i, f)| {
                let (filter, seen) = f.as_ref()?;
                let limit_us = seen_by
                    .get(i)
                    .and_then(Option::as_ref)
                    .and_then(|c| frame_interval_us.get(c))
                    .map_or(stale_us, |(_, dt)| {
                        // Intervals are stamps' differences: finite, ≥ 0.
                        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                        let three = (3.0 * dt) as u64;
                        stale_us.max(three)
                    });
                Some(ComponentPose {
                    id: u16::try_from(i).ok()?,
                    pose: WirePose::from_isometry(&filter.pose()),
                    last_seen_us: *seen,
                    stale: now.saturating_sub(*seen) > limit_us,
                })
            })
            .collect();
        if components.is_empty() {
            continue;
        }
        seq += 1;
        let stale = components.iter().filter(|c| c.stale).count();
        let perceived = components.len();
        if let Err(e) = publisher
            .put(&ComponentPoses {
                seq,
                stamp_us: now,
                components,
            })
            .await
        {
            node.set_error(format!("publish: {e}"));
        }
        node.set_field("stale_components", serde_json::json!(stale));
        node.set_field("perceived_components", serde_json::json!(perceived));
    }
}
