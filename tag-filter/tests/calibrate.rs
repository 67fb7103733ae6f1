//! Calibration end to end on rendered frames: six surveyed 5 cm tags on the
//! table, a 1280×720 camera 1.2 m up looking down obliquely, the frames
//! rendered by the synthetic camera, the tags found by the AprilTag
//! detector, and the camera's pose solved from the detected corners.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use tag_filter::apriltag::{Detector, DetectorConfig, Family};
use tag_filter::calibrate::camera::{refine_camera, solve_camera};
use tag_filter::calibrate::{pose_difference, FitOptions, SurveyedTag, TagCorners};
use tag_filter::camera::{Distortion, Intrinsics};
use tag_filter::render::{RenderOptions, Renderer, TableScene};

fn surveyed() -> Vec<SurveyedTag> {
    [
        (0, -0.3, -0.12, 0.3),
        (1, 0.0, -0.18, -0.2),
        (2, 0.3, -0.1, 1.0),
        (3, -0.28, 0.22, 0.0),
        (4, 0.04, 0.25, 2.5),
        (5, 0.32, 0.2, -1.4),
    ]
    .into_iter()
    .map(|(id, x, y, yaw)| SurveyedTag {
        id,
        size: 0.05,
        pose: Isometry3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        ),
    })
    .collect()
}

/// `n` rendered frames of the tags (noise seeds 0..n), detected.
fn detected_frames(
    intrinsics: &Intrinsics,
    camera_in_table: &Isometry3<f64>,
    tags: &[SurveyedTag],
    n: u64,
) -> Vec<Vec<TagCorners>> {
    let scene = TableScene {
        tags: tags
            .iter()
            .map(|t| {
                (
                    Family::Tag36h11.bitmap(t.id).expect("bitmap"),
                    t.size,
                    t.pose,
                )
            })
            .collect(),
        ..TableScene::default()
    };
    let renderer = Renderer::new(intrinsics, 2);
    let mut detector = Detector::new(
        &[Family::Tag36h11],
        DetectorConfig {
            quad_decimate: 1.0,
            ..DetectorConfig::default()
        },
    )
    .expect("detector");
    (0..n)
        .map(|seed| {
            let image = renderer.render(
                &scene.quads(camera_in_table),
                &RenderOptions {
                    seed,
                    ..RenderOptions::default()
                },
            );
            detector
                .detect(image.view())
                .expect("detect")
                .iter()
                .map(|d| TagCorners {
                    id: d.id,
                    corners_px: d.corners_cv(),
                })
                .collect()
        })
        .collect()
}

#[test]
fn a_camera_is_located_from_rendered_and_detected_tags_to_2_mm_and_0_2_degrees() {
    // Mild barrel distortion: the fit goes through the lens model.
    let intrinsics = Intrinsics {
        distortion: Distortion::PlumbBob([-0.08, 0.02, 0.0005, -0.0003, 0.0, 0.0, 0.0, 0.0]),
        ..Intrinsics::ideal(1280, 720, 60.0)
    };
    let tags = surveyed();
    let truth = Isometry3::from_parts(
        Translation3::new(0.05, -0.75, 1.2),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.6, 0.02, 0.05),
    );
    let frames = detected_frames(&intrinsics, &truth, &tags, 4);
    assert!(
        frames.iter().all(|f| f.len() == 6),
        "every tag in every frame: {:?}",
        frames.iter().map(Vec::len).collect::<Vec<_>>()
    );
    let fit = solve_camera(&intrinsics, &tags, &frames, &FitOptions::default()).expect("camera");
    let (dt, dr) = pose_difference(&fit.camera_in_table, &truth);
    println!(
        "rendered: camera off by {:.3} mm, {:.4}°; rms {:.3} px, max {:.3} px, σ {:.3?} mm {:.4?}°, \
         {} corners, {} dropped",
        dt * 1e3,
        dr.to_degrees(),
        fit.rms_px,
        fit.max_px,
        (fit.sigma_translation_m * 1e3).as_slice(),
        fit.sigma_rotation_deg.as_slice(),
        fit.corners_used,
        fit.dropped.len()
    );
    assert!(
        dt < 0.002 && dr.to_degrees() < 0.2,
        "{dt} m {}°",
        dr.to_degrees()
    );
    assert!(fit.rms_px < 0.5, "{}", fit.rms_px);
    assert_eq!(fit.frames_used, 4);
    // A typed pose several cm and degrees off converges to the same.
    let typed = Isometry3::from_parts(
        Translation3::new(-0.05, 0.04, 0.06),
        UnitQuaternion::from_euler_angles(0.06, -0.05, 0.08),
    ) * truth;
    let from_typed =
        refine_camera(&intrinsics, &tags, &frames, &typed, &FitOptions::default()).expect("typed");
    let (dt, dr) = pose_difference(&from_typed.camera_in_table, &fit.camera_in_table);
    assert!(dt < 1e-6 && dr < 1e-6, "{dt} {dr}");
}
