//! The cell: its launcher (`bgbg launch`, one OS process per role and per
//! arm, supervised) and the tools of a running cell: every process's status
//! (`bgbg status`), its bus's samples (`bgbg spy`), the latched e-stop
//! (`bgbg estop`), an arm's controller fault reset (`bgbg fault-reset`) and
//! a goal set from the current component poses (`bgbg goals record`).
//!
//! A tool reaches the cell at its hub ([`CellArgs`]), as a client (a bare
//! session) or as a tool peer with a liveliness token and a status of its
//! own.

use std::time::Duration;

use anyhow::{Context, Result};
use bus::{BusConfig, Keys, Node, Role};

pub mod estop;
pub mod fault_reset;
pub mod goals;
pub mod launch;
pub mod spy;
pub mod status;

/// Where the running cell a tool talks to is: the options of every tool of
/// a running cell (`bgbg status`, `spy`, `estop`, `fault-reset`, `goals
/// record`, `record`, `view`).
#[derive(Debug, Clone, clap::Args)]
pub struct CellArgs {
    /// Key prefix of the cell.
    #[arg(long, default_value = bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Endpoint of the cell's hub.
    #[arg(long, default_value = bus::DEFAULT_HUB)]
    pub hub: String,
}

impl CellArgs {
    /// The cell's keys.
    ///
    /// # Errors
    /// A bad prefix.
    pub fn keys(&self) -> Result<Keys> {
        Keys::new(&self.prefix).map_err(anyhow::Error::new)
    }
}

/// The instant `seconds` from now, if given (a tool's `--duration`).
pub(crate) fn deadline_in(seconds: Option<f64>) -> Option<tokio::time::Instant> {
    seconds.map(|d| tokio::time::Instant::now() + Duration::from_secs_f64(d))
}

/// Sleep until `deadline`; forever without one.
pub(crate) async fn until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// Join the cell at `hub` as a tool peer named `<what>-<pid>` (its status
/// is `<prefix>/status/tool/<what>-<pid>`).
///
/// # Errors
/// No hub there within the tool's timeout, or a bad endpoint.
pub(crate) async fn join_as_tool(keys: &Keys, hub: &str, what: &str) -> Result<Node> {
    let name = format!("{what}-{}", std::process::id());
    Node::open(&BusConfig::tool(hub), keys.clone(), Role::Tool, &name)
        .await
        .context("joining the bus")
}

/// A tool's session with the cell at `hub` (client mode: gives up when no
/// hub answers within the tool's timeout).
///
/// # Errors
/// No hub there, or a bad endpoint.
pub(crate) async fn tool_session(hub: &str) -> Result<zenoh::Session> {
    let config = BusConfig::tool(hub)
        .to_zenoh()
        .map_err(anyhow::Error::msg)?;
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot reach the cell at {hub}: {e}"))
}

/// Every process's status reply, `(key, JSON text)`, sorted by key.
///
/// # Errors
/// The query could not be sent.
pub async fn statuses(
    session: &zenoh::Session,
    keys: &Keys,
    timeout: Duration,
) -> Result<Vec<(String, String)>> {
    let mut out: Vec<(String, String)> = bus::ask_all(session, &keys.all_statuses(), timeout)
        .await
        .map_err(|e| anyhow::anyhow!("query: {e}"))?
        .iter()
        .map(|sample| {
            let text = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
            (sample.key_expr().to_string(), text)
        })
        .collect();
    out.sort();
    Ok(out)
}
