//! `bgbg record` and `bgbg inspect`: a cell's bus in an MCAP file
//! (<https://mcap.dev>, the robotics ecosystem's log format), and what is in
//! one. `docs/recording.md` describes the file.
//!
//! One channel per key seen, its payloads byte for byte (the bgbg header
//! kept), message encoding [`BGBG_ENCODING`], and a schema per message type
//! naming the type and its header version. Beside each such channel a `json`
//! channel, `json/<key>`, carries the decoded message so that standard MCAP
//! tools can plot a run. `log_time` is the receive time, `publish_time` the
//! sender's stamp. Chunks are zstd-compressed and closed every second, so a
//! file whose recorder was killed is readable up to its last closed chunk.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use bus::codec::{peek_kind, FORMAT_VERSION};
use bus::Keys;
use bus::{ComponentPoses, Message};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions};
use serde::Serialize;

use crate::spy::{deadline_in, decode_json, until};

/// Message encoding of the channels that carry bgbg payloads as sent.
pub const BGBG_ENCODING: &str = "x-bgbg";
/// Schema encoding of a bgbg message type: its data is `kind=K;header=V`.
pub const SCHEMA_ENCODING: &str = "x-bgbg-header";
/// Topic prefix of the decoded twin of a channel.
pub const JSON_PREFIX: &str = "json/";
/// Status field of a recorder that is subscribed: the key expression it
/// records.
pub const RECORDING_FIELD: &str = "recording";
/// Key, in the [`METADATA_NAME`] metadata record, of the scenario file's text
/// (`scenario` is its path as the recorder was given it).
pub const SCENARIO_TEXT: &str = "scenario_toml";

/// Name of the metadata record that says what was recorded.
pub const METADATA_NAME: &str = "bgbg";

/// Errors of a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The MCAP writer or reader failed.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The bytes do not start with MCAP's magic.
    #[error("not an MCAP file (no MCAP magic at its start)")]
    NotMcap,
    /// A decoded message did not serialise to JSON.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

/// An MCAP file being written.
pub struct Recording<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: HashMap<String, u16>,
    json_channels: HashMap<String, u16>,
    schemas: HashMap<u16, u16>,
    sequence: u32,
}

impl<W: Write + Seek> Recording<W> {
    /// Start a recording on `w` with a [`METADATA_NAME`] metadata record.
    ///
    /// # Errors
    /// The writer fails.
    pub fn create(w: W, metadata: BTreeMap<String, String>) -> Result<Self, RecordError> {
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .profile("")
            .library(concat!("bgbg ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        writer.write_metadata(&Metadata {
            name: METADATA_NAME.to_owned(),
            metadata,
        })?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            json_channels: HashMap::new(),
            schemas: HashMap::new(),
            sequence: 0,
        })
    }

    /// Record one sample of `key` (its zenoh `encoding`), received at
    /// `log_time_ns` (ns since the Unix epoch).
    ///
    /// # Errors
    /// The writer fails.
    pub fn write(
        &mut self,
        key: &str,
        encoding: &str,
        payload: &[u8],
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        let decoded = decode_json(payload);
        let kind = peek_kind(payload).filter(|_| decoded.is_some());
        let channel = match self.channels.get(key) {
            Some(&id) => id,
            None => {
                let (schema, message_encoding) = match (kind, &decoded) {
                    (Some(kind), Some(Ok((name, _)) | Err((name, _)))) => {
                        (self.schema(kind, name)?, BGBG_ENCODING)
                    }
                    _ => (0, encoding),
                };
                let meta = BTreeMap::from([("zenoh_encoding".to_owned(), encoding.to_owned())]);
                let id = self
                    .writer
                    .add_channel(schema, key, message_encoding, &meta)?;
                self.channels.insert(key.to_owned(), id);
                id
            }
        };
        let stamp_ns = decoded
            .as_ref()
            .and_then(|d| d.as_ref().ok())
            .and_then(|(_, m)| m.get("stamp_us"))
            .and_then(serde_json::Value::as_u64)
            .map_or(log_time_ns, |us| us.saturating_mul(1000));
        self.put(channel, payload, log_time_ns, stamp_ns)?;
        if let Some(Ok((_, message))) = decoded {
            let id = match self.json_channels.get(key) {
                Some(&id) => id,
                None => {
                    let topic = format!("{JSON_PREFIX}{key}");
                    let id = self
                        .writer
                        .add_channel(0, &topic, "json", &BTreeMap::new())?;
                    self.json_channels.insert(key.to_owned(), id);
                    id
                }
            };
            let text = serde_json::to_vec(&message)?;
            self.put(id, &text, log_time_ns, stamp_ns)?;
        }
        Ok(())
    }

    fn schema(&mut self, kind: u16, name: &str) -> Result<u16, RecordError> {
        if let Some(&id) = self.schemas.get(&kind) {
            return Ok(id);
        }
        let data = format!("kind={kind};header={FORMAT_VERSION}");
        let id = self
            .writer
            .add_schema(name, SCHEMA_ENCODING, data.as_bytes())?;
        self.schemas.insert(kind, id);
        Ok(id)
    }

    fn put(
        &mut self,
        channel_id: u16,
        data: &[u8],
        log: u64,
        publish: u64,
    ) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log,
                publish_time: publish,
            },
            data,
        )?;
        Ok(())
    }

    /// Close the current chunk and flush it to the file: a reader recovers
    /// everything up to here even if the file is never finished.
    ///
    /// # Errors
    /// The writer fails.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Write the summary and the footer.
    ///
    /// # Errors
    /// The writer fails.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.writer.finish()?;
        Ok(())
    }
}

