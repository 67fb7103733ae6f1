//! A safe wrapper of the AprilTag C library (3.4.5, vendored by
//! `apriltag-sys` and built statically, see `.cargo/config.toml`).
//!
//! All of this crate's `unsafe` lives here. The invariants:
//! - a [`Detector`] owns its `apriltag_detector_t` and its families (created
//!   in [`Detector::new`], destroyed in `Drop`, the detector first since it
//!   refers to the families);
//! - [`Detector::detect`] copies the caller's grey image into a C image it
//!   owns for the call, copies every detection out into Rust values and
//!   frees the C detections and the image before returning;
//! - the C detector is used by one thread at a time (`detect` takes
//!   `&mut self`), so moving it between threads is sound (`Send`); it is not
//!   `Sync`. The library's own worker threads (`nthreads`) are joined inside
//!   each detect call.
//!
//! Corners come out in the library's order (counter-clockwise around the
//! tag as seen in the image, starting at the tag's (−1, +1) corner) and in
//! the library's pixel convention: the centre of pixel `(i, j)` is at
//! `(i + 0.5, j + 0.5)`. [`Detection::corners_cv`] converts to the
//! convention of OpenCV and ROS camera models (centre at `(i, j)`).
#![allow(unsafe_code)]

use std::fmt;
use std::str::FromStr;

use apriltag_sys as sys;

/// Errors of the detector.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DetectError {
    /// A family name the library does not have.
    #[error("unknown tag family `{0}` (known: {known})", known = Family::NAMES.join(", "))]
    UnknownFamily(String),
    /// An image whose size does not match its buffer, or is empty or huge.
    #[error("bad image: {0}")]
    BadImage(String),
    /// A detector setting out of range.
    #[error("bad detector setting: {0}")]
    BadSetting(String),
    /// The C library returned no object (allocation failure).
    #[error("the AprilTag library failed to allocate {0}")]
    Allocation(&'static str),
}

/// Tag families of the C library.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Family {
    /// tag36h11, the default: 587 codes, minimum Hamming distance 11.
    #[default]
    Tag36h11,
    /// tag25h9.
    Tag25h9,
    /// tag16h5.
    Tag16h5,
    /// tagStandard41h12.
    TagStandard41h12,
    /// tagStandard52h13.
    TagStandard52h13,
    /// tagCircle21h7.
    TagCircle21h7,
    /// tagCircle49h12.
    TagCircle49h12,
    /// tagCustom48h12.
    TagCustom48h12,
}

impl Family {
    /// Names as the C library spells them, in [`Family`] order.
    pub const NAMES: [&'static str; 8] = [
        "tag36h11",
        "tag25h9",
        "tag16h5",
        "tagStandard41h12",
        "tagStandard52h13",
        "tagCircle21h7",
        "tagCircle49h12",
        "tagCustom48h12",
    ];
    const ALL: [Family; 8] = [
        Family::Tag36h11,
        Family::Tag25h9,
        Family::Tag16h5,
        Family::TagStandard41h12,
        Family::TagStandard52h13,
        Family::TagCircle21h7,
        Family::TagCircle49h12,
        Family::TagCustom48h12,
    ];

