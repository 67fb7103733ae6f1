//! Detection from images: the AprilTag C library's own photographs with
//! their published corners, and rendered tags whose corners are known.

use std::path::PathBuf;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use tag_filter::apriltag::{Detection, Detector, DetectorConfig, Family};
use tag_filter::camera::Intrinsics;
use tag_filter::images;
use tag_filter::pose::tag_corners;
use tag_filter::render::{Quad, RenderOptions, Renderer, Texture};

fn data(name: &str) -> PathBuf {
    [
        env!("CARGO_MANIFEST_DIR"),
        "tests",
        "data",
        "apriltag",
        name,
    ]
    .iter()
    .collect()
}

/// `id, (x y), (x y), (x y), (x y)` lines.
fn expected(name: &str) -> Vec<(u32, [[f64; 2]; 4])> {
    let text = std::fs::read_to_string(data(name)).expect("expected corners");
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let nums: Vec<f64> = l
                .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
                .filter(|s| !s.is_empty())
                .map(|s| s.parse().expect("number"))
                .collect();
            assert_eq!(nums.len(), 9, "{l}");
            let p = |k: usize| [nums[1 + 2 * k], nums[2 + 2 * k]];
            (nums[0] as u32, [p(0), p(1), p(2), p(3)])
        })
        .collect()
}

