//! `tag-filter bench`: detection and pose accuracy on rendered scenes at
//! known poses, and the per-frame cost, printed as figures.
//!
//! A scene: a beam (0.5 × 0.042 × 0.042 m, two tags at ±¼ of its length,
//! as the scenarios place them) lying on the table at a random pose and yaw
//! inside the view of a camera about 1 m away, looking down either straight
//! (frontal: the planar ambiguity's hard case) or obliquely (20-35°).
//! Rendered with blur and sensor noise ([`crate::render`]), detected with
//! the library's default settings, then solved one tag at a time and as a
//! bundle, with and without the table prior.
//!
//! `tag-filter bench latency` ([`latency`]): the time a frame takes from
//! its bus message to the poses published, by stage.

use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::apriltag::{Detector, DetectorConfig, Family};
use crate::bundle::{estimate, TablePrior, TagModel};
use crate::camera::Intrinsics;
use crate::detect::reject_duplicates;
use crate::pose::{tag_corners, Choice};
use crate::render::{RenderOptions, Renderer, TableScene};
use world_state::{wrap_angle, yaw_of};

pub mod latency;

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchConfig {
    /// Image width and height, pixels.
    pub resolution: (u32, u32),
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Scenes.
    pub scenes: usize,
    /// Camera straight above (true) or oblique.
    pub frontal: bool,
    /// Edge of each tag's black square, m.
    pub tag_size: f64,
    /// Seed of the scenes.
    pub seed: u64,
    /// Detector decimation.
    pub decimate: f32,
}

/// Errors of one estimate kind over the scenes where it had a result.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Errors {
    /// Position errors, m.
    pub position: Vec<f64>,
    /// Rotation errors (full rotation angle), degrees.
    pub rotation_deg: Vec<f64>,
    /// Yaw errors (about the table normal), degrees.
    pub yaw_deg: Vec<f64>,
}

/// The results of a bench run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BenchResult {
    /// Tags fully in view.
    pub tags_in_view: usize,
    /// Of them detected with the right id.
    pub tags_detected: usize,
    /// Detections with an id not in the scene.
    pub false_detections: usize,
    /// Corner errors of detected tags, pixels.
    pub corner_px: Vec<f64>,
    /// One tag alone, no prior.
    pub single: Errors,
    /// One tag with the table prior (flat, resting height known).
    pub single_table: Errors,
    /// Both tags as a bundle, no prior.
    pub bundle: Errors,
    /// Both tags as a bundle with the table prior (flat, resting).
    pub bundle_table: Errors,
    /// Detection time per frame, µs.
    pub detect_us: Vec<f64>,
    /// Detection time per frame when tracking ([`crate::track`]): regions
    /// around the tags as predicted 1 cm and 2° off, 3 cm margin, µs.
    pub tracked_detect_us: Vec<f64>,
    /// Tags the tracked detection found, of those the whole frame found.
    pub tracked_found: (usize, usize),
    /// Rendering time per frame (the synthetic camera: rays, blur, sensor
    /// noise), µs.
    pub render_us: Vec<f64>,
    /// Bundle estimation time per component, µs (table prior included).
    pub estimate_us: Vec<f64>,
}

const BEAM: Vector3<f64> = Vector3::new(0.5, 0.042, 0.042);

fn record(errors: &mut Errors, got: &Isometry3<f64>, truth: &Isometry3<f64>) {
    errors
        .position
        .push((got.translation.vector - truth.translation.vector).norm());
    errors
        .rotation_deg
        .push(got.rotation.angle_to(&truth.rotation).to_degrees());
    errors
        .yaw_deg
        .push(wrap_angle(yaw_of(got) - yaw_of(truth)).abs().to_degrees());
}

/// `tag-filter bench`'s options.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Scenes per resolution and view.
    #[arg(long, default_value_t = 200)]
    pub scenes: usize,
    /// Seed of the scenes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Edge of the tags' black square, m (default: the scenarios' default
    /// for a 42 mm beam).
    #[arg(long, default_value_t = 0.0336)]
    pub tag_size: f64,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = 70.0)]
    pub hfov_deg: f64,
    /// Detector decimation.
    #[arg(long, default_value_t = 2.0)]
    pub decimate: f32,
    /// Another bench than accuracy and cost on rendered scenes.
    #[command(subcommand)]
    pub mode: Option<BenchMode>,
}