    /// The library's name of the family.
    #[must_use]
    pub fn name(self) -> &'static str {
        let i = Self::ALL.iter().position(|f| *f == self).unwrap_or(0);
        Self::NAMES[i]
    }

    /// The family's layout in bit cells: `(width_at_border, total_width)`,
    /// the edge of the square whose outer corners the detector reports (the
    /// "black square" a tag's `size` measures; for the reversed-border
    /// families, tagStandard and tagCircle and tagCustom48h12, it is the
    /// square between the white and the black border rings) and the edge of
    /// the whole print. The values of the C library's family files
    /// (`tf->width_at_border`, `tf->total_width` in `tag36h11.c` and the
    /// others, apriltag 3.4.5 as vendored by `apriltag-sys` 0.4.0; checked
    /// against the library's own families in a test).
    #[must_use]
    pub fn layout(self) -> (u32, u32) {
        match self {
            Family::Tag36h11 => (8, 10),
            Family::Tag25h9 => (7, 9),
            Family::Tag16h5 => (6, 8),
            Family::TagStandard41h12 | Family::TagCircle21h7 => (5, 9),
            Family::TagStandard52h13 | Family::TagCustom48h12 => (6, 10),
            Family::TagCircle49h12 => (5, 11),
        }
    }

    /// The whole print's edge over the black square's (`total_width /
    /// width_at_border`, [`Family::layout`]): 10/8 for tag36h11, 9/5 for
    /// tagStandard41h12. A tag of `size` m is `size · print_per_square()`
    /// m across on paper, white border and any outer data ring included.
    #[must_use]
    pub fn print_per_square(self) -> f64 {
        let (border, total) = self.layout();
        f64::from(total) / f64::from(border)
    }

    fn create(self) -> *mut sys::apriltag_family_t {
        // SAFETY: the constructors take no input and return a new family
        // (or null on allocation failure, checked by the caller).
        unsafe {
            match self {
                Family::Tag36h11 => sys::tag36h11_create(),
                Family::Tag25h9 => sys::tag25h9_create(),
                Family::Tag16h5 => sys::tag16h5_create(),
                Family::TagStandard41h12 => sys::tagStandard41h12_create(),
                Family::TagStandard52h13 => sys::tagStandard52h13_create(),
                Family::TagCircle21h7 => sys::tagCircle21h7_create(),
                Family::TagCircle49h12 => sys::tagCircle49h12_create(),
                Family::TagCustom48h12 => sys::tagCustom48h12_create(),
            }
        }
    }

    /// # Safety
    /// `family` came from `self.create()` and is destroyed once.
    unsafe fn destroy(self, family: *mut sys::apriltag_family_t) {
        // SAFETY: per the contract above.
        unsafe {
            match self {
                Family::Tag36h11 => sys::tag36h11_destroy(family),
                Family::Tag25h9 => sys::tag25h9_destroy(family),
                Family::Tag16h5 => sys::tag16h5_destroy(family),
                Family::TagStandard41h12 => sys::tagStandard41h12_destroy(family),
                Family::TagStandard52h13 => sys::tagStandard52h13_destroy(family),
                Family::TagCircle21h7 => sys::tagCircle21h7_destroy(family),
                Family::TagCircle49h12 => sys::tagCircle49h12_destroy(family),
                Family::TagCustom48h12 => sys::tagCustom48h12_destroy(family),
            }
        }
    }

    /// The printable bitmap of tag `id`: a square grey image, one pixel per
    /// bit cell, black and white, including the white outer border (the
    /// library's `apriltag_to_image`), and where in it the detector's corners
    /// lie: `(first, last)` cell indices of the black border square, so the
    /// corners are at the outer edges of cells `first` and `last`.
    ///
    /// # Errors
    /// [`DetectError::BadSetting`] for an id the family does not have.
    pub fn bitmap(self, id: u32) -> Result<TagBitmap, DetectError> {
        let family = self.create();
        if family.is_null() {
            return Err(DetectError::Allocation("a tag family"));
        }
        // SAFETY: `family` is a live family; `ncodes` bounds the index
        // passed to `apriltag_to_image`; the image it returns is copied and
        // destroyed, and the family destroyed once.
        unsafe {
            let f = &*family;
            let result = if id >= f.ncodes {
                Err(DetectError::BadSetting(format!(
                    "{} has ids 0..{}, not {id}",
                    self.name(),
                    f.ncodes
                )))
            } else {
                let im = sys::apriltag_to_image(family, id);
                if im.is_null() {
                    Err(DetectError::Allocation("a tag image"))
                } else {
                    let img = &*im;
                    let (w, h, stride) = (img.width, img.height, img.stride);
                    let mut cells = Vec::with_capacity((w * h) as usize);
                    for y in 0..h {
                        let row = std::slice::from_raw_parts(
                            img.buf.add((y * stride) as usize),
                            w as usize,
                        );
                        cells.extend_from_slice(row);
                    }
                    sys::image_u8_destroy(im);
                    // The black border square spans width_at_border cells,
                    // centred in total_width.
                    let inset = (f.total_width - f.width_at_border) / 2;
                    Ok(TagBitmap {
                        size: w as usize,
                        cells,
                        border: (inset as usize, (inset + f.width_at_border - 1) as usize),
                    })
                }
            };
            self.destroy(family);
            result
        }
    }
}

/// A tag's bitmap (see [`Family::bitmap`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TagBitmap {
    /// Cells per side.
    pub size: usize,
    /// Row-major cell values, 0 (black) or 255 (white).
    pub cells: Vec<u8>,
    /// First and last cell index of the black border square: the tag's
    /// detected corners are the outer corners of this square.
    pub border: (usize, usize),
}

