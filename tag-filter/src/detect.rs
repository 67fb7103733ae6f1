//! `tag-filter detect IMAGE...`: detections (and tag poses) in image files,
//! one JSON object per image.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::Args as ClapArgs;
use nalgebra::{Isometry3, Vector2};
use serde_json::{json, Value};

use crate::apriltag::{Detection, Detector, DetectorConfig, Family};
use crate::bundle::{reprojection_px, tag_correspondences};
use crate::camera::Intrinsics;
use crate::images;
use crate::pose::{self, tag_corners, Solution};

/// Detect AprilTags in image files.
#[derive(Debug, ClapArgs)]
pub struct DetectArgs {
    /// Image files (PNG, JPEG, PGM) or directories of them (a sequence, in
    /// name order).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Tag family (repeat for several): tag36h11, tag25h9, tag16h5,
    /// tagStandard41h12, tagStandard52h13, tagCircle21h7, tagCircle49h12,
    /// tagCustom48h12.
    #[arg(long = "family", default_value = "tag36h11")]
    pub families: Vec<String>,
    /// Camera calibration (ROS camera_info YAML or OpenCV YAML): with
    /// `--tag-size`, each tag's pose is solved.
    #[arg(long, requires = "tag_size")]
    pub intrinsics: Option<PathBuf>,
    /// Edge of the tags' black square, m.
    #[arg(long, requires = "intrinsics")]
    pub tag_size: Option<f64>,
    /// Decimation for quad detection (1 = full resolution; the library's
    /// default is 2).
    #[arg(long, default_value_t = 2.0)]
    pub decimate: f32,
    /// Gaussian blur σ before quad detection, pixels.
    #[arg(long, default_value_t = 0.0)]
    pub sigma: f32,
    /// Worker threads of the detector.
    #[arg(long, default_value_t = 1)]
    pub threads: u16,
    /// Largest number of corrected bits.
    #[arg(long, default_value_t = 2)]
    pub max_hamming: u8,
    /// Keep detections whose id occurs more than once in a frame (by
    /// default they are rejected: an id names one physical tag).
    #[arg(long)]
    pub keep_duplicates: bool,
    /// One JSON object per image (else one line per detection).
    #[arg(long)]
    pub json: bool,
}

/// Run `detect`. Images that cannot be read are reported (an `error` key
/// in JSON) and the others still processed; the exit status is then 1.
///
/// # Errors
/// Bad options (unknown family, bad intrinsics or tag size), or if any
/// image could not be read.
pub fn run(args: &DetectArgs) -> Result<()> {
    let families = args
        .families
        .iter()
        .map(|f| f.parse::<Family>())
        .collect::<Result<Vec<_>, _>>()?;
    let config = DetectorConfig {
        quad_decimate: args.decimate,
        quad_sigma: args.sigma,
        threads: args.threads,
        max_hamming: args.max_hamming,
        ..DetectorConfig::default()
    };
    let mut detector = Detector::new(&families, config)?;
    let camera = match (&args.intrinsics, args.tag_size) {
        (Some(path), Some(size)) => {
            if !(size.is_finite() && size > 0.0) {
                bail!("--tag-size {size}: must be a positive length in metres");
            }
            Some((Intrinsics::load(path)?, size))
        }
        _ => None,
    };
    let mut files = Vec::new();
    for p in &args.images {
        files.extend(images::files_of(p)?);
    }
    let mut failed = 0usize;
    for file in &files {
        let out = frame_json(&mut detector, file, camera.as_ref(), args.keep_duplicates);
        if out.get("error").is_some() {
            failed += 1;
        }
        if args.json {
            println!("{out}");
        } else {
            print_human(file, &out);
        }
    }
    if failed > 0 {
        bail!("{failed} of {} images could not be read", files.len());
    }
    Ok(())
}

fn print_human(file: &Path, out: &Value) {
    if let Some(e) = out.get("error") {
        eprintln!("{}: {}", file.display(), e.as_str().unwrap_or("error"));
        return;
    }
    let dets = out["detections"].as_array().map_or(&[][..], Vec::as_slice);
    println!("{}: {} tags", file.display(), dets.len());
    for d in dets {
        let mut line = format!(
            "  {} {} hamming {} margin {:.1} centre ({:.1}, {:.1})",
            d["family"].as_str().unwrap_or(""),
            d["id"],
            d["hamming"],
            d["decision_margin"].as_f64().unwrap_or(0.0),
            d["center"][0].as_f64().unwrap_or(0.0),
            d["center"][1].as_f64().unwrap_or(0.0),
        );
        if let Some(p) = d["pose"]["solutions"].get(0) {
            line += &format!(
                " at ({:.3}, {:.3}, {:.3}) m, {:.2} px, ambiguity {:.2}",
                p["position"][0].as_f64().unwrap_or(0.0),
                p["position"][1].as_f64().unwrap_or(0.0),
                p["position"][2].as_f64().unwrap_or(0.0),
                p["reprojection_px"].as_f64().unwrap_or(0.0),
                d["pose"]["ambiguity"].as_f64().unwrap_or(0.0),
            );
        }
        println!("{line}");
    }
    for r in out["rejected"].as_array().map_or(&[][..], Vec::as_slice) {
        println!(
            "  rejected {} {}: {}",
            r["family"].as_str().unwrap_or(""),
            r["id"],
            r["reason"].as_str().unwrap_or("")
        );
    }
}

