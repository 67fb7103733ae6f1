//! `bgbg estop [--reset] [--by NAME]`: engage the running cell's latched
//! e-stop, or release it, and confirm that every latch holder has it
//! (`docs/deploy.md`, `bus::estop`).
//!
//! It waits until the cell answers (its status queryables), puts one
//! [`EStopMsg`] on `<prefix>/estop`, then asks the latches
//! (`<prefix>/estop/latch/**`) until every holder reports it, putting it
//! again while one does not (the same message: a latch that has it already
//! ignores it). The holders are the processes whose status carries an
//! `estop` field, and any latch that replies.

use std::collections::{BTreeMap, BTreeSet};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use bus::{encode, encoding_of, qos_for, EStopMsg, Keys, Message};

use super::{statuses, tool_session, CellArgs};

/// How long to wait for the cell's first status reply.
const CELL_WAIT: Duration = Duration::from_secs(3);
/// How long to wait for every latch holder to report the new state.
const LATCH_WAIT: Duration = Duration::from_secs(2);
/// How long one round of queries waits for its replies.
const ROUND: Duration = Duration::from_millis(300);

/// Options of `bgbg estop`.
#[derive(Debug, Clone, clap::Args)]
pub struct EStopArgs {
    /// Release the e-stop instead of engaging it: the operator's explicit act
    /// that lets the cell move again.
    #[arg(long)]
    pub reset: bool,
    /// Who acts, at most 64 bytes of printable text (default: `user@host`).
    #[arg(long, value_name = "NAME", value_parser = parse_by)]
    pub by: Option<String>,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
}

/// `--by`: what [`EStopMsg`] accepts.
fn parse_by(s: &str) -> Result<String, String> {
    let msg = EStopMsg {
        seq: 0,
        stamp_us: 0,
        engaged: true,
        by: s.to_owned(),
    };
    msg.validate()
        .map(|()| msg.by)
        .map_err(|_| format!("at most {} bytes of printable text", bus::MAX_ESTOP_BY))
}

/// `user@host` of this process, cut to what [`EStopMsg::by`] may hold.
fn default_by() -> String {
    let user = ["USER", "LOGNAME"]
        .iter()
        .find_map(|v| std::env::var(v).ok().filter(|u| !u.is_empty()))
        .unwrap_or_else(|| "unknown".into());
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into());
    printable(&format!("{user}@{host}"))
}

/// `text` without control characters, cut at a character boundary to at
/// most [`bus::MAX_ESTOP_BY`] bytes.
fn printable(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars().filter(|c| !c.is_control()) {
        if out.len() + c.len_utf8() > bus::MAX_ESTOP_BY {
            break;
        }
        out.push(c);
    }
    out
}

/// What one latch holder made of the operator's message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ack {
    /// It holds the message, or a newer one of the same state.
    Acknowledged,
    /// It did not reply (it has seen no e-stop message at all).
    NoReply,
    /// It holds another message: an older one (ours has not reached it) or a
    /// newer one of the other state (someone acted after us, or a clock
    /// ahead of ours).
    Holds(EStopMsg),
}

impl Ack {
    /// Judge what a holder replied against the message sent.
    #[must_use]
    pub fn of(sent: &EStopMsg, reply: Option<&EStopMsg>) -> Self {
        match reply {
            None => Self::NoReply,
            Some(r) if r.engaged == sent.engaged && r.stamp_us >= sent.stamp_us => {
                Self::Acknowledged
            }
            Some(r) => Self::Holds(r.clone()),
        }
    }

    /// The holder's line: acknowledged, or why not.
    #[must_use]
    pub fn describe(&self, sent: &EStopMsg) -> String {
        match self {
            Self::Acknowledged => "acknowledged".into(),
            Self::NoReply => "NOT acknowledged: no reply from its latch".into(),
            Self::Holds(h) => format!(
                "NOT acknowledged: holds the {} by {:?} stamped {} µs {} ours",
                act(h.engaged),
                h.by,
                h.stamp_us.abs_diff(sent.stamp_us),
                if h.stamp_us > sent.stamp_us {
                    "after"
                } else {
                    "before"
                },
            ),
        }
    }
}

fn state_word(engaged: bool) -> &'static str {
    if engaged {
        "engaged"
    } else {
        "reset"
    }
}

fn act(engaged: bool) -> &'static str {
    if engaged {
        "engage"
    } else {
        "reset"
    }
}

