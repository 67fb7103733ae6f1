//! The `tag-filter` process: detections from every camera in, filtered
//! component poses out on `<prefix>/tags/components`.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use bus::cli::{launcher_gone, BusArgs};
use bus::{ComponentPose, ComponentPoses, Detections, Keys, Node, Role, Stream, WirePose};
use clap::Parser;
use nalgebra::Isometry3;
use world_state::{ComponentId, Scenario};
use zenoh::handlers::FifoChannel;

use crate::filter::{AlphaBeta, Gains};
use crate::fusion::{component_from_tag, fuse, Consistency};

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
    /// Bus options.
    #[command(flatten)]
    pub bus: BusArgs,
}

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
    let publisher = node
        .publisher::<ComponentPoses>(keys.tags_components(), Stream::WorldState)
        .await?;
    let tags: HashMap<u32, (ComponentId, Isometry3<f64>)> = scenario
        .perception
        .tags
        .iter()
        .map(|t| (t.id, (t.component, t.offset)))
        .collect();
    let cameras: HashMap<&str, Isometry3<f64>> = scenario
        .perception
        .cameras
        .iter()
        .map(|c| (c.name.as_str(), c.pose))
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
    loop {
        tokio::select! {
            () = &mut gone => { tracing::info!("launcher gone: exiting"); return Ok(()); }
            _ = publish_every.tick() => {}
        }
        while let Ok(Some(sample)) = detections.try_recv() {
            let Some(frame) = node.decode_sample::<Detections>(&sample) else {
                continue;
            };
            let camera_name = Keys::segment_from_end(sample.key_expr().as_str(), 1).unwrap_or("");
            let Some(camera) = cameras.get(camera_name) else {
                node.count("unknown_camera");
                continue;
            };
            let mut per_component: HashMap<ComponentId, Vec<(Isometry3<f64>, f64)>> =
                HashMap::new();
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
                let t = frame.stamp_us as f64 / 1e6;
                let slot = &mut filters[usize::from(id.0)];
                match slot {
                    Some((f, seen)) => {
                        f.update(&pose, t, &gains);
                        *seen = (*seen).max(frame.stamp_us);
                    }
                    None => *slot = Some((AlphaBeta::new(&pose, t), frame.stamp_us)),
                }
            }
        }
        let now = bus::now_us();
        let components: Vec<ComponentPose> = filters
            .iter()
            .enumerate()
            .filter_map(|(i, f)| {
                let (filter, seen) = f.as_ref()?;
                Some(ComponentPose {
                    id: u16::try_from(i).ok()?,
                    pose: WirePose::from_isometry(&filter.pose()),
                    last_seen_us: *seen,
                    stale: now.saturating_sub(*seen) > stale_us,
                })
            })
            .collect();
        if components.is_empty() {
            continue;
        }
        seq += 1;
        let stale = components.iter().filter(|c| c.stale).count();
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
    }
}
