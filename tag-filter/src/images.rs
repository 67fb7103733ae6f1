//! Grey images for the detector, from PNG, JPEG and PGM/PPM files.
//!
//! Grey conversion matters to the corners (by tenths of a pixel): a colour
//! JPEG's grey image here is its luma channel `Y` straight from the
//! decoder, as the AprilTag C library's own JPEG reader takes it, not `Y`
//! recomputed from decoded RGB. Other colour images are converted with the
//! `image` crate's luma weights (ITU-R BT.709).

use std::io::Cursor;
use std::path::Path;

use crate::apriltag::{GreyView, MAX_SIDE};

/// An owned 8-bit grey image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grey {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major pixels.
    pub pixels: Vec<u8>,
}

impl Grey {
    /// A borrowed view for the detector.
    #[must_use]
    pub fn view(&self) -> GreyView<'_> {
        GreyView {
            width: self.width,
            height: self.height,
            pixels: &self.pixels,
        }
    }

    /// Write as PNG (lossless).
    ///
    /// # Errors
    /// I/O or encoding failure.
    pub fn save_png(&self, path: &Path) -> Result<(), ImageError> {
        let (w, h) = (self.width as u32, self.height as u32);
        image::save_buffer(path, &self.pixels, w, h, image::ColorType::L8).map_err(|e| ImageError {
            file: path.display().to_string(),
            reason: e.to_string(),
        })
    }
}

/// An image that could not be read, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {reason}")]
pub struct ImageError {
    /// The file.
    pub file: String,
    /// What went wrong.
    pub reason: String,
}

/// Read an image file as grey.
///
/// # Errors
/// Unreadable, unknown or corrupt file, or an image larger than
/// [`MAX_SIDE`] a side.
pub fn load(path: &Path) -> Result<Grey, ImageError> {
    let bytes = std::fs::read(path).map_err(|e| ImageError {
        file: path.display().to_string(),
        reason: e.to_string(),
    })?;
    decode(&bytes).map_err(|reason| ImageError {
        file: path.display().to_string(),
        reason,
    })
}

/// Decode an image held in memory (format from its content).
///
/// # Errors
/// Unknown or corrupt data (the reason as text).
pub fn decode(bytes: &[u8]) -> Result<Grey, String> {
    // The decoders return errors on corrupt data; a panic inside one would
    // still be input we did not create, so it becomes an error too.
    std::panic::catch_unwind(|| decode_inner(bytes))
        .unwrap_or_else(|_| Err("the decoder failed on this data".into()))
}

fn decode_inner(bytes: &[u8]) -> Result<Grey, String> {
    let format = image::guess_format(bytes).map_err(|e| format!("unknown image format: {e}"))?;
    let grey = if format == image::ImageFormat::Jpeg {
        decode_jpeg_luma(bytes)?
    } else {
        let mut reader = image::io::Reader::with_format(Cursor::new(bytes), format);
        let mut limits = image::io::Limits::default();
        limits.max_image_width = Some(MAX_SIDE as u32);
        limits.max_image_height = Some(MAX_SIDE as u32);
        reader.limits(limits);
        let img = reader.decode().map_err(|e| e.to_string())?.into_luma8();
        Grey {
            width: img.width() as usize,
            height: img.height() as usize,
            pixels: img.into_raw(),
        }
    };
    if grey.width == 0 || grey.height == 0 || grey.width > MAX_SIDE || grey.height > MAX_SIDE {
        return Err(format!(
            "{}×{} pixels (sides must be 1..={MAX_SIDE})",
            grey.width, grey.height
        ));
    }
    if grey.pixels.len() != grey.width * grey.height {
        return Err("decoded size does not match the header".into());
    }
    Ok(grey)
}

