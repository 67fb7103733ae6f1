//! Tracking: detect tags only where they are expected. A component whose
//! pose is known (tag-filter's own estimate, or world-state's for a part a
//! hand carries) has its tags projected into the frame; the detector runs
//! on those regions, grown by a margin for motion, instead of the whole
//! frame, and on the whole frame every few frames and whenever a component
//! has no pose yet, so a part that moved farther than the margin, or
//! entered the view, is found again. Detection costs about in proportion to
//! the pixels it reads (`docs/perception.md`): parts cover a few per cent of
//! a frame above a table.
//!
//! Pure geometry and bookkeeping here; the detector is the caller's.

use nalgebra::Isometry3;

use crate::apriltag::{DetectError, Detection, Detector, GreyView};
use crate::bundle::TagModel;
use crate::camera::Intrinsics;
use crate::pose::{tag_corners, PRINT_PER_SQUARE};

/// The detector's thresholding works on 4×4 pixel tiles from the image's
/// corner: regions start on that grid so a tag is thresholded as it would
/// be in the whole frame.
pub const TILE: usize = 4;

/// Pixels added around a tag's projected box, beyond the motion margin (the
/// detector needs the white border and some table around the black square).
pub const BORDER_PX: f64 = 6.0;

/// A rectangle of pixels, `x0 ≤ x < x1`, `y0 ≤ y < y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// One past the last column.
    pub x1: usize,
    /// One past the last row.
    pub y1: usize,
}

impl Region {
    /// Pixels in it.
    #[must_use]
    pub fn area(&self) -> usize {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }

    fn overlaps(&self, o: &Self) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }

    fn union(&self, o: &Self) -> Self {
        Self {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
}

/// The region of a `width × height` frame where the tags of a component at
/// `pose` (table frame) appear to a camera at `camera_in_table`, each tag
/// grown by `margin` metres in its plane (how far the part may have moved
/// since `pose`) and by [`BORDER_PX`]; one region per tag, `None` for a tag
/// behind the camera or wholly outside the frame. A tag's quad is its
/// black square with the white border of one cell (tag36h11: 8 of 10
/// cells).
#[must_use]
pub fn tag_regions(
    camera: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    pose: &Isometry3<f64>,
    tags: &[TagModel],
    margin: f64,
) -> Vec<Region> {
    let to_camera = camera_in_table.inverse() * pose;
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let mut out = Vec::with_capacity(tags.len());
    for tag in tags {
        let edge = tag.size * PRINT_PER_SQUARE + 2.0 * margin.max(0.0);
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut behind = false;
        for corner in tag_corners(edge) {
            let p = to_camera * tag.offset * corner;
            let Some(uv) = camera.project(&p) else {
                behind = true;
                break;
            };
            lo = [lo[0].min(uv.x), lo[1].min(uv.y)];
            hi = [hi[0].max(uv.x), hi[1].max(uv.y)];
        }
        if behind
            || !(lo[0].is_finite() && lo[1].is_finite() && hi[0].is_finite() && hi[1].is_finite())
        {
            continue;
        }
        let x0 = (lo[0] - BORDER_PX).floor().clamp(0.0, w);
        let y0 = (lo[1] - BORDER_PX).floor().clamp(0.0, h);
        let x1 = (hi[0] + BORDER_PX).ceil().clamp(0.0, w);
        let y1 = (hi[1] + BORDER_PX).ceil().clamp(0.0, h);
        if x1 > x0 && y1 > y0 {
            // Bounded by the frame's sides above, so the casts are exact.
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            out.push(Region {
                x0: x0 as usize,
                y0: y0 as usize,
                x1: x1 as usize,
                y1: y1 as usize,
            });
        }
    }
    out
}

/// The regions snapped outward to the [`TILE`] grid (within a `width ×
/// height` frame) and merged until none overlaps another: a tag then lies
/// in at most one of them, and is not found twice.
#[must_use]
pub fn merge(regions: &[Region], width: usize, height: usize) -> Vec<Region> {
    let snap = |r: &Region| Region {
        x0: r.x0 / TILE * TILE,
        y0: r.y0 / TILE * TILE,
        x1: r.x1.div_ceil(TILE).saturating_mul(TILE).min(width),
        y1: r.y1.div_ceil(TILE).saturating_mul(TILE).min(height),
    };
    let mut out: Vec<Region> = regions
        .iter()
        .map(snap)
        .filter(|r| r.x1 > r.x0 && r.y1 > r.y0)
        .collect();
    // Merge pairs until no pair overlaps (at most n − 1 merges).
    'again: loop {
        for i in 0..out.len() {
            for j in i + 1..out.len() {
                if out[i].overlaps(&out[j]) {
                    let u = out[i].union(&out[j]);
                    out.swap_remove(j);
                    out[i] = u;
                    continue 'again;
                }
            }
        }
        break;
    }
    // A fixed order: detections come out in it.
    out.sort_by_key(|r| (r.y0, r.x0));
    out
}

