//! A camera driver's frame buffer to a grey image: the V4L2 pixel formats a
//! UVC or machine-vision camera delivers (`GREY`, `Y16 `, `YUYV`, `UYVY`,
//! `NV12`, `YU12`, `RGB3`, `BGR3`, `MJPG`, `JPEG`), with the driver's row
//! stride. Pure: no device, no I/O; the live source (`v4l2` feature) hands
//! its buffers here, and the conversions are tested without a camera.
//!
//! Grey is the luma the camera itself computed wherever there is one (the
//! `Y` bytes of YUV formats, a JPEG's `Y` channel through
//! [`crate::images::decode`]); for RGB formats it is ITU-R BT.601 luma, the
//! weights of those same YUV formats. `Y16 ` keeps the high byte.

use std::fmt;
use std::str::FromStr;

use crate::images::{decode, Grey};
use PixelFormat as Format;

/// A V4L2 pixel format this crate can turn into grey.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// `GREY`: 8-bit luma.
    Grey,
    /// `Y16 `: 16-bit little-endian luma.
    Y16,
    /// `YUYV`: packed 4:2:2, luma first.
    Yuyv,
    /// `UYVY`: packed 4:2:2, chroma first.
    Uyvy,
    /// `NV12`: a luma plane, then interleaved chroma at half resolution.
    Nv12,
    /// `YU12` (I420): a luma plane, then two chroma planes.
    Yu12,
    /// `RGB3`: 24-bit RGB.
    Rgb24,
    /// `BGR3`: 24-bit BGR.
    Bgr24,
    /// `MJPG`: motion JPEG (frames may omit the Huffman tables).
    Mjpeg,
    /// `JPEG`: JFIF stills.
    Jpeg,
}

impl PixelFormat {
    /// Every format, in the order the live source prefers them for tag
    /// detection: luma as the sensor gave it first, compressed formats last
    /// (JPEG's blocks move corners).
    pub const PREFERENCE: [Self; 10] = [
        Self::Grey,
        Self::Y16,
        Self::Yuyv,
        Self::Uyvy,
        Self::Nv12,
        Self::Yu12,
        Self::Rgb24,
        Self::Bgr24,
        Self::Mjpeg,
        Self::Jpeg,
    ];

    /// The format's V4L2 four-character code.
    #[must_use]
    pub const fn fourcc(self) -> [u8; 4] {
        match self {
            Self::Grey => *b"GREY",
            Self::Y16 => *b"Y16 ",
            Self::Yuyv => *b"YUYV",
            Self::Uyvy => *b"UYVY",
            Self::Nv12 => *b"NV12",
            Self::Yu12 => *b"YU12",
            Self::Rgb24 => *b"RGB3",
            Self::Bgr24 => *b"BGR3",
            Self::Mjpeg => *b"MJPG",
            Self::Jpeg => *b"JPEG",
        }
    }

    /// The format of a four-character code, if this crate reads it.
    #[must_use]
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        Self::PREFERENCE.into_iter().find(|f| f.fourcc() == code)
    }

    /// Bytes per pixel of the first plane's rows; `None` for compressed
    /// formats.
    #[must_use]
    pub const fn bytes_per_pixel(self) -> Option<usize> {
        match self {
            Self::Grey | Self::Nv12 | Self::Yu12 => Some(1),
            Self::Y16 | Self::Yuyv | Self::Uyvy => Some(2),
            Self::Rgb24 | Self::Bgr24 => Some(3),
            Self::Mjpeg | Self::Jpeg => None,
        }
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&fourcc_text(self.fourcc()))
    }
}

impl FromStr for PixelFormat {
    type Err = String;

    /// A four-character code as `v4l2-ctl --list-formats` prints it (`Y16`
    /// may be given without its trailing space).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let code: [u8; 4] = match s.as_bytes() {
            [a, b, c] => [*a, *b, *c, b' '],
            [a, b, c, d] => [*a, *b, *c, *d],
            _ => [0; 4],
        };
        Self::from_fourcc(code).ok_or_else(|| {
            let known: Vec<String> = Self::PREFERENCE.iter().map(ToString::to_string).collect();
            format!(
                "{s:?}: not a pixel format this reads (one of {})",
                known.join(", ")
            )
        })
    }
}

/// A four-character code as text (non-printing bytes escaped).
#[must_use]
pub fn fourcc_text(code: [u8; 4]) -> String {
    code.iter()
        .flat_map(|b| std::ascii::escape_default(*b))
        .map(char::from)
        .collect()
}

