//! `bgbg fault-reset ARM`: ask an arm's bridge to reset its controller's
//! fault (`<prefix>/arm/<arm>/fault-reset`, `docs/deploy.md`), and print
//! its JSON reply ([`FaultResetReply`]).

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use bus::{FaultResetReply, Keys};

use super::{tool_session, CellArgs};

/// How long to wait for the bridge's reply (the controller may take a while).
const REPLY_WAIT: Duration = Duration::from_secs(5);

/// Options of `bgbg fault-reset`.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultResetArgs {
    /// The arm (its name in the scenario) whose controller fault to reset.
    pub arm: String,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
}

/// Judge the bridge's reply: the reply when it is the documented JSON and
/// says the reset succeeded, else why not.
///
/// # Errors
/// Not the documented JSON, or `success: false` (its message).
pub fn judge(text: &str) -> Result<FaultResetReply, String> {
    let reply: FaultResetReply = serde_json::from_str(text).map_err(|e| {
        format!("the reply is not {{\"success\": bool, \"message\": \"...\"}}: {e}")
    })?;
    if reply.success {
        Ok(reply)
    } else {
        Err(format!("the fault reset failed: {}", reply.message))
    }
}

/// Run `bgbg fault-reset`: exit 0 when the bridge replied that the reset
/// succeeded, 1 when it did not reply within 5 s or said it failed.
///
/// # Errors
/// A bad prefix or arm name, or no hub at `--hub`.
pub async fn fault_reset(args: &FaultResetArgs) -> Result<ExitCode> {
    Keys::check_name(&args.arm)?;
    let keys = args.cell.keys()?;
    let key = keys.arm_fault_reset(&args.arm);
    let session = tool_session(&args.cell.hub).await?;
    let replies = session
        .get(&key)
        .timeout(REPLY_WAIT)
        .await
        .map_err(|e| anyhow::anyhow!("query {key}: {e}"))?;
    let Ok(reply) = replies.recv_async().await else {
        eprintln!(
            "bgbg fault-reset: no reply on {key} within {} s: is the bridge of arm {:?} running, \
             on a backend with a controller to reset?",
            REPLY_WAIT.as_secs(),
            args.arm
        );
        return Ok(ExitCode::FAILURE);
    };
    let text = match reply.result() {
        Ok(sample) => String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned(),
        Err(e) => {
            let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
            eprintln!("bgbg fault-reset: the bridge refused the query on {key}: {why}");
            return Ok(ExitCode::FAILURE);
        }
    };
    out!("{text}");
    match judge(&text) {
        Ok(_) => Ok(ExitCode::SUCCESS),
        Err(why) => {
            eprintln!("bgbg fault-reset: arm {}: {why}", args.arm);
            Ok(ExitCode::FAILURE)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    #[test]
    fn the_command_line_names_one_arm() {
        let Command::FaultReset(a) =
            Cli::parse_from(["bgbg", "fault-reset", "left", "--prefix", "c2"]).command
        else {
            panic!("fault-reset");
        };
        assert_eq!(a.arm, "left");
        assert_eq!(a.cell.prefix, "c2");
        assert_eq!(a.cell.hub, bus::DEFAULT_HUB);
        assert!(Cli::try_parse_from(["bgbg", "fault-reset"]).is_err());
        assert!(Cli::try_parse_from(["bgbg", "fault-reset", "left", "right"]).is_err());
    }

    #[test]
    fn only_a_successful_reply_succeeds() {
        let ok = judge(r#"{"success": true, "message": "fault cleared"}"#).expect("success");
        assert_eq!(ok.message, "fault cleared");
        let failed =
            judge(r#"{"success": false, "message": "no fault to reset"}"#).expect_err("failure");
        assert!(failed.contains("no fault to reset"), "{failed}");
        assert!(judge("fault cleared").is_err());
        assert!(judge(r#"{"message": "no success field"}"#).is_err());
    }
}
