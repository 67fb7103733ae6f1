//! `bgbg inspect`: what an MCAP recording holds: counts per key, time
//! spans, gaps, decode errors and perception's delay.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use bus::codec::peek_kind;
use bus::{ComponentPoses, Message};
use serde::Serialize;

use super::{RecordError, BGBG_ENCODING, METADATA_NAME};
use crate::payload::decode_json;

/// Options of `bgbg inspect`.
#[derive(Debug, Clone, clap::Args)]
pub struct InspectArgs {
    /// The MCAP file.
    pub file: PathBuf,
    /// JSON instead of a table.
    #[arg(long)]
    pub json: bool,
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

/// Run `bgbg inspect`: print what the file holds.
///
/// # Errors
/// [`inspect_file`]'s.
pub fn execute(args: &InspectArgs) -> Result<ExitCode> {
    out!("{}", inspect_file(&args.file, args.json)?);
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::record::tests::{recorded, KEY};
    use crate::recording::record::Recording;
    use bus::encode;
    use std::fs::File;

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