/// The benches other than accuracy (`tag-filter bench SUBCOMMAND`).
#[derive(Debug, clap::Subcommand)]
pub enum BenchMode {
    /// Frame to published pose, by stage (decode, detect, pose + fusion +
    /// filter, encode), p50/p90/p99/max/mean in ms, on renders (whole and
    /// tracked) and on the AprilTag library's test photographs.
    Latency(latency::LatencyArgs),
}

/// Run the bench at 640×480 and 1280×720, frontal and oblique, and print
/// (or the subcommand's bench, [`BenchMode`]).
///
/// # Errors
/// Bad options or a detector failure.
pub fn run_all(args: &BenchArgs) -> anyhow::Result<()> {
    if let Some(BenchMode::Latency(latency)) = &args.mode {
        return latency::run(latency);
    }
    if !(args.tag_size.is_finite() && args.tag_size > 0.0) {
        anyhow::bail!(
            "--tag-size {}: must be a positive length in metres",
            args.tag_size
        );
    }
    if !(args.hfov_deg.is_finite() && args.hfov_deg > 1.0 && args.hfov_deg < 170.0) {
        anyhow::bail!("--hfov-deg {}: must be in (1, 170)", args.hfov_deg);
    }
    for resolution in [(640, 480), (1280, 720)] {
        for frontal in [true, false] {
            let config = BenchConfig {
                resolution,
                hfov_deg: args.hfov_deg,
                scenes: args.scenes,
                frontal,
                tag_size: args.tag_size,
                seed: args.seed,
                decimate: args.decimate,
            };
            print(&config, &run(&config)?);
        }
    }
    println!(
        "fusion + filter per component (consensus, rejection, Markley average, alpha-beta update):"
    );
    for (tags, ns) in fusion_cost(args.seed, &[1, 2, 4, 8, 16], 20_000) {
        println!(
            "  {tags:>2} tag estimates: {:.0} ns per component, {:.0} ns per tag",
            ns,
            ns / tags as f64
        );
    }
    Ok(())
}

/// The cost of fusing `k` tag estimates of one component and updating its
/// filter ([`crate::fusion::fuse`], [`crate::filter::AlphaBeta::update`]),
/// for each `k`: nanoseconds per component, the median of `reps` calls on
/// estimates 1 mm and 0.5° apart (all consistent, so all are averaged).
#[must_use]
pub fn fusion_cost(seed: u64, ks: &[usize], reps: usize) -> Vec<(usize, f64)> {
    use crate::filter::{AlphaBeta, Gains};
    use crate::fusion::{fuse, Consistency};
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let limits = Consistency {
        max_position_error: 0.02,
        max_angle_error: 10f64.to_radians(),
    };
    let gains = Gains::default();
    let truth = Isometry3::from_parts(
        Translation3::new(0.3, 0.1, 0.021),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
    );
    ks.iter()
        .map(|&k| {
            let estimates: Vec<(Isometry3<f64>, f64)> = (0..k)
                .map(|_| {
                    let d = Vector3::new(
                        rng.random_range(-1e-3..1e-3),
                        rng.random_range(-1e-3..1e-3),
                        rng.random_range(-1e-3..1e-3),
                    );
                    let r = UnitQuaternion::from_euler_angles(
                        rng.random_range(-0.5f64..0.5).to_radians(),
                        rng.random_range(-0.5f64..0.5).to_radians(),
                        rng.random_range(-0.5f64..0.5).to_radians(),
                    );
                    (
                        Isometry3::from_parts(
                            (truth.translation.vector + d).into(),
                            r * truth.rotation,
                        ),
                        1.0,
                    )
                })
                .collect();
            let mut filter = AlphaBeta::new(&truth, 0.0);
            let mut times = Vec::with_capacity(reps);
            for i in 0..reps {
                let started = Instant::now();
                if let Some((pose, _)) = fuse(std::hint::black_box(&estimates), &limits) {
                    filter.update(&pose, (i + 1) as f64 * 0.1, &gains);
                }
                times.push(started.elapsed().as_nanos() as f64);
            }
            std::hint::black_box(filter.pose());
            (k, quantile(&times, 0.5))
        })
        .collect()
}