/// The format to capture in: the one asked for if the device offers it,
/// else the device's most preferred one ([`PixelFormat::PREFERENCE`]).
///
/// # Errors
/// The device does not offer the format asked for, or offers none this
/// reads; the message lists what it offers.
pub fn choose(offered: &[[u8; 4]], want: Option<PixelFormat>) -> Result<PixelFormat, String> {
    let list = || {
        let names: Vec<String> = offered.iter().map(|c| fourcc_text(*c)).collect();
        if names.is_empty() {
            "none".to_string()
        } else {
            names.join(", ")
        }
    };
    if let Some(want) = want {
        return if offered.contains(&want.fourcc()) {
            Ok(want)
        } else {
            Err(format!(
                "the device does not offer {want}; it offers {}",
                list()
            ))
        };
    }
    PixelFormat::PREFERENCE
        .into_iter()
        .find(|f| offered.contains(&f.fourcc()))
        .ok_or_else(|| format!("the device offers no pixel format this reads: {}", list()))
}

/// How a driver lays out one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Pixel format.
    pub format: PixelFormat,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Bytes from one row's start to the next's (of the first plane);
    /// ignored for compressed formats.
    pub bytes_per_line: usize,
}

/// A buffer that does not hold the frame its layout says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BufferError {
    /// A zero side.
    #[error("{width}×{height}: an empty frame")]
    Empty {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
    /// Rows shorter than their pixels.
    #[error("{bytes_per_line} bytes a row is less than {width} {format} pixels need")]
    Stride {
        /// Format.
        format: PixelFormat,
        /// Width.
        width: usize,
        /// The driver's stride.
        bytes_per_line: usize,
    },
    /// Fewer bytes than the rows need.
    #[error("{got} bytes, a {format} frame needs {need}")]
    Short {
        /// Format.
        format: PixelFormat,
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// A compressed frame that does not decode.
    #[error("{format} frame: {reason}")]
    Decode {
        /// Format.
        format: PixelFormat,
        /// The decoder's reason.
        reason: String,
    },
    /// A compressed frame of another size than negotiated.
    #[error("a {got_w}×{got_h} {format} frame where {want_w}×{want_h} was negotiated")]
    Size {
        /// Format.
        format: PixelFormat,
        /// Negotiated width.
        want_w: usize,
        /// Negotiated height.
        want_h: usize,
        /// Decoded width.
        got_w: usize,
        /// Decoded height.
        got_h: usize,
    },
}

/// The grey image of one frame buffer (only its used bytes).
///
/// # Errors
/// A buffer too short for its layout, a stride below the row's pixels, or a
/// compressed frame that does not decode to the negotiated size.
pub fn to_grey(layout: &Layout, data: &[u8]) -> Result<Grey, BufferError> {
    let Layout {
        format,
        width: w,
        height: h,
        bytes_per_line: stride,
    } = *layout;
    if w == 0 || h == 0 {
        return Err(BufferError::Empty {
            width: w,
            height: h,
        });
    }
    let Some(bpp) = format.bytes_per_pixel() else {
        let marked;
        let data = if format == Format::Mjpeg && !has_huffman_tables(data) {
            marked = avi1_marked(data);
            &marked[..]
        } else {
            data
        };
        let grey = decode(data).map_err(|reason| BufferError::Decode { format, reason })?;
        if (grey.width, grey.height) != (w, h) {
            return Err(BufferError::Size {
                format,
                want_w: w,
                want_h: h,
                got_w: grey.width,
                got_h: grey.height,
            });
        }
        return Ok(grey);
    };
    let row = w * bpp;
    if stride < row {
        return Err(BufferError::Stride {
            format,
            width: w,
            bytes_per_line: stride,
        });
    }
    // The last row needs only its pixels, not the padding after them.
    let need = stride * (h - 1) + row;
    if data.len() < need {
        return Err(BufferError::Short {
            format,
            need,
            got: data.len(),
        });
    }
    let rows = (0..h).map(|y| &data[y * stride..y * stride + row]);
    let mut pixels = Vec::with_capacity(w * h);
    match format {
        Format::Grey | Format::Nv12 | Format::Yu12 => {
            rows.for_each(|r| pixels.extend_from_slice(r))
        }
        Format::Y16 => rows.for_each(|r| pixels.extend(r.chunks_exact(2).map(|p| p[1]))),
        Format::Yuyv => rows.for_each(|r| pixels.extend(r.iter().step_by(2))),
        Format::Uyvy => rows.for_each(|r| pixels.extend(r.iter().skip(1).step_by(2))),
        Format::Rgb24 => {
            rows.for_each(|r| pixels.extend(r.chunks_exact(3).map(|p| bt601(p[0], p[1], p[2]))))
        }
        Format::Bgr24 => {
            rows.for_each(|r| pixels.extend(r.chunks_exact(3).map(|p| bt601(p[2], p[1], p[0]))))
        }
        Format::Mjpeg | Format::Jpeg => unreachable!("compressed formats return above"),
    }
    Ok(Grey {
        width: w,
        height: h,
        pixels,
    })
}

/// Whether a JPEG's headers (before its first scan) define Huffman tables.
fn has_huffman_tables(jpeg: &[u8]) -> bool {
    let mut i = 2;
    while i + 4 <= jpeg.len() && jpeg[i] == 0xFF {
        match jpeg[i + 1] {
            0xC4 => return true,
            0xDA => return false,
            _ => {}
        }
        i += 2 + usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
    }
    false
}

/// A UVC MJPEG frame leaves out its Huffman tables: they are the JPEG
/// spec's Annex K tables (OpenDML's MJPEG). The decoder fills them in for a
/// frame it knows is MJPEG, by the `AVI1` APP0 segment some cameras send;
/// this puts one in after the start-of-image marker of a frame without it.
fn avi1_marked(jpeg: &[u8]) -> Vec<u8> {
    const AVI1: [u8; 18] = [
        0xFF, 0xE0, 0x00, 0x10, b'A', b'V', b'I', b'1', 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    ];
    let mut out = Vec::with_capacity(jpeg.len() + AVI1.len());
    out.extend_from_slice(&jpeg[..jpeg.len().min(2)]);
    out.extend_from_slice(&AVI1);
    out.extend_from_slice(jpeg.get(2..).unwrap_or_default());
    out
}

/// ITU-R BT.601 luma of full-range RGB, rounded (weights ×256: 77, 150, 29).
#[must_use]
pub fn bt601(r: u8, g: u8, b: u8) -> u8 {
    let y = 77 * u32::from(r) + 150 * u32::from(g) + 29 * u32::from(b);
    // (255 × 256 + 128) >> 8 = 255: never above a byte.
    u8::try_from((y + 128) >> 8).unwrap_or(u8::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(format: PixelFormat, w: usize, h: usize, stride: usize) -> Layout {
        Layout {
            format,
            width: w,
            height: h,
            bytes_per_line: stride,
        }
    }

    #[test]
    fn fourccs_round_trip_and_parse_as_v4l2_ctl_prints_them() {
        for f in PixelFormat::PREFERENCE {
            assert_eq!(PixelFormat::from_fourcc(f.fourcc()), Some(f));
            assert_eq!(f.to_string().trim_end().parse::<PixelFormat>(), Ok(f));
        }
        assert_eq!("Y16".parse::<PixelFormat>(), Ok(PixelFormat::Y16));
        let why = "H264".parse::<PixelFormat>().expect_err("unknown");
        assert!(why.contains("GREY") && why.contains("MJPG"), "{why}");
        assert!("".parse::<PixelFormat>().is_err());
        assert_eq!(fourcc_text([b'A', 0, b'B', 0xff]), "A\\x00B\\xff");
    }

    #[test]
    fn the_choice_prefers_luma_and_honours_a_request() {
        let uvc = [*b"MJPG", *b"YUYV"];
        assert_eq!(choose(&uvc, None), Ok(PixelFormat::Yuyv));
        assert_eq!(
            choose(&uvc, Some(PixelFormat::Mjpeg)),
            Ok(PixelFormat::Mjpeg)
        );
        let why = choose(&uvc, Some(PixelFormat::Grey)).expect_err("not offered");
        assert!(why.contains("MJPG, YUYV"), "{why}");
        let why = choose(&[*b"H264"], None).expect_err("none readable");
        assert!(why.contains("H264"), "{why}");
        assert!(choose(&[], None).expect_err("none").contains("none"));
        assert_eq!(choose(&[*b"MJPG", *b"GREY"], None), Ok(PixelFormat::Grey));
    }

    #[test]
    fn packed_formats_give_their_luma_row_by_row_past_the_stride_padding() {
        // 2×2 pixels, luma 10 20 / 30 40, rows padded to 6 bytes (YUYV: 4
        // bytes of pixels + 2 of padding).
        let yuyv = [10, 128, 20, 129, 0xEE, 0xEE, 30, 130, 40, 131];
        let g = to_grey(&layout(Format::Yuyv, 2, 2, 6), &yuyv).expect("yuyv");
        assert_eq!(g.pixels, vec![10, 20, 30, 40]);
        let uyvy = [128, 10, 129, 20, 0xEE, 0xEE, 130, 30, 131, 40];
        let g = to_grey(&layout(Format::Uyvy, 2, 2, 6), &uyvy).expect("uyvy");
        assert_eq!(g.pixels, vec![10, 20, 30, 40]);
        let grey = [1, 2, 0, 3, 4];
        let g = to_grey(&layout(Format::Grey, 2, 2, 3), &grey).expect("grey");
        assert_eq!(g.pixels, vec![1, 2, 3, 4]);
        let y16 = [0x11, 1, 0x22, 2, 0x33, 3, 0x44, 4];
        let g = to_grey(&layout(Format::Y16, 2, 2, 4), &y16).expect("y16");
        assert_eq!(g.pixels, vec![1, 2, 3, 4]);
        // NV12: the luma plane, then chroma (ignored).
        let nv12 = [5, 6, 7, 8, 128, 128];
        let g = to_grey(&layout(Format::Nv12, 2, 2, 2), &nv12).expect("nv12");
        assert_eq!(g.pixels, vec![5, 6, 7, 8]);
    }

    #[test]
    fn rgb_becomes_bt601_luma() {
        let rgb = [255, 255, 255, 255, 0, 0, 0, 255, 0, 0, 0, 255];
        let g = to_grey(&layout(Format::Rgb24, 4, 1, 12), &rgb).expect("rgb");
        // 0.299, 0.587, 0.114 of 255, rounded.
        assert_eq!(g.pixels, vec![255, 77, 149, 29]);
        let bgr = [0, 0, 255, 255, 0, 0];
        let g = to_grey(&layout(Format::Bgr24, 2, 1, 6), &bgr).expect("bgr");
        assert_eq!(g.pixels, vec![77, 29]);
    }

    #[test]
    fn a_short_buffer_a_narrow_stride_and_an_empty_frame_are_reasons() {
        let why = to_grey(&layout(Format::Yuyv, 4, 4, 8), &[0; 31]).expect_err("short");
        assert_eq!(
            why,
            BufferError::Short {
                format: Format::Yuyv,
                need: 32,
                got: 31
            }
        );
        assert!(why.to_string().contains("YUYV"), "{why}");
        let why = to_grey(&layout(Format::Yuyv, 4, 4, 7), &[0; 64]).expect_err("stride");
        assert!(matches!(why, BufferError::Stride { .. }), "{why}");
        let why = to_grey(&layout(Format::Grey, 0, 4, 0), &[]).expect_err("empty");
        assert!(matches!(why, BufferError::Empty { .. }), "{why}");
        // The last row needs no padding after it.
        assert!(to_grey(&layout(Format::Grey, 2, 2, 4), &[0; 6]).is_ok());
    }

    /// A baseline JPEG of `grey` from the `image` crate's encoder, which
    /// writes the standard tables of the JPEG spec's Annex K.
    fn jpeg_of(grey: &Grey) -> Vec<u8> {
        let mut out = Vec::new();
        let (w, h) = (grey.width as u32, grey.height as u32);
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95)
            .encode(&grey.pixels, w, h, image::ColorType::L8)
            .expect("encode");
        out
    }

    /// The JPEG without its DHT segments, as a UVC camera's MJPEG frame.
    fn without_huffman_tables(jpeg: &[u8]) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec();
        let mut i = 2;
        while i + 4 <= jpeg.len() {
            let marker = jpeg[i + 1];
            let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
            if marker == 0xDA {
                out.extend_from_slice(&jpeg[i..]);
                break;
            }
            if marker != 0xC4 {
                out.extend_from_slice(&jpeg[i..i + 2 + len]);
            }
            i += 2 + len;
        }
        out
    }

    #[test]
    fn mjpeg_frames_decode_with_or_without_their_huffman_tables() {
        let grey = Grey {
            width: 32,
            height: 16,
            pixels: (0..512)
                .map(|i| if (i / 4 + i / 128) % 2 == 0 { 30 } else { 220 })
                .collect(),
        };
        let jpeg = jpeg_of(&grey);
        let bare = without_huffman_tables(&jpeg);
        assert!(bare.len() < jpeg.len(), "the DHT segments were removed");
        assert!(!bare.windows(2).any(|w| w == [0xFF, 0xC4]));
        // The decoder alone cannot read it: the AVI1 mark is what makes it.
        assert!(decode(&bare).is_err());
        assert!(has_huffman_tables(&jpeg) && !has_huffman_tables(&bare));
        for data in [&jpeg, &bare] {
            let g = to_grey(&layout(Format::Mjpeg, 32, 16, 0), data).expect("mjpeg");
            let worst = g
                .pixels
                .iter()
                .zip(&grey.pixels)
                .map(|(a, b)| a.abs_diff(*b))
                .max();
            assert!(worst.is_some_and(|d| d <= 24), "worst {worst:?}");
        }
        let why = to_grey(&layout(Format::Mjpeg, 64, 16, 0), &jpeg).expect_err("size");
        assert!(why.to_string().contains("32×16"), "{why}");
        let why = to_grey(&layout(Format::Mjpeg, 32, 16, 0), &jpeg[..40]).expect_err("cut");
        assert!(matches!(why, BufferError::Decode { .. }), "{why}");
    }
}
