//! `bgbg goals record`: store the current component poses of a running cell
//! as a goal set (the paper's operator-defined targets, recorded and
//! reused with `world-state --goals FILE`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use bus::{ComponentPoses, Queue};
use world_state::Scenario;

use super::{join_as_tool, CellArgs};

/// Samples of `<prefix>/tags/components` held until read: zenoh's default
/// for a subscriber's channel.
const POSES_QUEUE: usize = 256;

/// Options of `bgbg goals record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// Scenario of the cell (component names).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Goal set file to write (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
    /// Give up after this many seconds without fresh poses of every component.
    #[arg(long, default_value_t = 5.0)]
    pub wait: f64,
}

/// Record a goal set from `<prefix>/tags/components`.
///
/// # Errors
/// No cell, stale or missing components, or an unwritable file.
pub async fn record(args: &RecordArgs) -> Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let keys = args.cell.keys()?;
    let node = join_as_tool(&keys, &args.cell.hub, "goals").await?;
    let poses = node
        .subscriber::<ComponentPoses>(keys.tags_components(), Queue::Fifo(POSES_QUEUE))
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(args.wait);
    loop {
        // Samples that do not decode are skipped (and counted in the
        // tool's status).
        let Ok(Some(msg)) = tokio::time::timeout_at(deadline, poses.recv()).await else {
            bail!(
                "no complete, fresh set of component poses on {} within {} s",
                keys.tags_components(),
                args.wait
            );
        };
        let fresh: Vec<(usize, nalgebra::Isometry3<f64>)> = msg
            .components
            .iter()
            .filter(|c| !c.stale)
            .filter_map(|c| Some((usize::from(c.id), c.pose.to_isometry("pose").ok()?)))
            .filter(|(i, _)| *i < scenario.components.len())
            .collect();
        if fresh.len() == scenario.components.len() {
            world_state::goals::save(&args.out, &scenario, &fresh)
                .context("writing the goal set")?;
            out!("recorded {} goals to {}", fresh.len(), args.out.display());
            return Ok(());
        }
    }
}