/// Run the bench.
///
/// # Errors
/// Detector creation failure.
pub fn run(config: &BenchConfig) -> Result<BenchResult, crate::apriltag::DetectError> {
    let (w, h) = config.resolution;
    let camera = Intrinsics::ideal(w, h, config.hfov_deg);
    let renderer = Renderer::new(&camera, 2);
    let mut detector = Detector::new(
        &[Family::Tag36h11],
        DetectorConfig {
            quad_decimate: config.decimate,
            ..DetectorConfig::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut out = BenchResult::default();
    let top = BEAM.z / 2.0;
    let tags = [
        TagModel {
            id: 0,
            size: config.tag_size,
            offset: Isometry3::translation(-BEAM.x / 4.0, 0.0, top),
        },
        TagModel {
            id: 1,
            size: config.tag_size,
            offset: Isometry3::translation(BEAM.x / 4.0, 0.0, top),
        },
    ];
    let choice = Choice::default();
    for index in 0..config.scenes {
        // Camera ~1 m from the part, looking down (optical z = −table z).
        let tilt = if config.frontal {
            0.0
        } else {
            rng.random_range(20.0f64..35.0).to_radians()
        };
        let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let camera_in_table = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading)
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt)
                * down,
        );
        // The beam where the optical axis meets the table, shifted within
        // the central part of the view, at a random yaw.
        let axis = camera_in_table.rotation * Vector3::z();
        let hit = camera_in_table.translation.vector + axis * (1.0 - top) / -axis.z;
        let spread = 0.15;
        let truth = Isometry3::from_parts(
            Translation3::new(
                hit.x + rng.random_range(-spread..spread),
                hit.y + rng.random_range(-spread..spread) * 0.6,
                top,
            ),
            UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            ),
        );
        let beam_in_camera = camera_in_table.inverse() * truth;
        let mut scene = TableScene {
            parts: vec![(truth, BEAM)],
            ..TableScene::default()
        };
        let mut visible = Vec::new();
        for tag in &tags {
            let bitmap = Family::Tag36h11
                .bitmap(tag.id)
                .map_err(|_| crate::apriltag::DetectError::Allocation("a tag bitmap"))?;
            scene.tags.push((bitmap, tag.size, truth * tag.offset));
            let corners: Vec<nalgebra::Vector2<f64>> = tag_corners(tag.size)
                .iter()
                .filter_map(|p| camera.project(&(beam_in_camera * tag.offset * p)))
                .collect();
            let inside = corners.len() == 4
                && corners.iter().all(|c| {
                    c.x > 2.0 && c.y > 2.0 && c.x < f64::from(w) - 3.0 && c.y < f64::from(h) - 3.0
                });
            if inside {
                visible.push((tag, corners));
            }
        }
        let quads = scene.quads(&camera_in_table);
        let options = RenderOptions {
            seed: config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(index as u64),
            ..RenderOptions::default()
        };
        let t0 = Instant::now();
        let image = renderer.render(&quads, &options);
        out.render_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let t0 = Instant::now();
        let found = detector.detect(image.view())?;
        out.detect_us.push(t0.elapsed().as_secs_f64() * 1e6);
        // Tracking: the regions where a previous estimate 1 cm and 2° off
        // puts the tags, grown by the cell's resting margin.
        let predicted = truth
            * Isometry3::from_parts(
                Translation3::new(0.007, -0.007, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians()),
            );
        let regions = crate::track::merge(
            &crate::track::tag_regions(&camera, &camera_in_table, &predicted, &tags, 0.03),
            w as usize,
            h as usize,
        );
        let t0 = Instant::now();
        let tracked = crate::track::detect_in(&mut detector, image.view(), &regions)?;
        out.tracked_detect_us.push(t0.elapsed().as_secs_f64() * 1e6);
        out.tracked_found.0 += tracked
            .iter()
            .filter(|d| found.iter().any(|f| f.id == d.id))
            .count();
        out.tracked_found.1 += found.iter().filter(|d| d.id <= 1).count();
        let (found, _) = reject_duplicates(found);
        out.false_detections += found.iter().filter(|d| d.id > 1).count();
        out.tags_in_view += visible.len();
        for (tag, corners) in &visible {
            let Some(d) = found.iter().find(|d| d.id == tag.id) else {
                continue;
            };
            out.tags_detected += 1;
            for (c, t) in d.corners_cv().iter().zip(corners) {
                out.corner_px.push((c[0] - t.x).hypot(c[1] - t.y));
            }
            let alone = [**tag];
            for (prior, errors) in [
                (TablePrior::Free, &mut out.single),
                (TablePrior::Resting(top), &mut out.single_table),
            ] {
                if let Ok(e) = estimate(
                    &alone,
                    &found,
                    &camera,
                    &camera_in_table,
                    None,
                    prior,
                    &choice,
                ) {
                    record(errors, &e.pose, &truth);
                }
            }
        }
        if visible.len() == 2 && found.iter().filter(|d| d.id <= 1).count() == 2 {
            for (prior, errors) in [
                (TablePrior::Free, &mut out.bundle),
                (TablePrior::Resting(top), &mut out.bundle_table),
            ] {
                let resting = matches!(prior, TablePrior::Resting(_));
                let t0 = Instant::now();
                let e = estimate(
                    &tags,
                    &found,
                    &camera,
                    &camera_in_table,
                    None,
                    prior,
                    &choice,
                );
                if resting {
                    out.estimate_us.push(t0.elapsed().as_secs_f64() * 1e6);
                }
                if let Ok(e) = e {
                    record(errors, &e.pose, &truth);
                }
            }
        }
    }
    Ok(out)
}