/// What one channel of a recording holds ([`inspect`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelReport {
    /// The key (topic).
    pub topic: String,
    /// Its message encoding.
    pub encoding: String,
    /// Its schema's name, if any.
    pub schema: Option<String>,
    /// Messages.
    pub messages: u64,
    /// First and last `log_time`, ns.
    pub first_ns: u64,
    /// Last `log_time`, ns.
    pub last_ns: u64,
    /// The longest interval between two of its messages, s.
    pub max_gap_s: f64,
    /// Messages whose `log_time` is earlier than the one before.
    pub out_of_order: u64,
    /// bgbg payloads that do not decode.
    pub decode_errors: u64,
}

/// Perception's delay in a recording: for every component pose that a
/// `bgbg.ComponentPoses` message carries from a newer detection than the
/// message before it, the message's `stamp_us` minus the detection's
/// (`last_seen_us`, the camera frame's stamp): from the frame to the
/// published pose, on the host's one clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PerceptionDelay {
    /// Fresh component poses.
    pub samples: usize,
    /// Median, ms.
    pub median_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
}

impl PerceptionDelay {
    fn of(mut delays_us: Vec<u64>) -> Option<Self> {
        if delays_us.is_empty() {
            return None;
        }
        delays_us.sort_unstable();
        #[allow(
            clippy::cast_precision_loss,
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss
        )]
        let at =
            |q: f64| delays_us[((delays_us.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
        Some(Self {
            samples: delays_us.len(),
            median_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: at(1.0),
        })
    }
}

/// What a recording holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inspection {
    /// Its [`METADATA_NAME`] metadata.
    pub metadata: BTreeMap<String, String>,
    /// Per channel, in topic order.
    pub channels: Vec<ChannelReport>,
    /// Messages in all.
    pub messages: u64,
    /// Whether the file was finished (footer and end magic); an unfinished
    /// one is read up to its last whole chunk.
    pub finished: bool,
    /// Why reading stopped early, if it did.
    pub truncated: Option<String>,
    /// From camera frame to published component pose, when the file has
    /// `bgbg.ComponentPoses` messages.
    pub perception_delay: Option<PerceptionDelay>,
}

/// Read a recording (`bytes` of an MCAP file).
///
/// # Errors
/// Not an MCAP file at all (no header).
pub fn inspect(bytes: &[u8]) -> Result<Inspection, RecordError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::NotMcap);
    }
    let finished = bytes.ends_with(mcap::MAGIC);
    let mut metadata = BTreeMap::new();
    for record in mcap::read::LinearReader::new_with_options(
        bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == METADATA_NAME => {
                metadata = m.metadata;
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let mut channels: BTreeMap<String, ChannelReport> = BTreeMap::new();
    let mut messages = 0;
    let mut truncated = None;
    let mut last_seen: HashMap<(String, u16), u64> = HashMap::new();
    let mut delays = Vec::new();
    for message in
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())?
    {
        let m = match message {
            Ok(m) => m,
            Err(e) => {
                truncated = Some(e.to_string());
                break;
            }
        };
        messages += 1;
        let report = channels
            .entry(m.channel.topic.clone())
            .or_insert_with(|| ChannelReport {
                topic: m.channel.topic.clone(),
                encoding: m.channel.message_encoding.clone(),
                schema: m.channel.schema.as_ref().map(|s| s.name.clone()),
                messages: 0,
                first_ns: m.log_time,
                last_ns: m.log_time,
                max_gap_s: 0.0,
                out_of_order: 0,
                decode_errors: 0,
            });
        if report.messages > 0 {
            if m.log_time < report.last_ns {
                report.out_of_order += 1;
            } else {
                let gap = (m.log_time - report.last_ns) as f64 * 1e-9;
                report.max_gap_s = report.max_gap_s.max(gap);
            }
        }
        report.messages += 1;
        report.first_ns = report.first_ns.min(m.log_time);
        report.last_ns = report.last_ns.max(m.log_time);
        if report.encoding == BGBG_ENCODING {
            if peek_kind(&m.data) == Some(ComponentPoses::KIND) {
                if let Ok(poses) = bus::decode::<ComponentPoses>(&m.data) {
                    for c in &poses.components {
                        let seen = last_seen
                            .entry((m.channel.topic.clone(), c.id))
                            .or_insert(0);
                        if c.last_seen_us > *seen {
                            *seen = c.last_seen_us;
                            delays.push(poses.stamp_us.saturating_sub(c.last_seen_us));
                        }
                    }
                }
            }
            if !matches!(decode_json(&m.data), Some(Ok(_))) {
                report.decode_errors += 1;
            }
        }
    }
    Ok(Inspection {
        metadata,
        channels: channels.into_values().collect(),
        messages,
        finished,
        truncated,
        perception_delay: PerceptionDelay::of(delays),
    })
}

