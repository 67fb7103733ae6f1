//! A live V4L2 (UVC) camera (cargo feature `v4l2`): opens a capture device,
//! negotiates a pixel format, size and frame rate, streams memory-mapped
//! buffers and turns each into grey ([`crate::buffer`]).
//!
//! Built on the `linuxvideo` crate: pure Rust over the kernel's V4L2 ioctls,
//! no C library, no bindgen, so the feature needs no system package to
//! build; at run time it needs a `/dev/videoN` the user may open (the
//! `video` group). Not verified against a real camera here: this machine
//! has no video device and no `vivid` or `v4l2loopback` module
//! (docs/perception.md).

use std::path::{Path, PathBuf};

use linuxvideo::format::{PixFormat, PixelFormat as Fourcc};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, CapabilityFlags, Device, Fract};

use crate::buffer::{choose, to_grey, BufferError, Layout, PixelFormat};
use crate::images::Grey;

/// What to ask the device for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixel format; `None`: the device's best for detection.
    pub format: Option<PixelFormat>,
    /// Frames per second to ask the driver for.
    pub fps: f64,
}

/// Why a device could not be opened or read.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// Opening the node or querying it failed (not there, no permission,
    /// not a V4L2 device).
    #[error(
        "{device}: {error} (is it a V4L2 device the user may open? `v4l2-ctl --list-devices`)"
    )]
    Open {
        /// The device path.
        device: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// A V4L2 node that cannot stream captured video.
    #[error("{device}: not a streaming video capture device (capabilities {caps})")]
    NotCapture {
        /// The device path.
        device: PathBuf,
        /// Its capabilities.
        caps: String,
    },
    /// No usable pixel format, or another size than asked for.
    #[error("{device}: {reason} (`v4l2-ctl -d {device} --list-formats-ext` lists what it offers)")]
    Format {
        /// The device path.
        device: PathBuf,
        /// What did not fit.
        reason: String,
    },
    /// A system call on the stream failed.
    #[error("{device}: {what}: {error}")]
    Io {
        /// The device path.
        device: PathBuf,
        /// The step that failed.
        what: &'static str,
        /// The system's error.
        error: std::io::Error,
    },
    /// A frame the driver marked corrupt, or that does not convert.
    #[error("{device}: bad frame: {reason}")]
    Frame {
        /// The device path.
        device: PathBuf,
        /// Why.
        reason: String,
    },
}

impl CaptureError {
    /// Whether capture can go on after this (a bad frame), or the device
    /// is gone or unusable.
    #[must_use]
    pub fn is_fatal(&self) -> bool {
        match self {
            Self::Frame { .. } => false,
            Self::Io { error, .. } => error.kind() != std::io::ErrorKind::Interrupted,
            _ => true,
        }
    }
}

/// A streaming capture device.
pub struct Capture {
    device: PathBuf,
    stream: ReadStream,
    layout: Layout,
    card: String,
    fps: Option<f64>,
}

impl std::fmt::Debug for Capture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Capture")
            .field("device", &self.device)
            .field("layout", &self.layout)
            .field("card", &self.card)
            .field("fps", &self.fps)
            .finish_non_exhaustive()
    }
}

