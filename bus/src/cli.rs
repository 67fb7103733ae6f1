//! Command-line options every bgbg process shares.

use std::time::Duration;

use clap::Args;

use crate::keys::{KeyError, Keys, DEFAULT_PREFIX};
use crate::session::{BusConfig, DEFAULT_HUB};

/// How a process joins its cell.
#[derive(Debug, Clone, Args)]
pub struct BusArgs {
    /// Key prefix of the cell (cells with different prefixes do not see each other).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// The cell's hub endpoint to connect to (a `bgbg launch` or a zenohd router).
    #[arg(long, default_value = DEFAULT_HUB)]
    pub hub: String,
    /// Listen on this endpoint instead of an ephemeral loopback port.
    #[arg(long)]
    pub listen: Option<String>,
    /// Run the simulated cell this many times faster than real time.
    #[arg(long, default_value_t = 1.0, value_parser = parse_speed)]
    pub speed: f64,
    /// Exit when the launcher's liveliness token disappears (set by `bgbg launch`).
    #[arg(long)]
    pub exit_with_launcher: bool,
}

fn parse_speed(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() && (0.01..=1000.0).contains(&v) {
        Ok(v)
    } else {
        Err("must be between 0.01 and 1000".into())
    }
}

impl BusArgs {
    /// The keys of the cell.
    ///
    /// # Errors
    /// [`KeyError`] for a bad prefix.
    pub fn keys(&self) -> Result<Keys, KeyError> {
        Keys::new(&self.prefix)
    }

    /// Bus settings of a member process.
    #[must_use]
    pub fn member(&self) -> BusConfig {
        let mut c = BusConfig::member(&self.hub);
        if let Some(l) = &self.listen {
            c.listen = vec![l.clone()];
        }
        c
    }

    /// The wall-clock period of something that runs `hz` times per
    /// simulated second, never below 1 ms (loops faster than that only burn
    /// CPU; they then cover more simulated time per cycle).
    #[must_use]
    pub fn period(&self, hz: f64) -> Duration {
        Duration::from_secs_f64((1.0 / (hz * self.speed)).max(0.001))
    }
}

/// Install the process's log subscriber (`RUST_LOG`, default `info`), to
/// stderr.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Resolves when the launcher's liveliness token goes away (never when
/// `enabled` is false). Lets every process of a cell exit with its
/// supervisor, so nothing is orphaned.
pub async fn launcher_gone(node: &crate::node::Node, enabled: bool) {
    if !enabled {
        return std::future::pending().await;
    }
    let key = node.keys().alive(crate::keys::Role::Launch, "main");
    let Ok(sub) = node
        .session()
        .liveliness()
        .declare_subscriber(&key)
        .history(true)
        .await
    else {
        return std::future::pending().await;
    };
    let mut seen = false;
    loop {
        match tokio::time::timeout(Duration::from_secs(10), sub.recv_async()).await {
            Ok(Ok(sample)) => match sample.kind() {
                zenoh::sample::SampleKind::Put => seen = true,
                zenoh::sample::SampleKind::Delete => return,
            },
            Ok(Err(_)) => return,
            // Never saw the launcher within 10 s: it is not there.
            Err(_) if !seen => return,
            Err(_) => {}
        }
    }
}