impl TagBitmap {
    /// The tag's edge (the black square the detector's corners bound)
    /// measured in cells.
    #[must_use]
    pub fn edge_cells(&self) -> usize {
        self.border.1 + 1 - self.border.0
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Family {
    type Err = DetectError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::NAMES
            .iter()
            .position(|n| n.eq_ignore_ascii_case(s))
            .map(|i| Self::ALL[i])
            .ok_or_else(|| DetectError::UnknownFamily(s.to_owned()))
    }
}

/// Detector settings (the C library's fields of the same names).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// Decimation of the image for quad detection (1 = full resolution).
    pub quad_decimate: f32,
    /// Gaussian blur σ applied before quad detection, pixels (0 = none).
    pub quad_sigma: f32,
    /// Worker threads of the library.
    pub threads: u16,
    /// Snap the quad's edges to strong gradients.
    pub refine_edges: bool,
    /// Sharpening of the decoded image.
    pub decode_sharpening: f64,
    /// Largest number of corrected bits accepted (≤ 3: more needs tables of
    /// gigabytes for large families).
    pub max_hamming: u8,
}

impl Default for DetectorConfig {
    /// The library's defaults, but one thread (a camera process owns a core).
    fn default() -> Self {
        Self {
            quad_decimate: 2.0,
            quad_sigma: 0.0,
            threads: 1,
            refine_edges: true,
            decode_sharpening: 0.25,
            max_hamming: 2,
        }
    }
}

/// One detected tag (values copied out of the C library).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// The family.
    pub family: Family,
    /// Tag id within its family.
    pub id: u32,
    /// Bits corrected.
    pub hamming: u8,
    /// Mean difference between the decoded bits' intensity and the
    /// threshold; low values are doubtful.
    pub decision_margin: f32,
    /// Centre, library pixel convention.
    pub center: [f64; 2],
    /// Corners, library order and pixel convention (module docs).
    pub corners: [[f64; 2]; 4],
}

impl Detection {
    /// The corners in the OpenCV/ROS pixel convention (pixel centres at
    /// integers): the library's minus half a pixel.
    #[must_use]
    pub fn corners_cv(&self) -> [[f64; 2]; 4] {
        self.corners.map(|[u, v]| [u - 0.5, v - 0.5])
    }
}

/// A borrowed 8-bit grey image, row-major.
#[derive(Debug, Clone, Copy)]
pub struct GreyView<'a> {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// `width * height` bytes.
    pub pixels: &'a [u8],
}

/// Largest image side accepted, pixels (the C library indexes with `int`).
pub const MAX_SIDE: usize = 16_384;

/// An AprilTag detector for a set of families.
pub struct Detector {
    raw: *mut sys::apriltag_detector_t,
    families: Vec<(Family, *mut sys::apriltag_family_t)>,
    config: DetectorConfig,
}

// SAFETY: see the module documentation: the detector and its families are
// owned exclusively, used through `&mut self` only, and hold no
// thread-local state between calls.
unsafe impl Send for Detector {}

impl fmt::Debug for Detector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Detector")
            .field(
                "families",
                &self.families.iter().map(|(f, _)| *f).collect::<Vec<_>>(),
            )
            .field("config", &self.config)
            .finish()
    }
}