/// A JPEG's luma: `Y` of a YCbCr JPEG without colour conversion; the grey
/// of an RGB-coded one (Adobe transform 0) or a CMYK one.
fn decode_jpeg_luma(bytes: &[u8]) -> Result<Grey, String> {
    let mut probe = jpeg_decoder::Decoder::new(Cursor::new(bytes));
    probe.read_info().map_err(|e| e.to_string())?;
    let info = probe.info().ok_or("no JPEG header")?;
    let (w, h) = (usize::from(info.width), usize::from(info.height));
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(format!("{w}×{h} pixels (sides must be 1..={MAX_SIDE})"));
    }
    let three = info.pixel_format == jpeg_decoder::PixelFormat::RGB24;
    let rgb_coded = adobe_transform(bytes) == Some(0);
    if info.pixel_format == jpeg_decoder::PixelFormat::L8 || (three && !rgb_coded) {
        let mut d = jpeg_decoder::Decoder::new(Cursor::new(bytes));
        if three {
            d.set_color_transform(jpeg_decoder::ColorTransform::None);
        }
        let data = d.decode().map_err(|e| e.to_string())?;
        // Without a colour transform the decoder writes each row as its
        // components one after the other (Y row, Cb row, Cr row).
        let pixels: Vec<u8> = if three {
            data.chunks_exact(3 * w)
                .flat_map(|row| &row[..w])
                .copied()
                .collect()
        } else {
            data
        };
        return Ok(Grey {
            width: w,
            height: h,
            pixels,
        });
    }
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
        .map_err(|e| e.to_string())?
        .into_luma8();
    Ok(Grey {
        width: img.width() as usize,
        height: img.height() as usize,
        pixels: img.into_raw(),
    })
}

/// The colour transform byte of a JPEG's Adobe APP14 segment, if any.
fn adobe_transform(bytes: &[u8]) -> Option<u8> {
    let mut i = 2;
    while i + 4 <= bytes.len() && bytes[i] == 0xFF {
        let marker = bytes[i + 1];
        let len = usize::from(u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]));
        if marker == 0xDA || len < 2 {
            return None; // start of scan: no more headers
        }
        let body = bytes.get(i + 4..i + 2 + len)?;
        if marker == 0xEE && body.len() >= 12 && body.starts_with(b"Adobe") {
            return Some(body[11]);
        }
        i += 2 + len;
    }
    None
}

/// The image files of a path: the file itself, or a directory's PNG, JPEG
/// and PNM files in name order (a sequence).
///
/// # Errors
/// Unreadable directory.
pub fn files_of(path: &Path) -> Result<Vec<std::path::PathBuf>, ImageError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let err = |e: std::io::Error| ImageError {
        file: path.display().to_string(),
        reason: e.to_string(),
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(path).map_err(err)? {
        let p = entry.map_err(err)?.path();
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if matches!(
            ext.as_deref(),
            Some("png" | "jpg" | "jpeg" | "pgm" | "ppm" | "pnm")
        ) {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corrupt_and_unknown_data_are_errors_not_panics() {
        assert!(decode(b"").is_err());
        assert!(decode(b"hello, not an image").is_err());
        // A PNG signature with garbage after it.
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        png.extend_from_slice(&[0xAB; 64]);
        assert!(decode(&png).is_err());
        // A JPEG start with a truncated header.
        assert!(decode(&[0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, b'J']).is_err());
        // A PGM claiming more pixels than it has.
        assert!(decode(b"P5\n640 480\n255\n\x00\x01\x02").is_err());
    }

    #[test]
    fn a_pgm_and_a_png_round_trip() {
        let pgm = b"P5\n3 2\n255\n\x00\x10\x20\x30\x40\xff";
        let g = decode(pgm).expect("pgm");
        assert_eq!((g.width, g.height), (3, 2));
        assert_eq!(g.pixels, vec![0, 16, 32, 48, 64, 255]);
        let dir = tempfile::tempdir().expect("dir");
        let p = dir.path().join("a.png");
        g.save_png(&p).expect("save");
        assert_eq!(load(&p).expect("load"), g);
        assert_eq!(files_of(dir.path()).expect("list"), vec![p]);
    }
}