/// Open `device` and start streaming as `request` asks.
///
/// # Errors
/// The node cannot be opened or is no capture device; it offers no format
/// this reads (or not the one asked for); the driver gives another format
/// or size than asked for; streaming cannot start.
pub fn open(device: &Path, request: &Request) -> Result<Capture, CaptureError> {
    let path = device.to_path_buf();
    let dev = Device::open(device).map_err(|error| CaptureError::Open {
        device: path.clone(),
        error,
    })?;
    let caps = dev.capabilities().map_err(|error| CaptureError::Open {
        device: path.clone(),
        error,
    })?;
    let flags = caps.device_capabilities();
    if !flags.contains(CapabilityFlags::VIDEO_CAPTURE | CapabilityFlags::STREAMING) {
        return Err(CaptureError::NotCapture {
            device: path,
            caps: format!("{flags:?}"),
        });
    }
    let card = caps.card().to_string();
    let mut offered = Vec::new();
    for desc in dev.formats(BufType::VIDEO_CAPTURE) {
        let desc = desc.map_err(|error| CaptureError::Io {
            device: path.clone(),
            what: "listing its formats",
            error,
        })?;
        offered.push(desc.pixel_format().as_fourcc());
    }
    let format = choose(&offered, request.format).map_err(|reason| CaptureError::Format {
        device: path.clone(),
        reason,
    })?;
    let asked = PixFormat::new(
        request.width,
        request.height,
        Fourcc::from_fourcc(format.fourcc()),
    );
    let capture = dev
        .video_capture(asked)
        .map_err(|source| CaptureError::Format {
            device: path.clone(),
            reason: format!(
                "{}×{} {format}: the driver refused it ({source})",
                request.width, request.height
            ),
        })?;
    let got = capture.format();
    let got_format = got.pixel_format().as_fourcc();
    if got_format != format.fourcc()
        || (got.width(), got.height()) != (request.width, request.height)
    {
        return Err(CaptureError::Format {
            device: path,
            reason: format!(
                "asked {}×{} {format}, the driver gives {}×{} {}",
                request.width,
                request.height,
                got.width(),
                got.height(),
                crate::buffer::fourcc_text(got_format)
            ),
        });
    }
    let layout = Layout {
        format,
        width: got.width() as usize,
        height: got.height() as usize,
        bytes_per_line: got.bytes_per_line() as usize,
    };
    let want = frame_interval(request.fps).map(|(n, d)| Fract::new(n, d));
    let fps = want.and_then(|want| match capture.set_frame_interval(want) {
        Ok(got) if got.numerator() > 0 => {
            Some(f64::from(got.denominator()) / f64::from(got.numerator()))
        }
        Ok(_) => None,
        Err(e) => {
            tracing::warn!(device = %path.display(), error = %e, "the driver keeps its frame rate");
            None
        }
    });
    let stream = capture.into_stream().map_err(|error| CaptureError::Io {
        device: path.clone(),
        what: "starting the stream",
        error,
    })?;
    Ok(Capture {
        device: path,
        stream,
        layout,
        card,
        fps,
    })
}

/// The frame interval of `fps` frames a second as V4L2 gives it, seconds
/// as (numerator, denominator), to a thousandth of a frame a second;
/// `None` for no rate (zero, negative, not finite).
#[must_use]
pub fn frame_interval(fps: f64) -> Option<(u32, u32)> {
    let per_ms = (fps * 1000.0).round();
    (fps.is_finite() && per_ms >= 1.0 && per_ms <= f64::from(u32::MAX))
        .then_some((1000, per_ms as u32))
}

impl Capture {
    /// The negotiated layout.
    #[must_use]
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The device's name as its driver gives it.
    #[must_use]
    pub fn card(&self) -> &str {
        &self.card
    }

    /// The frame rate the driver agreed to, if it said.
    #[must_use]
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// Wait for the next frame and return its grey image.
    ///
    /// # Errors
    /// The stream failed ([`CaptureError::is_fatal`]) or the frame is bad.
    pub fn next_grey(&mut self) -> Result<Grey, CaptureError> {
        let layout = self.layout;
        let converted: Result<Grey, String> = self
            .stream
            .dequeue(|buf| {
                Ok(if buf.is_error() {
                    Err("the driver marked the buffer corrupt".to_string())
                } else {
                    to_grey(&layout, &buf).map_err(|e: BufferError| e.to_string())
                })
            })
            .map_err(|error| CaptureError::Io {
                device: self.device.clone(),
                what: "dequeuing a frame",
                error,
            })?;
        converted.map_err(|reason| CaptureError::Frame {
            device: self.device.clone(),
            reason,
        })
    }
}
