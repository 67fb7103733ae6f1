//! Any bgbg payload by the kind in its header: decoded to readable text or
//! JSON (`bgbg spy`, a recording's `json/` twins, `bgbg inspect`), the stream
//! its type travels on and a copy with a new stamp (`bgbg replay`).

use bus::codec::peek_kind;
use bus::{
    decode, ComponentPoses, Detections, EStopMsg, Frame, HandStateMsg, HandTarget, HeadAngles,
    JointStateMsg, JointTarget, Message, Progress, Stream, SubGoalMsg, WorldSnapshot,
};
use serde::Serialize;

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
            Some(JointTarget::KIND) => Some($f::<JointTarget>($bytes $(, $arg)*)),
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