/// The `q` quantile (nearest rank) of values; NaN for none.
#[must_use]
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[k]
}

/// Print a result as figure lines.
pub fn print(config: &BenchConfig, r: &BenchResult) {
    let (w, h) = config.resolution;
    let view = if config.frontal { "frontal" } else { "oblique" };
    println!(
        "{w}x{h} hfov {}° {view}, tag {:.1} mm, {} scenes, decimate {}",
        config.hfov_deg,
        config.tag_size * 1000.0,
        config.scenes,
        config.decimate
    );
    println!(
        "  detection rate {}/{} = {:.3}, false detections {}",
        r.tags_detected,
        r.tags_in_view,
        r.tags_detected as f64 / r.tags_in_view.max(1) as f64,
        r.false_detections
    );
    println!(
        "  corner error px median {:.3} p95 {:.3}",
        quantile(&r.corner_px, 0.5),
        quantile(&r.corner_px, 0.95)
    );
    for (name, e) in [
        ("one tag", &r.single),
        ("one tag + table", &r.single_table),
        ("bundle", &r.bundle),
        ("bundle + table", &r.bundle_table),
    ] {
        println!(
            "  {name:<16} n {:>4}  position mm median {:>6.2} p95 {:>7.2}  rotation deg median {:>6.2} p95 {:>7.2}  yaw deg median {:>6.2} p95 {:>7.2}",
            e.position.len(),
            quantile(&e.position, 0.5) * 1000.0,
            quantile(&e.position, 0.95) * 1000.0,
            quantile(&e.rotation_deg, 0.5),
            quantile(&e.rotation_deg, 0.95),
            quantile(&e.yaw_deg, 0.5),
            quantile(&e.yaw_deg, 0.95),
        );
    }
    println!(
        "  render per frame us median {:.0} p99 {:.0}; detect per frame us median {:.0} p99 {:.0}; bundle + table per component us median {:.1} p99 {:.1}",
        quantile(&r.render_us, 0.5),
        quantile(&r.render_us, 0.99),
        quantile(&r.detect_us, 0.5),
        quantile(&r.detect_us, 0.99),
        quantile(&r.estimate_us, 0.5),
        quantile(&r.estimate_us, 0.99),
    );
    println!(
        "  tracked (regions around the tags predicted 1 cm and 2 deg off, 3 cm margin): detect per frame us median {:.0} p99 {:.0}; found {} of the {} tags the whole frame found",
        quantile(&r.tracked_detect_us, 0.5),
        quantile(&r.tracked_detect_us, 0.99),
        r.tracked_found.0,
        r.tracked_found.1,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fusion_cost_times_every_count_of_estimates_it_is_asked_for() {
        let figures = fusion_cost(3, &[1, 4], 50);
        assert_eq!(figures.iter().map(|(k, _)| *k).collect::<Vec<_>>(), [1, 4]);
        assert!(figures.iter().all(|(_, ns)| ns.is_finite() && *ns > 0.0));
    }
}
