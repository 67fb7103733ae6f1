//! `bgbg record`: a cell's bus in an MCAP file, written as it arrives
//! ([`Recording`]; the layout is [`crate::recording`]'s).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use bus::codec::peek_header;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions};

use super::{
    RecordError, BGBG_ENCODING, JSON_PREFIX, METADATA_NAME, RECORDING_FIELD, SCENARIO_TEXT,
    SCHEMA_ENCODING,
};
use crate::cell::{deadline_in, join_as_tool, until, CellArgs};
use crate::payload::decode_json;

/// An MCAP file being written.
pub struct Recording<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: HashMap<String, u16>,
    json_channels: HashMap<String, u16>,
    schemas: HashMap<(u16, u8), u16>,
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
        let header = peek_header(payload).filter(|_| decoded.is_some());
        let channel = match self.channels.get(key) {
            Some(&id) => id,
            None => {
                let (schema, message_encoding) = match (header, &decoded) {
                    (Some((kind, version)), Some(Ok((name, _)) | Err((name, _)))) => {
                        (self.schema(kind, version, name)?, BGBG_ENCODING)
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

    /// The schema of a message type at one payload version (the header's
    /// byte 2, which each type versions on its own: `docs/bus.md`).
    fn schema(&mut self, kind: u16, version: u8, name: &str) -> Result<u16, RecordError> {
        if let Some(&id) = self.schemas.get(&(kind, version)) {
            return Ok(id);
        }
        let data = format!("kind={kind};header={version}");
        let id = self
            .writer
            .add_schema(name, SCHEMA_ENCODING, data.as_bytes())?;
        self.schemas.insert((kind, version), id);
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

/// Options of `bgbg record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Key expression to record (default: everything of the cell, `<prefix>/**`).
    #[arg(long)]
    pub keys: Option<String>,
    /// The cell.
    #[command(flatten)]
    pub cell: CellArgs,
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
    let keys = args.cell.keys()?;
    let key = args.keys.clone().unwrap_or_else(|| keys.all());
    let mut metadata = BTreeMap::from([
        (
            "bgbg_version".to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        ),
        ("prefix".to_owned(), args.cell.prefix.clone()),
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
    let node = join_as_tool(&keys, &args.cell.hub, "record").await?;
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use bus::{encode, Phase, SubGoalMsg};

    /// The key of the fixtures' sub-goals.
    pub(crate) const KEY: &str = "bgbg/arm/left/subgoal";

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
    pub(crate) fn recorded() -> (Vec<u8>, Vec<u8>) {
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
}