/// Every holder's verdict, by `role/name`: the holders known from the
/// statuses and those whose latch replied.
#[must_use]
pub fn verdicts(
    sent: &EStopMsg,
    holders: &BTreeSet<String>,
    replies: &BTreeMap<String, EStopMsg>,
) -> BTreeMap<String, Ack> {
    holders
        .iter()
        .chain(replies.keys())
        .map(|h| (h.clone(), Ack::of(sent, replies.get(h))))
        .collect()
}

/// `role/name` of a process from one of its keys (`…/<role>/<name>`).
fn holder_of(key: &str) -> Option<String> {
    Some(format!(
        "{}/{}",
        Keys::segment_from_end(key, 1)?,
        Keys::segment_from_end(key, 0)?
    ))
}

/// The processes whose status carries the e-stop field: the latch holders.
/// Waits until the cell answers at all, at most `limit`; an empty answer
/// after that means no process answered.
async fn latch_holders(
    session: &zenoh::Session,
    keys: &Keys,
    limit: Duration,
) -> Result<(usize, BTreeSet<String>)> {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let replies = statuses(session, keys, ROUND).await?;
        if !replies.is_empty() || tokio::time::Instant::now() >= deadline {
            let holders = replies
                .iter()
                .filter(|(_, text)| {
                    serde_json::from_str::<serde_json::Value>(text)
                        .is_ok_and(|v| v.get(bus::estop::STATUS_FIELD).is_some())
                })
                .filter_map(|(key, _)| holder_of(key))
                .collect();
            return Ok((replies.len(), holders));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// What every latch that replies holds, by `role/name`.
async fn latches(session: &zenoh::Session, keys: &Keys) -> Result<BTreeMap<String, EStopMsg>> {
    let key = keys.all_estop_latches();
    let mut out = BTreeMap::new();
    for sample in bus::ask_all(session, &key, ROUND)
        .await
        .map_err(|e| anyhow::anyhow!("query {key}: {e}"))?
    {
        let key = sample.key_expr().as_str();
        match (
            holder_of(key),
            bus::decode::<EStopMsg>(&sample.payload().to_bytes()),
        ) {
            (Some(holder), Ok(msg)) => {
                out.insert(holder, msg);
            }
            (_, Err(e)) => eprintln!("bgbg estop: a bad reply on {key}: {e}"),
            (None, Ok(_)) => {}
        }
    }
    Ok(out)
}

/// Run `bgbg estop`: exit 0 when at least one latch holder answered and
/// every holder acknowledged, else 1.
///
/// # Errors
/// A bad prefix or no hub at `--hub`.
pub async fn estop(args: &EStopArgs) -> Result<ExitCode> {
    let keys = args.cell.keys()?;
    let session = tool_session(&args.cell.hub).await?;
    let (answered, holders) = latch_holders(&session, &keys, CELL_WAIT).await?;
    if answered == 0 {
        eprintln!(
            "bgbg estop: no process of the cell {:?} at {} answered within {} s; sending anyway",
            args.cell.prefix,
            args.cell.hub,
            CELL_WAIT.as_secs()
        );
    }
    let msg = EStopMsg {
        seq: 1,
        stamp_us: bus::now_us(),
        engaged: !args.reset,
        by: args.by.clone().unwrap_or_else(default_by),
    };
    let payload = encode(&msg).context("encoding the e-stop")?;
    let qos = qos_for(EStopMsg::STREAM);
    let deadline = tokio::time::Instant::now() + LATCH_WAIT;
    let verdict = loop {
        session
            .put(keys.estop(), payload.clone())
            .encoding(encoding_of::<EStopMsg>())
            .priority(qos.priority)
            .congestion_control(qos.congestion_control)
            .express(qos.express)
            .await
            .map_err(|e| anyhow::anyhow!("put {}: {e}", keys.estop()))?;
        let verdict = verdicts(&msg, &holders, &latches(&session, &keys).await?);
        let all = !verdict.is_empty() && verdict.values().all(|a| *a == Ack::Acknowledged);
        if all || tokio::time::Instant::now() >= deadline {
            break verdict;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    out!(
        "e-stop {} by {} (stamp_us {}) on {}",
        state_word(msg.engaged),
        msg.by,
        msg.stamp_us,
        keys.estop()
    );
    for (holder, ack) in &verdict {
        out!("  {holder:<24} {}", ack.describe(&msg));
    }
    let acked = verdict
        .values()
        .filter(|a| **a == Ack::Acknowledged)
        .count();
    if verdict.is_empty() {
        eprintln!(
            "bgbg estop: no e-stop latch holder answered (world-state and the agents hold it): \
             the {} is NOT confirmed",
            act(msg.engaged)
        );
        Ok(ExitCode::FAILURE)
    } else if acked < verdict.len() {
        eprintln!(
            "bgbg estop: only {acked} of {} latch holders acknowledged within {} s: the {} is NOT \
             confirmed everywhere",
            verdict.len(),
            LATCH_WAIT.as_secs(),
            act(msg.engaged)
        );
        Ok(ExitCode::FAILURE)
    } else {
        Ok(ExitCode::SUCCESS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn msg(stamp_us: u64, engaged: bool) -> EStopMsg {
        EStopMsg {
            seq: 1,
            stamp_us,
            engaged,
            by: "ops@cell".into(),
        }
    }

    #[test]
    fn the_command_line_engages_by_default_and_resets_only_when_told() {
        let Command::EStop(a) = Cli::parse_from(["bgbg", "estop"]).command else {
            panic!("estop");
        };
        assert!(!a.reset);
        assert_eq!(a.by, None);
        assert_eq!(a.cell.prefix, "bgbg");
        assert_eq!(a.cell.hub, bus::DEFAULT_HUB);
        let Command::EStop(a) = Cli::parse_from([
            "bgbg", "estop", "--reset", "--by", "ops", "--prefix", "c2", "--hub", "tcp/h:1",
        ])
        .command
        else {
            panic!("estop");
        };
        assert!(a.reset);
        assert_eq!(a.by.as_deref(), Some("ops"));
        assert_eq!(
            (a.cell.prefix.as_str(), a.cell.hub.as_str()),
            ("c2", "tcp/h:1")
        );
        let long = "x".repeat(65);
        assert!(Cli::try_parse_from(["bgbg", "estop", "--by", &long]).is_err());
        assert!(Cli::try_parse_from(["bgbg", "estop", "--by", "a\nb"]).is_err());
        assert!(Cli::try_parse_from(["bgbg", "estop", "--rest"]).is_err());
    }

    #[test]
    fn the_default_name_is_printable_and_fits() {
        let by = default_by();
        assert!(by.contains('@'), "{by}");
        assert!(parse_by(&by).is_ok(), "{by}");
        let long = printable(&format!("{}é\u{7}", "u".repeat(63)));
        assert_eq!(long, "u".repeat(63), "cut at a character boundary");
    }

    #[test]
    fn a_holder_acknowledges_the_message_or_a_newer_one_of_the_same_state() {
        let sent = msg(100, true);
        assert_eq!(Ack::of(&sent, Some(&sent)), Ack::Acknowledged);
        assert_eq!(Ack::of(&sent, Some(&msg(120, true))), Ack::Acknowledged);
        assert_eq!(Ack::of(&sent, None), Ack::NoReply);
        let older = msg(90, false);
        assert_eq!(Ack::of(&sent, Some(&older)), Ack::Holds(older.clone()));
        assert!(Ack::Holds(older)
            .describe(&sent)
            .contains("the reset by \"ops@cell\" stamped 10 µs before ours"));
        let newer_reset = msg(130, false);
        assert!(Ack::of(&sent, Some(&newer_reset))
            .describe(&sent)
            .contains("30 µs after"));
        // Holders known from their status but silent count, and so do
        // latches that replied without a status.
        let holders: BTreeSet<String> = ["arm/left", "world-state/main"].map(String::from).into();
        let replies: BTreeMap<String, EStopMsg> = [
            ("arm/left".to_owned(), sent.clone()),
            ("arm/right".to_owned(), sent.clone()),
        ]
        .into();
        let v = verdicts(&sent, &holders, &replies);
        assert_eq!(v.len(), 3);
        assert_eq!(v["arm/left"], Ack::Acknowledged);
        assert_eq!(v["arm/right"], Ack::Acknowledged);
        assert_eq!(v["world-state/main"], Ack::NoReply);
        assert_eq!(
            holder_of("bgbg/status/arm/left").as_deref(),
            Some("arm/left")
        );
        assert_eq!(
            holder_of("bgbg/estop/latch/world-state/main").as_deref(),
            Some("world-state/main")
        );
    }
}