/// Options of `bgbg record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Key expression to record (default: everything of the cell, `<prefix>/**`).
    #[arg(long)]
    pub keys: Option<String>,
    /// Key prefix of the cell.
    #[arg(long, default_value = bus::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Endpoint of the cell's hub.
    #[arg(long, default_value = bus::DEFAULT_HUB)]
    pub hub: String,
    /// Stop after this many seconds (default: on SIGINT or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// The scenario file the cell runs, named in the file's metadata.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// The seed the cell runs, named in the file's metadata.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The cell's `--speed`, named in the file's metadata (`bgbg view` turns
    /// stamps into simulated time with it).
    #[arg(long)]
    pub speed: Option<f64>,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Run the recorder until SIGINT, SIGTERM or `--duration`; then finish
/// the file. Prints how many messages it wrote.
///
/// # Errors
/// The file cannot be written, a bad prefix, or a bus failure.
pub async fn record(args: &RecordArgs) -> Result<()> {
    let keys = Keys::new(&args.prefix)?;
    let key = args.keys.clone().unwrap_or_else(|| keys.all());
    let mut metadata = BTreeMap::from([
        (
            "bgbg_version".to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        ),
        ("prefix".to_owned(), args.prefix.clone()),
        ("keys".to_owned(), key.clone()),
    ]);
    if let Some(s) = &args.scenario {
        metadata.insert("scenario".to_owned(), s.display().to_string());
        // The file's text too, so that the recording is whole wherever it is
        // read (`bgbg view` draws the table and parts from it).
        match std::fs::read_to_string(s) {
            Ok(text) => {
                metadata.insert(SCENARIO_TEXT.to_owned(), text);
            }
            Err(e) => tracing::warn!(
                "the scenario {} cannot be read ({e}): the recording names it without its text",
                s.display()
            ),
        }
    }
    if let Some(seed) = args.seed {
        metadata.insert("seed".to_owned(), seed.to_string());
    }
    if let Some(speed) = args.speed {
        if !(speed.is_finite() && speed > 0.0) {
            anyhow::bail!("--speed must be a positive number, not {speed}");
        }
        metadata.insert("speed".to_owned(), speed.to_string());
    }
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut recording = Recording::create(BufWriter::new(file), metadata)?;
    let node = crate::spy::join_as_tool(&keys, &args.hub, "record").await?;
    let sub = node
        .session()
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("subscribe {key}: {e}"))?;
    // In the status from here on: `bgbg launch --record` starts the cell
    // once it reads this.
    node.set_field(RECORDING_FIELD, serde_json::Value::String(key.clone()));
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    let deadline = deadline_in(args.duration);
    let mut flush = tokio::time::interval(Duration::from_secs(1));
    let mut written = 0u64;
    loop {
        tokio::select! {
            () = until(deadline) => break,
            _ = tokio::signal::ctrl_c() => break,
            _ = term.recv() => break,
            _ = flush.tick() => recording.flush()?,
            sample = sub.recv_async() => {
                let Ok(sample) = sample else { break };
                let bytes = sample.payload().to_bytes();
                recording.write(
                    sample.key_expr().as_str(),
                    &sample.encoding().to_string(),
                    &bytes,
                    now_ns(),
                )?;
                written += 1;
                node.count("recorded");
            }
        }
    }
    recording.finish()?;
    println!("recorded {written} samples to {}", args.out.display());
    Ok(())
}