impl Detector {
    /// A detector for `families` (at least one, no repeats).
    ///
    /// # Errors
    /// Settings out of range, no or repeated families, allocation failure.
    pub fn new(families: &[Family], config: DetectorConfig) -> Result<Self, DetectError> {
        if families.is_empty() {
            return Err(DetectError::BadSetting("no tag family".into()));
        }
        for (i, f) in families.iter().enumerate() {
            if families[..i].contains(f) {
                return Err(DetectError::BadSetting(format!("family {f} given twice")));
            }
        }
        if !(config.quad_decimate.is_finite() && config.quad_decimate >= 1.0) {
            return Err(DetectError::BadSetting(format!(
                "quad_decimate {} (must be ≥ 1)",
                config.quad_decimate
            )));
        }
        if !(config.quad_sigma.is_finite() && config.quad_sigma >= 0.0) {
            return Err(DetectError::BadSetting(format!(
                "quad_sigma {} (must be ≥ 0)",
                config.quad_sigma
            )));
        }
        if !(config.decode_sharpening.is_finite() && config.decode_sharpening >= 0.0) {
            return Err(DetectError::BadSetting(format!(
                "decode_sharpening {} (must be ≥ 0)",
                config.decode_sharpening
            )));
        }
        if config.max_hamming > 3 {
            return Err(DetectError::BadSetting(format!(
                "max_hamming {} (at most 3)",
                config.max_hamming
            )));
        }
        if config.threads == 0 {
            return Err(DetectError::BadSetting("threads must be ≥ 1".into()));
        }
        // SAFETY: a fresh detector; null checked.
        let raw = unsafe { sys::apriltag_detector_create() };
        if raw.is_null() {
            return Err(DetectError::Allocation("a detector"));
        }
        let mut detector = Self {
            raw,
            families: Vec::with_capacity(families.len()),
            config,
        };
        // SAFETY: `raw` is live and exclusively ours.
        unsafe {
            let d = &mut *raw;
            d.quad_decimate = config.quad_decimate;
            d.quad_sigma = config.quad_sigma;
            d.nthreads = i32::from(config.threads);
            d.refine_edges = config.refine_edges;
            d.decode_sharpening = config.decode_sharpening;
        }
        for &f in families {
            let family = f.create();
            if family.is_null() {
                return Err(DetectError::Allocation("a tag family"));
            }
            // Owned from here: freed in Drop even if adding fails below.
            detector.families.push((f, family));
            // SAFETY: both live; the detector keeps a pointer to the family,
            // which outlives it (Drop destroys the detector first).
            unsafe {
                sys::apriltag_detector_add_family_bits(raw, family, i32::from(config.max_hamming));
            }
        }
        Ok(detector)
    }

    /// The settings.
    #[must_use]
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// Detect tags in a grey image.
    ///
    /// # Errors
    /// [`DetectError::BadImage`] when the buffer does not match the size,
    /// or the image is empty or larger than [`MAX_SIDE`].
    pub fn detect(&mut self, image: GreyView<'_>) -> Result<Vec<Detection>, DetectError> {
        let GreyView {
            width,
            height,
            pixels,
        } = image;
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(DetectError::BadImage(format!(
                "{width}×{height} (sides must be 1..={MAX_SIDE})"
            )));
        }
        if pixels.len() != width * height {
            return Err(DetectError::BadImage(format!(
                "{} bytes for {width}×{height}",
                pixels.len()
            )));
        }
        // Sides ≤ MAX_SIDE fit in i32 and u32.
        let (w, h) = (width as u32, height as u32);
        // SAFETY: `image_u8_create` allocates `stride ≥ width` bytes per row
        // (null checked); rows are copied within those bounds; the image is
        // destroyed before return. The detections array is read within its
        // `size`, each element a live `apriltag_detection_t*`, copied out,
        // then destroyed with the array.
        unsafe {
            let im = sys::image_u8_create(w, h);
            if im.is_null() {
                return Err(DetectError::Allocation("an image"));
            }
            let img = &mut *im;
            let stride = img.stride as usize;
            for (y, row) in pixels.chunks_exact(width).enumerate() {
                std::ptr::copy_nonoverlapping(row.as_ptr(), img.buf.add(y * stride), width);
            }
            let found = sys::apriltag_detector_detect(self.raw, im);
            sys::image_u8_destroy(im);
            if found.is_null() {
                return Err(DetectError::Allocation("the detections"));
            }
            let array = &*found;
            let n = usize::try_from(array.size).unwrap_or(0);
            let items: &[*mut sys::apriltag_detection_t] = if n == 0 || array.data.is_null() {
                &[]
            } else {
                std::slice::from_raw_parts(array.data.cast(), n)
            };
            let mut out = Vec::with_capacity(n);
            for &item in items {
                let Some(d) = item.as_ref() else { continue };
                let family = self
                    .families
                    .iter()
                    .find(|(_, f)| *f == d.family)
                    .map_or(self.families[0].0, |(f, _)| *f);
                out.push(Detection {
                    family,
                    id: u32::try_from(d.id).unwrap_or(u32::MAX),
                    hamming: u8::try_from(d.hamming).unwrap_or(u8::MAX),
                    decision_margin: d.decision_margin,
                    center: d.c,
                    corners: d.p,
                });
            }
            sys::apriltag_detections_destroy(found);
            Ok(out)
        }
    }
}

