//! `bgbg spy`: print decoded samples of a cell as readable lines or JSON.

use std::time::Duration;

use anyhow::{Context, Result};
use bus::codec::peek_kind;
use bus::{
    decode, BusConfig, ComponentPoses, Detections, EStopMsg, Frame, HandStateMsg, HandTarget,
    HeadAngles, JointStateMsg, Keys, Message, Node, Progress, Role, Stream, SubGoalMsg,
    WorldSnapshot,
};
use serde::Serialize;

/// Options of `bgbg spy`.
#[derive(Debug, Clone, clap::Args)]
pub struct SpyArgs {
    /// Key expression to watch (default: everything of the cell, `<prefix>/**`).
    pub keyexpr: Option<String>,
    /// Key prefix of the cell.
    #[arg(long, default_value = bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Endpoint of the cell's hub.
    #[arg(long, default_value = bus::DEFAULT_HUB)]
    pub hub: String,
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

/// Apply `$f::<M>(bytes, args…)` for the message type `M` whose kind the payload's
/// header names: `Some(result)`, or `None` for a payload that is no bgbg
/// message of a known kind. The one list of the bus's message types.
macro_rules! by_kind {
    ($bytes:expr, $f:ident $(, $arg:expr)*) => {
        match peek_kind($bytes) {
            Some(WorldSnapshot::KIND) => Some($f::<WorldSnapshot>($bytes $(, $arg)*)),
            Some(Progress::KIND) => Some($f::<Progress>($bytes $(, $arg)*)),
            Some(SubGoalMsg::KIND) => Some($f::<SubGoalMsg>($bytes $(, $arg)*)),
            Some(HandTarget::KIND) => Some($f::<HandTarget>($bytes $(, $arg)*)),
            Some(HandStateMsg::KIND) => Some($f::<HandStateMsg>($bytes $(, $arg)*)),
            Some(JointStateMsg::KIND) => Some($f::<JointStateMsg>($bytes $(, $arg)*)),
            Some(Detections::KIND) => Some($f::<Detections>($bytes $(, $arg)*)),
            Some(Frame::KIND) => Some($f::<Frame>($bytes $(, $arg)*)),
            Some(HeadAngles::KIND) => Some($f::<HeadAngles>($bytes $(, $arg)*)),
            Some(ComponentPoses::KIND) => Some($f::<ComponentPoses>($bytes $(, $arg)*)),
            Some(EStopMsg::KIND) => Some($f::<EStopMsg>($bytes $(, $arg)*)),
            _ => None,
        }
    };
}

fn render<M: Message + Serialize + std::fmt::Debug>(bytes: &[u8]) -> String {
    match decode::<M>(bytes) {
        Ok(m) => format!("{m:?}"),
        Err(e) => format!("<undecodable {}: {e}>", M::NAME),
    }
}

/// A decoded message as JSON, with its type's name; or the type's name and
/// why it does not decode.
pub type Decoded = Result<(&'static str, serde_json::Value), (&'static str, String)>;

fn to_json<M: Message + Serialize>(bytes: &[u8]) -> Decoded {
    if M::KIND == Frame::KIND {
        return frame_json(bytes);
    }
    let m = decode::<M>(bytes).map_err(|e| (M::NAME, e.to_string()))?;
    serde_json::to_value(&m)
        .map(|v| (M::NAME, v))
        .map_err(|e| (M::NAME, e.to_string()))
}

/// A frame with its pixels as their count and mean grey level instead of a
/// million numbers (a 1280×720 frame would be 3 MB of JSON on every line of
/// `bgbg spy --json` and in every `json/` twin of a recording); the pixels
/// themselves stay in the payload, and in a recording's `x-bgbg` channel.
fn frame_json(bytes: &[u8]) -> Decoded {
    let f = decode::<Frame>(bytes).map_err(|e| (Frame::NAME, e.to_string()))?;
    let n = f.pixels.len();
    let sum: u64 = f.pixels.iter().map(|&p| u64::from(p)).sum();
    #[allow(clippy::cast_precision_loss)]
    let mean = if n == 0 { 0.0 } else { sum as f64 / n as f64 };
    Ok((
        Frame::NAME,
        serde_json::json!({
            "seq": f.seq,
            "stamp_us": f.stamp_us,
            "width": f.width,
            "height": f.height,
            "pan_tilt": f.pan_tilt,
            "pixels": { "bytes": n, "mean": mean },
        }),
    ))
}

/// Decode a bgbg payload of any known kind to JSON (`None`: not one).
#[must_use]
pub fn decode_json(bytes: &[u8]) -> Option<Decoded> {
    by_kind!(bytes, to_json)
}

fn stream_of_type<M: Message>(_: &[u8]) -> Stream {
    M::STREAM
}

/// The stream a payload's type travels on ([`Message::STREAM`]), from the
/// kind in its header (`None`: no bgbg message of a known kind).
#[must_use]
pub fn stream_of(bytes: &[u8]) -> Option<Stream> {
    by_kind!(bytes, stream_of_type)
}

fn restamp_type<M: Message>(bytes: &[u8], stamp_us: u64) -> Option<Vec<u8>> {
    let mut m = decode::<M>(bytes).ok()?;
    *m.stamp_us_mut() = stamp_us;
    bus::encode(&m).ok()
}

/// The payload with its message's `stamp_us` set to `stamp_us`, the rest
/// unchanged (`None`: no bgbg message of a known kind, or one that does not
/// decode).
#[must_use]
pub fn restamp(bytes: &[u8], stamp_us: u64) -> Option<Vec<u8>> {
    by_kind!(bytes, restamp_type, stamp_us).flatten()
}

/// Decode any bgbg payload by the kind in its header.
#[must_use]
pub fn describe(bytes: &[u8], json: bool) -> String {
    let decoded = if json {
        decode_json(bytes).map(|d| match d {
            Ok((name, m)) => serde_json::json!({ "type": name, "message": m }).to_string(),
            Err((name, e)) => format!("<undecodable {name}: {e}>"),
        })
    } else {
        by_kind!(bytes, render)
    };
    decoded.unwrap_or_else(|| match std::str::from_utf8(bytes) {
        Ok(text) => text.to_owned(),
        Err(_) => format!("<{} bytes, not a bgbg payload>", bytes.len()),
    })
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

/// Run the spy.
///
/// # Errors
/// Bad prefix or a bus failure.
pub async fn spy(args: &SpyArgs) -> Result<()> {
    let keys = Keys::new(&args.prefix)?;
    let node = join_as_tool(&keys, &args.hub, "spy").await?;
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

/// Where the running cell a tool talks to is: the options of `bgbg status`,
/// `bgbg estop` and `bgbg fault-reset`.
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

/// Options of `bgbg status`.
pub type StatusArgs = CellArgs;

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_in_json_is_its_pixel_count_and_mean_not_its_pixels() {
        let frame = Frame {
            seq: 2,
            stamp_us: 5,
            width: 4,
            height: 2,
            pan_tilt: None,
            pixels: vec![0, 10, 20, 30, 40, 50, 60, 70],
        };
        let bytes = bus::encode(&frame).expect("encodes");
        let Some(Ok((name, v))) = decode_json(&bytes) else {
            panic!("decodes");
        };
        assert_eq!(name, "bgbg.Frame");
        assert_eq!(v["width"], 4);
        assert_eq!(v["pixels"], serde_json::json!({ "bytes": 8, "mean": 35.0 }));
        assert!(describe(&bytes, false).contains("<8 bytes>"));
    }

    #[test]
    fn describe_decodes_by_kind_and_survives_garbage() {
        let p = Progress {
            seq: 3,
            stamp_us: 4,
            placed: 1,
            total: 2,
            normalised_loss: 0.5,
            assembled: false,
        };
        let bytes = bus::encode(&p).expect("encode");
        assert!(describe(&bytes, false).starts_with("Progress {"));
        let json: serde_json::Value = serde_json::from_str(&describe(&bytes, true)).expect("json");
        assert_eq!(json["type"], "bgbg.Progress");
        assert_eq!(json["message"]["placed"], 1);
        assert_eq!(describe(b"{\"a\":1}", false), "{\"a\":1}");
        assert!(describe(&[0xff, 0x00, 0x13], false).contains("not a bgbg payload"));
        let mut broken = bytes.clone();
        broken.truncate(7);
        assert!(describe(&broken, false).contains("undecodable"));
    }
}
