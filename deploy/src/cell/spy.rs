//! `bgbg spy`: print decoded samples of a cell as readable lines or JSON.

use anyhow::{Context, Result};

use super::{deadline_in, join_as_tool, until, CellArgs};
use crate::payload::describe;

/// Options of `bgbg spy`.
#[derive(Debug, Clone, clap::Args)]
pub struct SpyArgs {
    /// Key expression to watch (default: everything of the cell, `<prefix>/**`).
    pub keyexpr: Option<String>,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
    /// One JSON object per line instead of readable lines.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many samples.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
}

/// Run the spy.
///
/// # Errors
/// Bad prefix or a bus failure.
pub async fn spy(args: &SpyArgs) -> Result<()> {
    let keys = args.cell.keys()?;
    let node = join_as_tool(&keys, &args.cell.hub, "spy").await?;
    let key = args.keyexpr.clone().unwrap_or_else(|| keys.all());
    let sub = node
        .session()
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("subscribe {key}: {e}"))?;
    let liveliness = node
        .session()
        .liveliness()
        .declare_subscriber(keys.all())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("liveliness: {e}"))?;
    let deadline = deadline_in(args.duration);
    let mut seen = 0u64;
    loop {
        tokio::select! {
            () = until(deadline) => return Ok(()),
            _ = tokio::signal::ctrl_c() => return Ok(()),
            token = liveliness.recv_async() => {
                let Ok(token) = token else { return Ok(()) };
                let line = if args.json {
                    serde_json::json!({ "liveliness": token.key_expr().as_str(), "kind": token.kind().to_string() }).to_string()
                } else {
                    format!("{} {}", token.kind(), token.key_expr())
                };
                if !emit(&line)? {
                    return Ok(());
                }
            }
            sample = sub.recv_async() => {
                let Ok(sample) = sample else { return Ok(()) };
                let bytes = sample.payload().to_bytes();
                let body = describe(&bytes, args.json);
                let line = if args.json {
                    format!("{{\"key\":{},\"encoding\":{},\"sample\":{}}}",
                        serde_json::Value::from(sample.key_expr().as_str()),
                        serde_json::Value::from(sample.encoding().to_string()),
                        if body.starts_with('{') { body } else { serde_json::Value::from(body).to_string() })
                } else {
                    format!("{} [{}] {body}", sample.key_expr(), sample.encoding())
                };
                if !emit(&line)? {
                    return Ok(());
                }
                seen += 1;
                if args.count.is_some_and(|c| seen >= c) {
                    return Ok(());
                }
            }
        }
    }
}

/// Print one line and flush it (a reader such as `grep` or a script sees
/// each sample at once). `Ok(false)` when the reader has gone (`| head`):
/// the spy then ends quietly.
fn emit(line: &str) -> Result<bool> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{line}").and_then(|()| out.flush()) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
        Err(e) => Err(e).context("writing to stdout"),
    }
}
