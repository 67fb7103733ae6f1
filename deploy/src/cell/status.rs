//! `bgbg status`: every process's JSON status, one line per process.

use std::time::Duration;

use anyhow::Result;

use super::{statuses, tool_session, CellArgs};

/// Options of `bgbg status`.
pub type StatusArgs = CellArgs;

/// Query every process's JSON status (`<prefix>/status/**`) and print one
/// line per process (an arm's and world-state's line includes the e-stop
/// their latches hold, `estop`).
///
/// # Errors
/// Bad prefix or a bus failure.
pub async fn status(args: &StatusArgs) -> Result<()> {
    let keys = args.keys()?;
    let session = tool_session(&args.hub).await?;
    for (key, text) in statuses(&session, &keys, Duration::from_secs(2)).await? {
        out!("{key} {text}");
    }
    Ok(())
}