/// Detect in each region of `image` and return the detections in the
/// frame's pixel coordinates (corners and centre shifted by the region's
/// origin). Regions must lie inside the image ([`merge`] gives such).
///
/// # Errors
/// The detector's, for a region it cannot take.
pub fn detect_in(
    detector: &mut Detector,
    image: GreyView<'_>,
    regions: &[Region],
) -> Result<Vec<Detection>, DetectError> {
    let mut out = Vec::new();
    let mut crop = Vec::new();
    for r in regions {
        if r.x1 > image.width || r.y1 > image.height || r.x0 >= r.x1 || r.y0 >= r.y1 {
            return Err(DetectError::BadImage(format!(
                "region {r:?} outside the {}×{} frame",
                image.width, image.height
            )));
        }
        let (w, h) = (r.x1 - r.x0, r.y1 - r.y0);
        crop.clear();
        for y in r.y0..r.y1 {
            let start = y * image.width + r.x0;
            let Some(row) = image.pixels.get(start..start + w) else {
                return Err(DetectError::BadImage(format!(
                    "{} bytes for {}×{}",
                    image.pixels.len(),
                    image.width,
                    image.height
                )));
            };
            crop.extend_from_slice(row);
        }
        let found = detector.detect(GreyView {
            width: w,
            height: h,
            pixels: &crop,
        })?;
        #[allow(clippy::cast_precision_loss)]
        let (dx, dy) = (r.x0 as f64, r.y0 as f64);
        out.extend(found.into_iter().map(|mut d| {
            d.center = [d.center[0] + dx, d.center[1] + dy];
            for c in &mut d.corners {
                *c = [c[0] + dx, c[1] + dy];
            }
            d
        }));
    }
    Ok(out)
}

/// When to look at the whole frame: per camera, every `full_every`-th frame
/// (1: always), and whenever asked to (a component with tags has no pose
/// to look for it by).
#[derive(Debug, Clone)]
pub struct Schedule {
    full_every: u32,
    since_full: std::collections::HashMap<String, u32>,
}

impl Schedule {
    /// A schedule with a whole frame every `full_every` frames (0 is taken
    /// as 1).
    #[must_use]
    pub fn new(full_every: u32) -> Self {
        Self {
            full_every: full_every.max(1),
            since_full: std::collections::HashMap::new(),
        }
    }

