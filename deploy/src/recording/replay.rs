//! `bgbg replay`: what a recording ([`crate::recording`]) carried, published
//! again at its recorded pace. `docs/recording.md` has the workflows.
//!
//! Every channel that holds payloads as they were sent is replayed, byte for
//! byte, on its key with its zenoh encoding (the channel's `zenoh_encoding`
//! metadata) and, for a bgbg message, the QoS of its type's stream
//! ([`bus::Message::STREAM`]); the decoded `json/` twins are not. Messages go
//! out in `log_time` order, `(log_time − first) / speed` after the start.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use bus::codec::peek_kind;
use bus::{now_us, qos_for, BusConfig, EStopMsg, Keys, Message, Node, Role};
use zenoh::key_expr::KeyExpr;

use super::{RecordError, JSON_PREFIX};
use crate::payload::{restamp, stream_of};

/// The slowest `--speed`: a recording of a year replays in a thousand.
const MIN_SPEED: f64 = 0.001;
/// The fastest `--speed`.
const MAX_SPEED: f64 = 1e6;

/// Options of `bgbg replay`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The MCAP file (`bgbg record`'s; an unfinished one replays up to its
    /// last whole chunk).
    pub file: PathBuf,
    /// Replay this many times faster than recorded (0.5: half speed).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Key expression of keys to replay; repeat it for several (default:
    /// every recorded key).
    #[arg(long)]
    pub keys: Vec<String>,
    /// Start again from the beginning after the last message, until a signal.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Endpoint of the cell's hub.
    #[arg(long, default_value = bus::DEFAULT_HUB)]
    pub hub: String,
    /// Be the hub: listen on `--hub` instead of connecting to it, for a
    /// replay with no cell running (`bgbg spy` and zenoh's tools connect to it).
    #[arg(long)]
    pub serve: bool,
    /// Block rather than drop when the network is congested (the cell's
    /// latest-value streams drop): every message reaches every subscriber
    /// that keeps up, at the cost of the pace.
    #[arg(long)]
    pub lossless: bool,
    /// Set each bgbg message's `stamp_us` to the time it is replayed (the
    /// rest of the payload unchanged), so that live processes, which judge
    /// inputs by their stamps' age, take them as fresh.
    #[arg(long)]
    pub restamp: bool,
    /// Hold the first message until a subscriber of a replayed key is on
    /// the bus, at most this many seconds (else an error).
    #[arg(long, value_name = "SECONDS")]
    pub wait_for_subscriber: Option<f64>,
    /// Key prefix of the replay's own liveliness token and status.
    #[arg(long, default_value = bus::DEFAULT_PREFIX)]
    pub prefix: String,
}

/// One message to publish again.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    /// When, after the first replayed message, at speed 1.
    pub at: Duration,
    /// The key (the channel's topic).
    pub key: String,
    /// The zenoh encoding it was sent with.
    pub encoding: String,
    /// The payload as recorded.
    pub payload: Vec<u8>,
}

/// The messages of a recording (`bytes` of an MCAP file) to replay: those
/// of the channels of payloads as sent whose key intersects one of `keys`
/// (every one when `keys` is empty), in `log_time` order (recording order
/// among equal times). E-stop messages ([`EStopMsg`]) are never replayed:
/// engaging or releasing a live cell's e-stop is an operator's act
/// (`bgbg estop`), and a restamped old reset would release it.
///
/// # Errors
/// Not an MCAP file. A file that breaks off (a killed recorder) gives its
/// messages up to the break.
pub fn plan(bytes: &[u8], keys: &[KeyExpr<'_>]) -> Result<Vec<Replayed>, RecordError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::NotMcap);
    }
    let mut out: Vec<(u64, Replayed)> = Vec::new();
    for message in
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())?
    {
        let Ok(m) = message else { break };
        let channel = &m.channel;
        if channel.message_encoding == "json" && channel.topic.starts_with(JSON_PREFIX) {
            continue;
        }
        if peek_kind(&m.data) == Some(EStopMsg::KIND) {
            continue;
        }
        if !keys.is_empty() {
            let Ok(topic) = KeyExpr::try_from(channel.topic.as_str()) else {
                continue;
            };
            if !keys.iter().any(|k| k.intersects(&topic)) {
                continue;
            }
        }
        let encoding = channel
            .metadata
            .get("zenoh_encoding")
            .cloned()
            .unwrap_or_else(|| channel.message_encoding.clone());
        out.push((
            m.log_time,
            Replayed {
                at: Duration::ZERO,
                key: channel.topic.clone(),
                encoding,
                payload: m.data.into_owned(),
            },
        ));
    }
    out.sort_by_key(|(t, _)| *t);
    let first = out.first().map_or(0, |(t, _)| *t);
    Ok(out
        .into_iter()
        .map(|(t, mut r)| {
            r.at = Duration::from_nanos(t - first);
            r
        })
        .collect())
}