/// `bgbg inspect FILE`: print what a recording holds, as a table or JSON.
///
/// # Errors
/// The file cannot be read or is no MCAP file.
pub fn inspect_file(path: &Path, json: bool) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let report = inspect(&bytes).with_context(|| format!("{} is no MCAP file", path.display()))?;
    if json {
        return Ok(serde_json::to_string_pretty(&report)?);
    }
    let mut out = String::new();
    for (k, v) in &report.metadata {
        out += &format!("{k:14}{v}\n");
    }
    let span = |c: &ChannelReport| (c.last_ns.saturating_sub(c.first_ns)) as f64 * 1e-9;
    out += &format!(
        "{:44} {:>8} {:>8} {:>8} {:>6} {}\n",
        "topic", "messages", "span s", "max gap", "errors", "schema"
    );
    for c in &report.channels {
        out += &format!(
            "{:44} {:>8} {:>8.2} {:>8.3} {:>6} {}\n",
            c.topic,
            c.messages,
            span(c),
            c.max_gap_s,
            c.decode_errors + c.out_of_order,
            c.schema.as_deref().unwrap_or(&c.encoding)
        );
    }
    if let Some(d) = &report.perception_delay {
        out += &format!(
            "perception delay (frame stamp to published pose): median {:.1} ms, p99 {:.1} ms, max {:.1} ms over {} fresh poses\n",
            d.median_ms, d.p99_ms, d.max_ms, d.samples
        );
    }
    out += &format!(
        "{} messages in {} channels; {}",
        report.messages,
        report.channels.len(),
        match (&report.truncated, report.finished) {
            (Some(why), _) => format!("unfinished, read up to its last whole chunk ({why})"),
            (None, true) => "finished".to_owned(),
            (None, false) => "unfinished, read to its end".to_owned(),
        }
    );
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use bus::{encode, Phase, SubGoalMsg};

    const KEY: &str = "bgbg/arm/left/subgoal";

    /// A sub-goal payload with `seq` and `stamp_us` both `stamp_us`.
    pub(crate) fn sub_goal(stamp_us: u64) -> Vec<u8> {
        encode(&SubGoalMsg {
            arm: 0,
            seq: stamp_us,
            snapshot_seq: 0,
            component: Some(1),
            energy: 0.5,
            holding: false,
            phase: Phase::Approach,
            stamp_us,
        })
        .expect("encodes")
    }

    /// Ten sub-goals 1 s apart, one bgbg header with a broken body, one
    /// payload that is no bgbg message: the file's bytes after the fifth
    /// sub-goal and a flush (what a killed recorder leaves), and the
    /// finished file.
    fn recorded() -> (Vec<u8>, Vec<u8>) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.mcap");
        let file = File::create(&path).expect("file");
        let mut rec =
            Recording::create(file, BTreeMap::from([("seed".to_owned(), "7".to_owned())]))
                .expect("create");
        let mut killed = Vec::new();
        for i in 0..10u64 {
            let at = 5_000_000_000 + i * 1_000_000_000;
            rec.write(KEY, "application/octet-stream", &sub_goal(1_000 + i), at)
                .expect("write");
            if i == 4 {
                rec.flush().expect("flush");
                killed = std::fs::read(&path).expect("read");
            }
        }
        let mut broken = sub_goal(1);
        broken.truncate(8);
        rec.write(KEY, "application/octet-stream", &broken, 16_000_000_000)
            .expect("write");
        rec.write("bgbg/other", "text/plain", b"hello", 17_000_000_000)
            .expect("write");
        rec.finish().expect("finish");
        (killed, std::fs::read(&path).expect("read"))
    }

    #[test]
    fn a_recording_reads_back_byte_for_byte_with_schemas_stamps_and_json_twins() {
        let (_, bytes) = recorded();
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .expect("an mcap file")
            .collect::<Result<_, _>>()
            .expect("every message reads");
        let raw: Vec<_> = messages.iter().filter(|m| m.channel.topic == KEY).collect();
        assert_eq!(raw.len(), 11);
        for (i, m) in raw.iter().take(10).enumerate() {
            let i = i as u64;
            assert_eq!(
                m.data.as_ref(),
                sub_goal(1_000 + i).as_slice(),
                "byte for byte"
            );
            assert_eq!(m.log_time, 5_000_000_000 + i * 1_000_000_000);
            assert_eq!(m.publish_time, (1_000 + i) * 1_000, "the sender's stamp");
        }
        let channel = &raw[0].channel;
        assert_eq!(channel.message_encoding, BGBG_ENCODING);
        let schema = channel.schema.as_ref().expect("a schema");
        assert_eq!(schema.name, "bgbg.SubGoal");
        assert_eq!(schema.encoding, SCHEMA_ENCODING);
        assert_eq!(schema.data.as_ref(), b"kind=3;header=1");
        // The broken one: kept as sent, stamped when received, no JSON twin.
        assert_eq!(raw[10].publish_time, raw[10].log_time);
        let json: Vec<_> = messages
            .iter()
            .filter(|m| m.channel.topic == format!("{JSON_PREFIX}{KEY}"))
            .collect();
        assert_eq!(json.len(), 10);
        assert_eq!(json[0].channel.message_encoding, "json");
        let first: serde_json::Value = serde_json::from_slice(&json[0].data).expect("json");
        assert_eq!(first["stamp_us"], 1_000);
        assert_eq!(first["energy"], 0.5);
        // Not a bgbg payload: its zenoh encoding, no schema.
        let other = messages
            .iter()
            .find(|m| m.channel.topic == "bgbg/other")
            .expect("recorded");
        assert_eq!(other.channel.message_encoding, "text/plain");
        assert!(other.channel.schema.is_none());
        assert_eq!(other.data.as_ref(), b"hello");
    }

    #[test]
    fn inspect_counts_keys_spans_gaps_and_decode_errors_and_reads_a_killed_file_to_its_last_chunk()
    {
        let (killed, bytes) = recorded();
        let r = inspect(&bytes).expect("inspect");
        assert!(r.finished && r.truncated.is_none());
        assert_eq!(r.metadata.get("seed").map(String::as_str), Some("7"));
        assert_eq!(r.messages, 11 + 10 + 1);
        let sub = r.channels.iter().find(|c| c.topic == KEY).expect("channel");
        assert_eq!(sub.messages, 11);
        assert_eq!(sub.decode_errors, 1);
        assert_eq!(sub.out_of_order, 0);
        assert!((sub.max_gap_s - 2.0).abs() < 1e-9, "{}", sub.max_gap_s);
        assert_eq!(sub.last_ns - sub.first_ns, 11_000_000_000);
        // Killed after the flush: the first five, nothing lost before them.
        let k = inspect(&killed).expect("inspect a killed file");
        assert!(!k.finished);
        let sub = k.channels.iter().find(|c| c.topic == KEY).expect("channel");
        assert_eq!(sub.messages, 5);
        assert_eq!(sub.decode_errors, 0);
        // Not an MCAP file: an error, no panic.
        assert!(inspect(b"not an mcap file").is_err());
        let text = inspect_file_text(&bytes);
        assert!(text.contains(KEY) && text.contains("finished"), "{text}");
    }

    #[test]
    fn inspect_measures_perception_delay_from_frame_stamp_to_published_pose() {
        use bus::{ComponentPose, WirePose};
        let pose = |id: u16, seen: u64| ComponentPose {
            id,
            pose: WirePose::from_isometry(&nalgebra::Isometry3::identity()),
            last_seen_us: seen,
            stale: false,
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("p.mcap");
        let mut rec =
            Recording::create(File::create(&path).expect("file"), BTreeMap::new()).expect("create");
        let key = "bgbg/tags/components";
        for (seq, stamp_us, components) in [
            (1, 1_500, vec![pose(0, 1_000), pose(1, 1_100)]),
            // Component 0 not seen again: no new delay for it.
            (2, 2_300, vec![pose(0, 1_000), pose(1, 2_000)]),
        ] {
            let bytes = encode(&ComponentPoses {
                seq,
                stamp_us,
                components,
            })
            .expect("encodes");
            rec.write(key, "application/octet-stream", &bytes, stamp_us * 1000)
                .expect("write");
        }
        rec.finish().expect("finish");
        let r = inspect(&std::fs::read(&path).expect("read")).expect("inspect");
        let d = r.perception_delay.expect("a delay");
        assert_eq!(d.samples, 3);
        assert!(
            (d.median_ms - 0.4).abs() < 1e-9 && (d.max_ms - 0.5).abs() < 1e-9,
            "{d:?}"
        );
        // No component poses, no delay.
        assert!(inspect(&recorded().1)
            .expect("inspect")
            .perception_delay
            .is_none());
    }

    fn inspect_file_text(bytes: &[u8]) -> String {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.mcap");
        std::fs::write(&path, bytes).expect("write");
        inspect_file(&path, false).expect("inspect")
    }
}