    /// Whether this frame of `camera` is looked at whole; `needed` forces
    /// it. Counts the frame.
    pub fn whole(&mut self, camera: &str, needed: bool) -> bool {
        let since = self.since_full.entry(camera.to_owned()).or_insert(u32::MAX);
        let whole = needed || *since >= self.full_every - 1;
        *since = if whole { 0 } else { since.saturating_add(1) };
        whole
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::apriltag::{DetectorConfig, Family};
    use crate::render::{RenderOptions, Renderer, TableScene};
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn down_camera() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.5),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        )
    }

    fn part(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, 0.021),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    }

    fn models() -> Vec<TagModel> {
        [-0.125, 0.125]
            .iter()
            .enumerate()
            .map(|(i, &x)| TagModel {
                id: 10 + i as u32,
                size: 0.0336,
                offset: Isometry3::translation(x, 0.0, 0.021),
            })
            .collect()
    }

    #[test]
    fn regions_snap_to_the_tile_grid_and_merge_until_apart() {
        let r = |x0, y0, x1, y1| Region { x0, y0, x1, y1 };
        let merged = merge(&[r(5, 5, 10, 10), r(9, 9, 20, 13), r(50, 1, 61, 7)], 60, 40);
        assert_eq!(merged, vec![r(48, 0, 60, 8), r(4, 4, 20, 16)]);
        for a in &merged {
            assert_eq!((a.x0 % TILE, a.y0 % TILE), (0, 0));
            for b in &merged {
                assert!(a == b || !a.overlaps(b));
            }
        }
        // Chains merge through their middle.
        let chain = merge(&[r(0, 0, 8, 8), r(16, 0, 24, 8), r(6, 0, 18, 4)], 100, 100);
        assert_eq!(chain, vec![r(0, 0, 24, 8)]);
    }

    #[test]
    fn tags_are_found_in_their_regions_where_the_whole_frame_finds_them() {
        // The simulated cell's camera and detector setting.
        let camera = Intrinsics::ideal(1280, 720, 70.0);
        let renderer = Renderer::new(&camera, 1);
        let at = part(0.12, -0.05, 0.4);
        let tags = models();
        let scene = TableScene {
            parts: vec![(at, Vector3::new(0.5, 0.042, 0.042))],
            tags: tags
                .iter()
                .map(|t| {
                    (
                        Family::Tag36h11.bitmap(t.id).expect("bitmap"),
                        t.size,
                        at * t.offset,
                    )
                })
                .collect(),
            hands: Vec::new(),
        };
        let cam = down_camera();
        let image = renderer.render(&scene.quads(&cam), &RenderOptions::default());
        let mut detector = Detector::new(
            &[Family::Tag36h11],
            DetectorConfig {
                quad_decimate: 1.0,
                ..DetectorConfig::default()
            },
        )
        .expect("detector");
        let whole = detector.detect(image.view()).expect("whole");
        assert_eq!(whole.len(), 2);
        // Predicted 2 cm and 5° off: the margin covers it.
        let predicted = part(0.14, -0.04, 0.4 + 5f64.to_radians());
        let regions = merge(
            &tag_regions(&camera, &cam, &predicted, &tags, 0.03),
            1280,
            720,
        );
        assert_eq!(regions.len(), 2, "{regions:?}");
        let area: usize = regions.iter().map(Region::area).sum();
        assert!(area * 20 < 1280 * 720, "{area} pixels");
        let tracked = detect_in(&mut detector, image.view(), &regions).expect("regions");
        assert_eq!(tracked.len(), 2);
        for d in &tracked {
            let w = whole.iter().find(|w| w.id == d.id).expect("same tags");
            for (a, b) in d.corners.iter().zip(&w.corners) {
                assert!(
                    (a[0] - b[0]).abs() < 0.05 && (a[1] - b[1]).abs() < 0.05,
                    "{a:?} vs {b:?}"
                );
            }
        }
        // Predicted where the part is not: nothing there.
        let elsewhere = merge(
            &tag_regions(&camera, &cam, &part(-0.4, 0.3, 0.0), &tags, 0.03),
            1280,
            720,
        );
        assert!(detect_in(&mut detector, image.view(), &elsewhere)
            .expect("regions")
            .is_empty());
        // Out of the frame: no region; a region past the frame: an error.
        assert!(tag_regions(&camera, &cam, &part(5.0, 0.0, 0.0), &tags, 0.03).is_empty());
        let past = Region {
            x0: 1200,
            y0: 0,
            x1: 1300,
            y1: 10,
        };
        assert!(detect_in(&mut detector, image.view(), &[past]).is_err());
    }

    #[test]
    fn the_whole_frame_comes_every_nth_frame_of_each_camera_and_when_needed() {
        let mut s = Schedule::new(3);
        let a: Vec<bool> = (0..7).map(|_| s.whole("a", false)).collect();
        assert_eq!(a, [true, false, false, true, false, false, true]);
        assert!(s.whole("b", false), "a new camera starts whole");
        assert!(!s.whole("b", false));
        assert!(s.whole("b", true), "forced");
        assert!(!s.whole("b", false));
        let mut every = Schedule::new(1);
        assert!((0..4).all(|_| every.whole("a", false)));
    }
}
