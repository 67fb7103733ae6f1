//! Recording: a cell's bus in an MCAP file (<https://mcap.dev>, the
//! robotics ecosystem's log format; `bgbg record`, [`record`]), what a file
//! holds (`bgbg inspect`, [`inspect`]) and its messages published again at
//! their recorded pace (`bgbg replay`, [`replay`]). `docs/recording.md`
//! describes the file.
//!
//! One channel per key seen, its payloads byte for byte (the bgbg header
//! kept), message encoding [`BGBG_ENCODING`], and a schema per message type
//! naming the type and its header version. Beside each such channel a `json`
//! channel, `json/<key>`, carries the decoded message so that standard MCAP
//! tools can plot a run. `log_time` is the receive time, `publish_time` the
//! sender's stamp. Chunks are zstd-compressed and closed every second, so a
//! file whose recorder was killed is readable up to its last closed chunk.

pub mod inspect;
pub mod record;
pub mod replay;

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