/// Wait until one of `publishers` has a matching subscriber, at most `limit`.
async fn wait_for_subscriber<'a>(
    publishers: impl Iterator<Item = &'a zenoh::pubsub::Publisher<'static>> + Clone,
    limit: Duration,
) -> Result<()> {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        for p in publishers.clone() {
            if p.matching_status().await.is_ok_and(|m| m.matching()) {
                return Ok(());
            }
        }
        if tokio::time::Instant::now() >= deadline {
            bail!("no subscriber of the replayed keys came within {limit:?}");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Run `bgbg replay`: publish the plan, once or in a loop, until done or a
/// signal. Prints how many messages it published.
///
/// # Errors
/// Bad options, an unreadable or non-MCAP file, or a bus failure.
pub async fn replay(args: &ReplayArgs) -> Result<()> {
    if !(args.speed.is_finite() && (MIN_SPEED..=MAX_SPEED).contains(&args.speed)) {
        bail!(
            "--speed must be between {MIN_SPEED} and {MAX_SPEED}, not {}",
            args.speed
        );
    }
    let keys_filter = args
        .keys
        .iter()
        .map(|k| KeyExpr::try_from(k.clone()).map_err(|e| anyhow::anyhow!("--keys {k:?}: {e}")))
        .collect::<Result<Vec<_>>>()?;
    let bytes =
        std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let messages = plan(&bytes, &keys_filter)
        .with_context(|| format!("{} is no MCAP file", args.file.display()))?;
    drop(bytes);
    if messages.is_empty() {
        bail!(
            "{} holds no message to replay{}",
            args.file.display(),
            if args.keys.is_empty() {
                String::new()
            } else {
                format!(" on {}", args.keys.join(", "))
            }
        );
    }
    let keys = Keys::new(&args.prefix)?;
    let config = if args.serve {
        BusConfig::hub(&args.hub)
    } else {
        BusConfig::tool(&args.hub)
    };
    let name = format!("replay-{}", std::process::id());
    let node = Node::open(&config, keys, Role::Tool, &name)
        .await
        .context("joining the bus")?;
    // One publisher per key, with the QoS of the stream of its type.
    let mut publishers = HashMap::new();
    for m in &messages {
        if publishers.contains_key(&m.key) {
            continue;
        }
        let mut builder = node.session().declare_publisher(m.key.clone());
        if let Some(stream) = stream_of(&m.payload) {
            let qos = qos_for(stream);
            builder = builder
                .priority(qos.priority)
                .congestion_control(qos.congestion_control)
                .express(qos.express);
        }
        if args.lossless {
            builder = builder.congestion_control(zenoh::qos::CongestionControl::Block);
        }
        match builder.await {
            Ok(publisher) => {
                publishers.insert(m.key.clone(), publisher);
            }
            // A topic of another tool's recording that is no zenoh key.
            Err(e) => eprintln!("bgbg replay: skipping {:?}: {e}", m.key),
        }
    }
    if publishers.is_empty() {
        bail!("none of the recorded topics is a zenoh key");
    }
    if let Some(wait) = args.wait_for_subscriber {
        wait_for_subscriber(publishers.values(), Duration::from_secs_f64(wait.max(0.0))).await?;
    }
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    let mut published = 0u64;
    let mut failed = 0u64;
    'rounds: loop {
        let start = tokio::time::Instant::now();
        for m in &messages {
            // A file's times are its own: one that spans centuries must not
            // overflow the clock.
            let Some(due) = start.checked_add(m.at.div_f64(args.speed)) else {
                bail!(
                    "{}: its messages span more time than can be waited for",
                    args.file.display()
                );
            };
            tokio::select! {
                () = tokio::time::sleep_until(due) => {}
                _ = tokio::signal::ctrl_c() => break 'rounds,
                _ = term.recv() => break 'rounds,
            }
            let Some(publisher) = publishers.get(&m.key) else {
                continue;
            };
            let restamped = args
                .restamp
                .then(|| restamp(&m.payload, now_us()))
                .flatten();
            let put = publisher
                .put(restamped.as_deref().unwrap_or(&m.payload))
                .encoding(zenoh::bytes::Encoding::from(m.encoding.as_str()));
            match put.await {
                Ok(()) => {
                    published += 1;
                    node.count("replayed");
                }
                Err(e) => {
                    failed += 1;
                    tracing::warn!(key = %m.key, "replay put failed: {e}");
                }
            }
        }
        if !args.repeat {
            // Let the last samples leave before the session closes.
            tokio::time::sleep(Duration::from_millis(200)).await;
            break;
        }
    }
    println!(
        "replayed {published} messages from {}{}",
        args.file.display(),
        if failed > 0 {
            format!(" ({failed} failed)")
        } else {
            String::new()
        }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::fs::File;

    use super::*;
    use crate::recording::record::tests::sub_goal;
    use crate::recording::record::Recording;
    use bus::Stream;

    fn recording() -> Vec<u8> {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.mcap");
        let mut rec =
            Recording::create(File::create(&path).expect("file"), BTreeMap::new()).expect("create");
        let enc = "application/octet-stream;bgbg.SubGoal.v1";
        // Received out of order on two keys, and a text payload.
        rec.write("bgbg/arm/left/subgoal", enc, &sub_goal(1), 2_000_000_000)
            .expect("write");
        rec.write("bgbg/arm/right/subgoal", enc, &sub_goal(2), 1_500_000_000)
            .expect("write");
        rec.write("bgbg/arm/left/subgoal", enc, &sub_goal(3), 2_250_000_000)
            .expect("write");
        rec.write("bgbg/note", "text/plain", b"hi", 3_000_000_000)
            .expect("write");
        rec.finish().expect("finish");
        std::fs::read(&path).expect("read")
    }

    #[test]
    fn the_plan_is_every_sent_payload_in_time_order_without_the_json_twins() {
        let plan = plan(&recording(), &[]).expect("plan");
        let keys: Vec<_> = plan.iter().map(|m| m.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "bgbg/arm/right/subgoal",
                "bgbg/arm/left/subgoal",
                "bgbg/arm/left/subgoal",
                "bgbg/note"
            ]
        );
        let at: Vec<_> = plan.iter().map(|m| m.at.as_millis()).collect();
        assert_eq!(at, [0, 500, 750, 1500]);
        assert_eq!(plan[0].payload, sub_goal(2), "byte for byte");
        assert_eq!(plan[0].encoding, "application/octet-stream;bgbg.SubGoal.v1");
        assert_eq!(plan[3].encoding, "text/plain");
        assert_eq!(plan[3].payload, b"hi");
        assert_eq!(stream_of(&plan[0].payload), Some(Stream::SubGoal));
        assert_eq!(stream_of(&plan[3].payload), None);
    }

    #[test]
    fn e_stop_messages_are_recorded_but_never_replayed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.mcap");
        let mut rec =
            Recording::create(File::create(&path).expect("file"), BTreeMap::new()).expect("create");
        let reset = bus::encode(&EStopMsg {
            seq: 1,
            stamp_us: 5,
            engaged: false,
            by: "ops@cell".into(),
        })
        .expect("encode");
        rec.write(
            "bgbg/estop",
            "application/octet-stream;bgbg.EStop.v1",
            &reset,
            1_000,
        )
        .expect("write");
        rec.write(
            "bgbg/arm/left/subgoal",
            "application/octet-stream;bgbg.SubGoal.v1",
            &sub_goal(1),
            2_000,
        )
        .expect("write");
        rec.finish().expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let plan = plan(&bytes, &[]).expect("plan");
        let keys: Vec<_> = plan.iter().map(|m| m.key.as_str()).collect();
        assert_eq!(keys, ["bgbg/arm/left/subgoal"]);
    }

    #[test]
    fn keys_select_by_intersection_and_bad_files_are_errors() {
        let bytes = recording();
        let left = KeyExpr::try_from("bgbg/arm/left/**").expect("keyexpr");
        let plan = plan(&bytes, &[left]).expect("plan");
        assert_eq!(plan.len(), 2);
        assert!(plan.iter().all(|m| m.key == "bgbg/arm/left/subgoal"));
        assert_eq!(plan[0].at, Duration::ZERO, "times from the first selected");
        assert_eq!(plan[1].at, Duration::from_millis(250));
        let none = KeyExpr::try_from("other/**").expect("keyexpr");
        assert!(super::plan(&bytes, std::slice::from_ref(&none))
            .expect("plan")
            .is_empty());
        let right = KeyExpr::try_from("bgbg/arm/right/*").expect("keyexpr");
        assert_eq!(
            super::plan(&bytes, &[none, right]).expect("plan").len(),
            1,
            "any of them"
        );
        assert!(super::plan(b"not mcap", &[]).is_err());
        // Cut in the middle: what is readable, no panic.
        for cut in [16, bytes.len() / 3, bytes.len() / 2, bytes.len() - 9] {
            let _ = super::plan(&bytes[..cut], &[]);
        }
    }
}