/// One image's JSON object (see `docs/perception.md`).
#[must_use]
pub fn frame_json(
    detector: &mut Detector,
    file: &Path,
    camera: Option<&(Intrinsics, f64)>,
    keep_duplicates: bool,
) -> Value {
    let image = file.display().to_string();
    let grey = match images::load(file) {
        Ok(g) => g,
        Err(e) => return json!({ "image": image, "error": e.reason }),
    };
    let found = match detector.detect(grey.view()) {
        Ok(f) => f,
        Err(e) => return json!({ "image": image, "error": e.to_string() }),
    };
    if let Some((cam, _)) = camera {
        if (cam.width as usize, cam.height as usize) != (grey.width, grey.height) {
            return json!({
                "image": image,
                "error": format!(
                    "image is {}×{} but the intrinsics are for {}×{}",
                    grey.width, grey.height, cam.width, cam.height
                ),
            });
        }
    }
    let (kept, rejected) = if keep_duplicates {
        (found, Vec::new())
    } else {
        reject_duplicates(found)
    };
    let detections: Vec<Value> = kept
        .iter()
        .map(|d| {
            let mut v = detection_json(d);
            if let Some((cam, size)) = camera {
                v["pose"] = match tag_pose(cam, *size, d) {
                    Ok(p) => p,
                    Err(reason) => json!({ "error": reason }),
                };
            }
            v
        })
        .collect();
    let rejected: Vec<Value> = rejected
        .iter()
        .map(|(d, why)| {
            let mut v = detection_json(d);
            v["reason"] = json!(why);
            v
        })
        .collect();
    json!({
        "image": image,
        "width": grey.width,
        "height": grey.height,
        "detections": detections,
        "rejected": rejected,
    })
}

/// A detection's fields: corners in the C library's order and pixel
/// convention (pixel centres at `i + 0.5`).
fn detection_json(d: &Detection) -> Value {
    json!({
        "family": d.family.name(),
        "id": d.id,
        "hamming": d.hamming,
        "decision_margin": d.decision_margin,
        "center": d.center,
        "corners": d.corners,
    })
}

/// Split off every detection whose id (in its family) occurs more than
/// once in the frame: a tag id names one physical tag, so at least one of
/// them is a false detection or a duplicated print, and neither is trusted.
#[must_use]
pub fn reject_duplicates(
    found: Vec<Detection>,
) -> (Vec<Detection>, Vec<(Detection, &'static str)>) {
    let mut kept = Vec::new();
    let mut rejected = Vec::new();
    for d in &found {
        let n = found
            .iter()
            .filter(|o| o.id == d.id && o.family == d.family)
            .count();
        if n > 1 {
            rejected.push((*d, "id seen more than once in this frame"));
        } else {
            kept.push(*d);
        }
    }
    (kept, rejected)
}

fn tag_pose(camera: &Intrinsics, size: f64, d: &Detection) -> Result<Value, String> {
    let corners = d.corners_cv();
    let points = tag_correspondences(camera, &corners, &Isometry3::identity(), size)?;
    let sol = pose::solve(&points, &[]).map_err(|e| e.to_string())?;
    let object = tag_corners(size);
    let pixels: Vec<Vector2<f64>> = corners.iter().map(|c| Vector2::new(c[0], c[1])).collect();
    let describe = |s: &Solution| {
        let t = s.pose.translation.vector;
        let q = s.pose.rotation;
        json!({
            "position": [t.x, t.y, t.z],
            "quaternion_xyzw": [q.i, q.j, q.k, q.w],
            "reprojection_px": reprojection_px(camera, &s.pose, &object, &pixels),
        })
    };
    let mut solutions = vec![describe(&sol.best)];
    if let Some(s) = &sol.second {
        solutions.push(describe(s));
    }
    Ok(json!({
        "frame": "camera optical frame (x right, y down, z forward); tag frame x right, y up, z out of the face",
        "solutions": solutions,
        "ambiguity": sol.ambiguity(),
    }))
}
