//! zenoh session settings of a cell.
//!
//! Default: **peer mode on loopback**, multicast scouting off, explicit
//! endpoints, so no router is needed and nothing leaks onto a network. One
//! process of a cell (the launcher) listens on the **hub endpoint**, default
//! `tcp/127.0.0.1:7447`; every other process listens on an ephemeral
//! loopback port and connects to the hub, and gossip scouting over that link
//! lets the peers find each other. Tools (`z_sub -e tcp/127.0.0.1:7447`,
//! Python `eclipse-zenoh` in client mode) connect to the same endpoint. For
//! several hosts, run `zenohd` (config in `deploy/`) and point every process
//! at it with `--connect`.

use zenoh::bytes::Encoding;

use crate::messages::{Message, Stream};

/// Default hub endpoint of a cell.
pub const DEFAULT_HUB: &str = "tcp/127.0.0.1:7447";

/// How a process joins its cell's bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusConfig {
    /// zenoh mode: `peer` (default) or `client`.
    pub mode: String,
    /// Endpoints to listen on (the hub listens on the hub endpoint; others
    /// on `tcp/127.0.0.1:0`, an ephemeral port).
    pub listen: Vec<String>,
    /// Endpoints to connect to (the hub, or a router).
    pub connect: Vec<String>,
}

impl BusConfig {
    /// The hub of a cell: listens on `hub`.
    #[must_use]
    pub fn hub(hub: &str) -> Self {
        Self {
            mode: "peer".into(),
            listen: vec![hub.to_owned()],
            connect: Vec::new(),
        }
    }

    /// A member of a cell: ephemeral loopback listener, connects to `hub`.
    #[must_use]
    pub fn member(hub: &str) -> Self {
        Self {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![hub.to_owned()],
        }
    }

    /// A tool (spy, status, tests): client mode, no listener, gives up
    /// after 5 s when the hub is not there.
    #[must_use]
    pub fn tool(hub: &str) -> Self {
        Self {
            mode: "client".into(),
            listen: Vec::new(),
            connect: vec![hub.to_owned()],
        }
    }

    /// The zenoh configuration.
    ///
    /// # Errors
    /// A message when a setting is rejected by zenoh (e.g. a malformed
    /// endpoint).
    pub fn to_zenoh(&self) -> Result<zenoh::Config, String> {
        let mut c = zenoh::Config::default();
        let json = |v: &[String]| serde_json::to_string(v).map_err(|e| e.to_string());
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| format!("zenoh setting {key} = {value}: {e}"))
        };
        set(&mut c, "mode", format!("\"{}\"", self.mode))?;
        set(&mut c, "listen/endpoints", json(&self.listen)?)?;
        set(&mut c, "connect/endpoints", json(&self.connect)?)?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "true".into())?;
        if self.mode == "client" {
            // A tool: fail fast when the cell is not there.
            set(&mut c, "connect/timeout_ms", "5000".into())?;
            set(&mut c, "connect/exit_on_failure", "true".into())?;
        } else {
            // Keep retrying the hub: processes may start before it.
            set(&mut c, "connect/timeout_ms", "-1".into())?;
            set(&mut c, "connect/exit_on_failure", "false".into())?;
        }
        set(&mut c, "listen/exit_on_failure", "true".into())?;
        Ok(c)
    }
}

/// The zenoh encoding of a message type: `application/octet-stream` with
/// the schema `bgbg.<Type>.v<version>` (the type's [`Message::VERSION`]),
/// so tools can tell what a sample is.
#[must_use]
pub fn encoding_of<M: Message>() -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(format!("{}.v{}", M::NAME, M::VERSION))
}

/// Ask every queryable matching `key` (all of them, each reply kept: no
/// consolidation) and collect the samples of their successful replies,
/// waiting at most `timeout`.
///
/// # Errors
/// The query could not be sent.
pub async fn ask_all(
    session: &zenoh::Session,
    key: &str,
    timeout: std::time::Duration,
) -> Result<Vec<zenoh::sample::Sample>, zenoh::Error> {
    let replies = session
        .get(key)
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.into_result() {
            out.push(sample);
        }
    }
    Ok(out)
}

/// Quality of service of a publisher, chosen per key (see `docs/bus.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// zenoh priority.
    pub priority: zenoh::qos::Priority,
    /// `Drop` for latest-value streams (a newer sample supersedes a lost
    /// one), `Block` where every sample matters.
    pub congestion_control: zenoh::qos::CongestionControl,
    /// Send at once, without batching.
    pub express: bool,
}

/// The QoS of each stream.
#[must_use]
pub fn qos_for(stream: Stream) -> Qos {
    use zenoh::qos::{CongestionControl, Priority};
    let (priority, congestion_control, express) = match stream {
        Stream::HandTarget => (Priority::RealTime, CongestionControl::Drop, true),
        Stream::HandState | Stream::SubGoal => {
            (Priority::InteractiveHigh, CongestionControl::Drop, true)
        }
        // Snapshots start every arm's replanning: sent at once.
        Stream::WorldState => (Priority::DataHigh, CongestionControl::Drop, true),
        Stream::Detections => (Priority::DataHigh, CongestionControl::Drop, false),
        Stream::Frames => (Priority::DataLow, CongestionControl::Drop, false),
        Stream::Progress => (Priority::Background, CongestionControl::Block, false),
        Stream::Safety => (Priority::RealTime, CongestionControl::Block, true),
    };
    Qos {
        priority,
        congestion_control,
        express,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::SubGoalMsg;

    #[test]
    fn configs_are_accepted_by_zenoh() {
        assert!(BusConfig::hub(DEFAULT_HUB).to_zenoh().is_ok());
        assert!(BusConfig::member(DEFAULT_HUB).to_zenoh().is_ok());
        let bad = BusConfig {
            mode: "peer".into(),
            listen: vec!["not an endpoint".into()],
            connect: Vec::new(),
        };
        assert!(bad.to_zenoh().is_err());
    }

    #[test]
    fn encodings_name_the_message_type() {
        assert_eq!(
            encoding_of::<SubGoalMsg>().to_string(),
            "application/octet-stream;bgbg.SubGoal.v1"
        );
    }

    #[test]
    fn targets_outrank_everything() {
        assert_eq!(
            qos_for(Stream::HandTarget).priority,
            zenoh::qos::Priority::RealTime
        );
        assert!(qos_for(Stream::HandTarget).express);
    }
}