fn corner_error(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

// The C library's own JPEG reader (compiled into the vendored static
// library; `apriltag-sys` has no bindings for it), used here only on the
// library's own test photographs: it asserts on data it cannot read, so it
// is no reader for untrusted files.
#[allow(unsafe_code)]
mod pjpeg {
    use tag_filter::images::Grey;
    extern "C" {
        fn pjpeg_create_from_file(
            path: *const std::os::raw::c_char,
            flags: u32,
            error: *mut i32,
        ) -> *mut std::ffi::c_void;
        fn pjpeg_to_u8_baseline(pj: *mut std::ffi::c_void) -> *mut apriltag_sys::image_u8_t;
        fn pjpeg_destroy(pj: *mut std::ffi::c_void);
    }

    /// The grey image the library's `test_detection.c` detects in.
    pub fn grey(path: &std::path::Path) -> Grey {
        let c = std::ffi::CString::new(path.to_str().expect("utf-8 path")).expect("path");
        let mut error = 0;
        // SAFETY: a valid C string; the returned objects are checked for
        // null, read within their width, height and stride, and freed.
        unsafe {
            let pj = pjpeg_create_from_file(c.as_ptr(), 0, &mut error);
            assert!(!pj.is_null() && error == 0, "pjpeg error {error}");
            let im = pjpeg_to_u8_baseline(pj);
            assert!(!im.is_null());
            let img = &*im;
            let (w, h, stride) = (img.width as usize, img.height as usize, img.stride as usize);
            let mut pixels = Vec::with_capacity(w * h);
            for y in 0..h {
                pixels.extend_from_slice(std::slice::from_raw_parts(img.buf.add(y * stride), w));
            }
            apriltag_sys::image_u8_destroy(im);
            pjpeg_destroy(pj);
            Grey {
                width: w,
                height: h,
                pixels,
            }
        }
    }
}

const PHOTOS: [&str; 3] = [
    "33369213973_9d9bb4cc96_c",
    "34085369442_304b6bafd9_c",
    "34139872896_defdb2f8d9_c",
];

/// The settings of the library's test_detection.c.
fn c_test_detector() -> Detector {
    let config = DetectorConfig {
        quad_decimate: 1.0,
        refine_edges: false,
        ..DetectorConfig::default()
    };
    Detector::new(&[Family::Tag36h11], config).expect("detector")
}

/// For each published detection, the corner difference of the nearest
/// detection of the same id (infinite if none).
fn against_published(detector: &mut Detector, name: &str, grey: &images::Grey) -> Vec<f64> {
    let found = detector.detect(grey.view()).expect("detect");
    expected(&format!("{name}.txt"))
        .iter()
        .map(|(id, corners)| {
            found
                .iter()
                .filter(|d| d.id == *id)
                .map(|d| corner_error(&d.corners, corners))
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

#[test]
fn the_c_librarys_photographs_give_its_published_corners() {
    // With the library's own grey image: its published corners, to the
    // 0.1 px its own test allows.
    let mut detector = c_test_detector();
    for name in PHOTOS {
        let grey = pjpeg::grey(&data(&format!("{name}.jpg")));
        let found = detector.detect(grey.view()).expect("detect").len();
        let errors = against_published(&mut detector, name, &grey);
        assert_eq!(found, errors.len(), "{name}: detections");
        for (k, e) in errors.iter().enumerate() {
            assert!(*e < 0.1, "{name}: published detection {k} off by {e} px");
        }
    }
}

#[test]
fn our_jpeg_grey_differs_from_the_librarys_by_one_level_and_moves_corners_by_tenths() {
    // Our decoder's luma differs from the library's by rounding in the
    // inverse DCT (at most one grey level, on about 2 % of the pixels);
    // that moves the detected corners by tenths of a pixel and can cost a
    // marginal detection.
    let mut detector = c_test_detector();
    let mut errors = Vec::new();
    for name in PHOTOS {
        let path = data(&format!("{name}.jpg"));
        let ours = images::load(&path).expect("photo");
        let theirs = pjpeg::grey(&path);
        assert_eq!((ours.width, ours.height), (theirs.width, theirs.height));
        let worst = ours
            .pixels
            .iter()
            .zip(&theirs.pixels)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap_or(0);
        assert!(worst <= 1, "{name}: grey differs by {worst} levels");
        errors.extend(against_published(&mut detector, name, &ours));
    }
    errors.sort_by(f64::total_cmp);
    let matched: Vec<f64> = errors.iter().copied().filter(|e| *e < 0.5).collect();
    let median = matched[matched.len() / 2];
    eprintln!(
        "our JPEG grey: {}/{} published detections within 0.5 px, median corner difference {median:.3} px, worst {:.3} px",
        matched.len(),
        errors.len(),
        matched.last().copied().unwrap_or(0.0)
    );
    assert!(matched.len() + 2 >= errors.len(), "{errors:?}");
    assert!(median < 0.05, "{errors:?}");
}

/// A camera looking straight at a plane 1 m ahead, cells pixel-aligned.
fn frontal(cam: &Intrinsics, at: Vector2<f64>, spin: f64) -> Isometry3<f64> {
    let z = 1.0;
    let face = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), spin);
    Isometry3::from_parts(
        Translation3::new(
            (at.x - cam.cx) / cam.fx * z,
            (at.y - cam.cy) / cam.fy * z,
            z,
        ),
        face,
    )
}

fn projected_corners(cam: &Intrinsics, pose: &Isometry3<f64>, size: f64) -> [[f64; 2]; 4] {
    tag_corners(size).map(|p: Point3<f64>| {
        let uv = cam.project(&(pose * p)).expect("in front");
        [uv.x, uv.y]
    })
}

/// tag36h11 at full resolution (no decimation).
fn full_resolution_detector() -> Detector {
    Detector::new(
        &[Family::Tag36h11],
        DetectorConfig {
            quad_decimate: 1.0,
            ..DetectorConfig::default()
        },
    )
    .expect("detector")
}

fn clean() -> RenderOptions {
    RenderOptions {
        blur_px: 0.0,
        noise: 0.0,
        ..RenderOptions::default()
    }
}

#[test]
fn rendered_tags_at_exact_scales_give_their_ids_and_corners() {
    let cam = Intrinsics::ideal(640, 480, 60.0);
    let renderer = Renderer::new(&cam, 4);
    let mut detector = full_resolution_detector();
    // Cells of 4, 6 and 10 pixels, several tags per image, turned by
    // multiples of 90° (corner order follows the tag) and by 30°.
    let mut worst: f64 = 0.0;
    for (cell_px, spin) in [
        (4.0, 0.0),
        (6.0, std::f64::consts::FRAC_PI_2),
        (10.0, std::f64::consts::FRAC_PI_6),
        (6.0, std::f64::consts::PI),
    ] {
        let size = 8.0 * cell_px / cam.fx; // the black square, m at 1 m
        let spots = [
            Vector2::new(160.0, 140.0),
            Vector2::new(470.0, 150.0),
            Vector2::new(320.0, 340.0),
        ];
        let ids = [0u32, 41, 586];
        let mut quads = Vec::new();
        let mut truth = Vec::new();
        for (at, id) in spots.iter().zip(ids) {
            let pose = frontal(&cam, *at, spin);
            quads.push(Quad::tag(
                pose,
                Family::Tag36h11.bitmap(id).expect("bitmap"),
                size,
            ));
            truth.push((id, projected_corners(&cam, &pose, size)));
        }
        let g = renderer.render(&quads, &clean());
        let found = detector.detect(g.view()).expect("detect");
        assert_eq!(found.len(), 3, "cell {cell_px} px: {found:?}");
        for (id, corners) in truth {
            let d: &Detection = found.iter().find(|d| d.id == id).expect("each id");
            assert_eq!(d.hamming, 0);
            let e = corner_error(&d.corners_cv(), &corners);
            worst = worst.max(e);
            assert!(
                e < 0.15,
                "cell {cell_px} px, spin {spin}: tag {id} corners off by {e} px"
            );
        }
    }
    eprintln!("worst corner error on clean renders {worst:.4} px");
}

#[test]
fn another_family_is_not_detected_and_both_are_when_asked() {
    let cam = Intrinsics::ideal(320, 240, 60.0);
    let renderer = Renderer::new(&cam, 3);
    let size = 8.0 * 6.0 / cam.fx;
    let quads = [
        Quad::tag(
            frontal(&cam, Vector2::new(90.0, 120.0), 0.0),
            Family::Tag25h9.bitmap(7).expect("bitmap"),
            size * 7.0 / 8.0,
        ),
        Quad::tag(
            frontal(&cam, Vector2::new(230.0, 120.0), 0.0),
            Family::Tag36h11.bitmap(7).expect("bitmap"),
            size,
        ),
    ];
    let g = renderer.render(&quads, &clean());
    let mut only36 =
        Detector::new(&[Family::Tag36h11], DetectorConfig::default()).expect("detector");
    let found = only36.detect(g.view()).expect("detect");
    assert_eq!(found.len(), 1);
    assert_eq!((found[0].family, found[0].id), (Family::Tag36h11, 7));
    let mut both = Detector::new(
        &[Family::Tag36h11, Family::Tag25h9],
        DetectorConfig::default(),
    )
    .expect("detector");
    let mut fams: Vec<_> = both
        .detect(g.view())
        .expect("detect")
        .iter()
        .map(|d| (d.family.name(), d.id))
        .collect();
    fams.sort_unstable();
    assert_eq!(fams, vec![("tag25h9", 7), ("tag36h11", 7)]);
    // A uniform image has no tags; a textureless quad is no tag.
    let blank = renderer.render(
        &[Quad {
            pose: quads[0].pose,
            half: Vector2::new(0.05, 0.05),
            texture: Texture::Uniform(30),
        }],
        &clean(),
    );
    assert!(both.detect(blank.view()).expect("detect").is_empty());
}

#[test]
fn perspective_scenes_at_known_poses_bundle_and_table_prior_make_yaw_trustworthy() {
    use tag_filter::bench::{quantile, run, BenchConfig};
    for frontal in [true, false] {
        let config = BenchConfig {
            resolution: (1280, 720),
            hfov_deg: 70.0,
            scenes: 16,
            frontal,
            tag_size: 0.0336,
            seed: 7,
            decimate: 2.0,
        };
        let r = run(&config).expect("bench");
        let rate = r.tags_detected as f64 / r.tags_in_view as f64;
        assert!(rate >= 0.95, "frontal {frontal}: detection rate {rate}");
        assert_eq!(r.false_detections, 0);
        // Tracking finds in its regions every tag the whole frame found.
        assert!(r.tracked_found.1 > 0);
        assert_eq!(r.tracked_found.0, r.tracked_found.1, "frontal {frontal}");
        assert_eq!(r.tracked_detect_us.len(), 16);
        assert!(
            quantile(&r.corner_px, 0.5) < 0.2,
            "{:?}",
            quantile(&r.corner_px, 0.5)
        );
        let p95 = |v: &[f64]| quantile(v, 0.95);
        let med = |v: &[f64]| quantile(v, 0.5);
        // A lone tag: the component's position within millimetres (its
        // orientation error, levered by the tag's offset, is what spreads it).
        assert!(med(&r.single.position) < 0.005, "{:?}", r.single.position);
        // The bundle on the table: sub-millimetre and a tenth of a degree.
        assert!(!r.bundle_table.position.is_empty());
        assert!(
            p95(&r.bundle_table.position) < 0.001,
            "{:?}",
            r.bundle_table.position
        );
        assert!(
            p95(&r.bundle_table.yaw_deg) < 0.1,
            "{:?}",
            r.bundle_table.yaw_deg
        );
        // Each step helps: the prior on one tag, and the bundle over one tag.
        assert!(med(&r.single_table.rotation_deg) < med(&r.single.rotation_deg));
        assert!(med(&r.bundle_table.position) <= med(&r.single_table.position));
    }
}

/// The assembled square of `tests/data/square-in-view.toml` rendered by
/// its camera through `render_with`, every part solved with `solve_with`
/// and the support prior: per part, name, position error (m), rotation
/// error (°) and why the solution was chosen.
fn assembled_square_errors(
    render_with: Option<&str>,
    solve_with: Option<&str>,
) -> Vec<(String, f64, f64, String)> {
    use tag_filter::bundle::{estimate, TablePrior, TagModel};
    use tag_filter::pose::Choice;
    use tag_filter::render::TableScene;
    let data: PathBuf = [env!("CARGO_MANIFEST_DIR"), "..", "tests", "data"]
        .iter()
        .collect();
    let scenario =
        world_state::Scenario::load(&data.join("square-in-view.toml")).expect("scenario");
    let cam_spec = &scenario.perception.cameras[0];
    let camera = |file: Option<&str>| {
        let mut spec = cam_spec.clone();
        spec.intrinsics = file.map(|f| data.join(f));
        Intrinsics::of_camera(&spec).expect("intrinsics")
    };
    let (render_cam, solve_cam) = (camera(render_with), camera(solve_with));
    let goals: Vec<Isometry3<f64>> = scenario.components.iter().map(|c| c.goal).collect();
    let scene = TableScene {
        parts: scenario
            .components
            .iter()
            .map(|c| (c.goal, c.size))
            .collect(),
        tags: scenario
            .perception
            .tags
            .iter()
            .map(|t| {
                let b = Family::Tag36h11.bitmap(t.id).expect("bitmap");
                (b, t.size, goals[usize::from(t.component.0)] * t.offset)
            })
            .collect(),
        hands: Vec::new(),
    };
    let image = Renderer::new(&render_cam, 2)
        .render(&scene.quads(&cam_spec.pose), &RenderOptions::default());
    let mut detector = full_resolution_detector();
    let found = detector.detect(image.view()).expect("detect");
    assert_eq!(
        found.len(),
        scenario.perception.tags.len(),
        "every tag seen"
    );
    scenario
        .components
        .iter()
        .map(|c| {
            let model: Vec<TagModel> = scenario
                .perception
                .tags
                .iter()
                .filter(|t| t.component == c.id)
                .map(|t| TagModel {
                    id: t.id,
                    size: t.size,
                    offset: t.offset,
                })
                .collect();
            // The supports: the table, and the top of every other part.
            let half = c.size.z / 2.0;
            let mut heights = vec![half];
            heights.extend(
                scenario
                    .components
                    .iter()
                    .filter(|o| o.id != c.id)
                    .map(|o| o.goal.translation.vector.z + o.size.z / 2.0 + half),
            );
            let prior = TablePrior::Supported {
                heights,
                within: 0.015,
            };
            let e = estimate(
                &model,
                &found,
                &solve_cam,
                &cam_spec.pose,
                None,
                prior,
                &Choice::default(),
            )
            .expect("estimate");
            let dp = (e.pose.translation.vector - c.goal.translation.vector).norm();
            let dr = e.pose.rotation.angle_to(&c.goal.rotation).to_degrees();
            (c.name.clone(), dp, dr, format!("{:?}", e.chosen))
        })
        .collect()
}

#[test]
fn the_assembled_square_seen_by_the_cells_camera_gives_every_part_at_its_goal() {
    for (name, dp, dr, chosen) in assembled_square_errors(None, None) {
        // Within 3 mm (a 20-pixel tag's depth is good to about 2.5 mm, and
        // the prior takes the support height nearest the flat solution; the
        // pins' goals rest on the beams' tops). Yaw within 0.2°.
        assert!(dp < 0.003 && dr < 0.2, "{name}: {dp} m, {dr}° ({chosen})");
    }
}

#[test]
fn through_a_distorting_lens_the_calibration_file_is_what_puts_the_parts_at_their_goals() {
    // Rendered through tests/data/top-camera-info.yaml (barrel distortion,
    // off-centre principal point) and solved with the same file: as good as
    // the ideal camera.
    let calibrated =
        assembled_square_errors(Some("top-camera-info.yaml"), Some("top-camera-info.yaml"));
    for (name, dp, dr, chosen) in &calibrated {
        eprintln!("calibrated {name}: {:.2} mm, {dr:.3}° ({chosen})", dp * 1e3);
        // Yaw within 0.5°: a pin's one tag in the image's corner, where
        // the lens squeezes it most, turns the furthest.
        assert!(*dp < 0.003 && *dr < 0.5, "{name}: {dp} m, {dr}° ({chosen})");
    }
    // Solved with the ideal pinhole instead: parts off by centimetres.
    let ideal = assembled_square_errors(Some("top-camera-info.yaml"), None);
    let worst = ideal.iter().map(|e| e.1).fold(0.0, f64::max);
    eprintln!("uncalibrated: worst {:.1} mm", worst * 1e3);
    assert!(worst > 0.01, "uncalibrated worst error {worst} m");
}