impl Drop for Detector {
    fn drop(&mut self) {
        // SAFETY: the detector first (it points at the families), then each
        // family once, each with its own family's destructor.
        unsafe {
            sys::apriltag_detector_destroy(self.raw);
            for (f, family) in self.families.drain(..) {
                f.destroy(family);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_parse_by_name_and_unknown_ones_are_refused() {
        for name in Family::NAMES {
            let f: Family = name.parse().expect("known family");
            assert_eq!(f.name(), name);
        }
        let e = "tag99h1".parse::<Family>().expect_err("unknown");
        assert!(e.to_string().contains("tag99h1") && e.to_string().contains("tag36h11"));
    }

    #[test]
    fn bad_settings_and_images_are_errors() {
        assert!(Detector::new(&[], DetectorConfig::default()).is_err());
        assert!(Detector::new(
            &[Family::Tag36h11, Family::Tag36h11],
            DetectorConfig::default()
        )
        .is_err());
        let bad = DetectorConfig {
            quad_decimate: f32::NAN,
            ..DetectorConfig::default()
        };
        assert!(Detector::new(&[Family::Tag36h11], bad).is_err());
        let mut d =
            Detector::new(&[Family::Tag36h11], DetectorConfig::default()).expect("detector");
        let px = [0u8; 10];
        for (w, h) in [(0, 10), (3, 3), (MAX_SIDE + 1, 1)] {
            let r = d.detect(GreyView {
                width: w,
                height: h,
                pixels: &px,
            });
            assert!(matches!(r, Err(DetectError::BadImage(_))), "{w}×{h}: {r:?}");
        }
        let blank = vec![128u8; 64 * 48];
        let none = d
            .detect(GreyView {
                width: 64,
                height: 48,
                pixels: &blank,
            })
            .expect("blank image");
        assert!(none.is_empty());
    }

    #[test]
    fn each_familys_layout_is_the_c_librarys() {
        for family in Family::ALL {
            let f = family.create();
            assert!(!f.is_null(), "{family}");
            // SAFETY: a live family, read and then destroyed once.
            let (border, total) = unsafe {
                let layout = ((*f).width_at_border, (*f).total_width);
                family.destroy(f);
                layout
            };
            let as_u32 = |v| u32::try_from(v).expect("a positive width");
            let (border, total) = (as_u32(border), as_u32(total));
            assert_eq!(family.layout(), (border, total), "{family}");
            let bitmap = family.bitmap(0).expect("bitmap");
            assert_eq!(bitmap.size, total as usize, "{family}");
            assert_eq!(bitmap.edge_cells(), border as usize, "{family}");
        }
        assert!((Family::Tag36h11.print_per_square() - 1.25).abs() < 1e-12);
        assert!((Family::TagStandard41h12.print_per_square() - 1.8).abs() < 1e-12);
    }

    #[test]
    fn whether_a_camera_sees_a_tag_near_the_edge_depends_on_its_familys_print() {
        use crate::camera::{sees_tag, sees_tag_of, Intrinsics};
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let k = Intrinsics::ideal(640, 480, 70.0);
        let down = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.5),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        // A 33.6 mm black square at 1.5 m is about 10 px; its centre 7.5 px
        // inside the 2-pixel margin at the right edge: tag36h11's print
        // (10/8, 6.4 px each side) is inside it, tagStandard41h12's (9/5,
        // 9.2 px) crosses it.
        let size = 0.0336;
        let u = f64::from(k.width) - 1.0 - crate::camera::VIEW_MARGIN_PX - 7.5;
        let x = (u - k.cx) * 1.5 / k.fx;
        let tag = Isometry3::translation(x, 0.0, 0.0);
        assert!(sees_tag(&k, &down, &tag, size));
        assert!(sees_tag_of(Family::Tag36h11, &k, &down, &tag, size));
        assert!(!sees_tag_of(
            Family::TagStandard41h12,
            &k,
            &down,
            &tag,
            size
        ));
        // Moved 4 px in, the larger print fits too.
        let inside = Isometry3::translation(x - 4.0 * 1.5 / k.fx, 0.0, 0.0);
        assert!(sees_tag_of(
            Family::TagStandard41h12,
            &k,
            &down,
            &inside,
            size
        ));
    }

    #[test]
    fn a_bitmap_has_its_black_border_where_the_family_says() {
        let b = Family::Tag36h11.bitmap(0).expect("bitmap");
        assert_eq!(b.size, 10);
        assert_eq!(b.border, (1, 8));
        assert_eq!(b.edge_cells(), 8);
        // Outer ring white, next ring black.
        assert!((0..b.size).all(|i| b.cells[i] == 255 && b.cells[b.size + 1 + i.min(7)] == 0));
        assert!(Family::Tag36h11.bitmap(587).is_err());
        assert!(Family::Tag16h5.bitmap(29).is_ok());
    }
}
