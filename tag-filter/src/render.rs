//! A synthetic camera: renders planar textured quads (tags generated from
//! their family's codes, part faces, the table, occluding hands) into a
//! grey image through a pinhole camera with distortion, supersampled, then
//! blurred and with sensor noise. Deterministic for a seed.
//!
//! Rays are cast per sample through the undistorted ray of the sample's
//! pixel position (precomputed once per camera in [`Renderer::new`]), so
//! the render follows the same lens model the pose solver undoes.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::apriltag::TagBitmap;
use crate::camera::Intrinsics;
use crate::images::Grey;

/// What a quad shows.
#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    /// One grey level.
    Uniform(u8),
    /// A tag: its bitmap, scaled so the black square's edge is `size` m;
    /// the quad is the whole bitmap (white border included).
    Tag {
        /// The bitmap.
        bitmap: TagBitmap,
        /// Edge of the black square, m.
        size: f64,
    },
}

/// A planar rectangle in the camera frame: centred at its pose's origin,
/// in its xy plane, `half` extents along x and y (for a tag: derived from
/// the bitmap, see [`Quad::tag`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Quad {
    /// The quad's frame in the camera frame.
    pub pose: Isometry3<f64>,
    /// Half extents along x and y, m.
    pub half: Vector2<f64>,
    /// Its texture.
    pub texture: Texture,
}

impl Quad {
    /// A tag quad (the tag frame of [`crate::pose`]: x along columns, y up
    /// the rows, z out of the face).
    #[must_use]
    pub fn tag(pose: Isometry3<f64>, bitmap: TagBitmap, size: f64) -> Self {
        let cell = size / bitmap.edge_cells() as f64;
        let h = cell * bitmap.size as f64 / 2.0;
        Self {
            pose,
            half: Vector2::new(h, h),
            texture: Texture::Tag { bitmap, size },
        }
    }

    /// Its four corners, in the frame its pose is in.
    fn corners(&self) -> [Point3<f64>; 4] {
        [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(sx, sy)| self.pose * Point3::new(sx * self.half.x, sy * self.half.y, 0.0))
    }

    /// The grey level at local coordinates `(x, y)`, `None` outside.
    fn shade(&self, x: f64, y: f64, light: &Light) -> Option<f32> {
        if x.abs() > self.half.x || y.abs() > self.half.y {
            return None;
        }
        match &self.texture {
            Texture::Uniform(g) => Some(f32::from(*g)),
            Texture::Tag { bitmap, size } => {
                let cell = size / bitmap.edge_cells() as f64;
                let h = cell * bitmap.size as f64 / 2.0;
                let col = ((x + h) / cell).floor();
                let row = ((h - y) / cell).floor();
                let n = bitmap.size as f64;
                if !(0.0..n).contains(&col) || !(0.0..n).contains(&row) {
                    return None;
                }
                let v = bitmap.cells[row as usize * bitmap.size + col as usize];
                Some(if v >= 128 { light.white } else { light.black })
            }
        }
    }
}

/// Ink and paper grey levels of a printed tag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Grey of the black cells.
    pub black: f32,
    /// Grey of the white cells.
    pub white: f32,
}

/// Rendering options (the sampling is the [`Renderer`]'s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Gaussian blur σ, pixels (defocus), 0 for none.
    pub blur_px: f64,
    /// Sensor noise σ, grey levels, 0 for none.
    pub noise: f64,
    /// Background grey (where no quad is hit).
    pub background: u8,
    /// Tag ink and paper.
    pub light: Light,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            blur_px: 0.6,
            noise: 2.0,
            background: 90,
            light: Light {
                black: 25.0,
                white: 230.0,
            },
            seed: 0,
        }
    }
}

/// A renderer for one camera and sampling (rays precomputed).
#[derive(Debug, Clone)]
pub struct Renderer {
    camera: Intrinsics,
    ss: usize,
    /// Undistorted ray directions (z = 1) per sample, row-major over
    /// samples; NaN where the lens model has no inverse.
    rays: Vec<Vector2<f64>>,
    /// The box of the finite rays, `(lo, hi)` (`None` when none is).
    ray_box: Option<(Vector2<f64>, Vector2<f64>)>,
    /// The samples whose ray is NaN: they always show the background.
    nan_rays: Vec<usize>,
}

impl Renderer {
    /// A renderer for `camera` with `supersample` samples per pixel side.
    #[must_use]
    pub fn new(camera: &Intrinsics, supersample: u32) -> Self {
        let ss = supersample.clamp(1, 8) as usize;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut rays = Vec::with_capacity(w * h * ss * ss);
        for sy in 0..h * ss {
            for sx in 0..w * ss {
                // Sample positions spread evenly within the pixel, whose
                // centre is at integer coordinates (OpenCV convention).
                let u = (sx as f64 + 0.5) / ss as f64 - 0.5;
                let v = (sy as f64 + 0.5) / ss as f64 - 0.5;
                rays.push(
                    camera
                        .undistort(Vector2::new(u, v))
                        .unwrap_or(Vector2::new(f64::NAN, f64::NAN)),
                );
            }
        }
        let mut ray_box: Option<(Vector2<f64>, Vector2<f64>)> = None;
        let mut nan_rays = Vec::new();
        for (i, r) in rays.iter().enumerate() {
            if !(r.x.is_finite() && r.y.is_finite()) {
                nan_rays.push(i);
                continue;
            }
            ray_box = Some(ray_box.map_or((*r, *r), |(lo, hi)| (lo.inf(r), hi.sup(r))));
        }
        Self {
            camera: camera.clone(),
            ss,
            rays,
            ray_box,
            nan_rays,
        }
    }

    /// The floor among `quads`, if there is one: a uniform quad that every
    /// ray of the camera hits, with every other quad wholly on the camera's
    /// side of its plane. Then every other quad is nearer than the floor
    /// wherever both are hit, and the floor can be painted as the
    /// background without a ray cast per sample (the table under a camera
    /// looking down: most of a frame's rays, before); the frame is the same
    /// bit for bit.
    fn floor(&self, quads: &[Quad]) -> Option<usize> {
        let (lo, hi) = self.ray_box?;
        let k = quads
            .iter()
            .position(|q| matches!(q.texture, Texture::Uniform(_)))?;
        let floor = &quads[k];
        let normal = floor.pose.rotation * Vector3::z();
        let centre = floor.pose.translation.vector;
        let side = |p: &Point3<f64>| normal.dot(&(p.coords - centre));
        let camera_side = side(&Point3::origin());
        if camera_side.abs() < 1e-9 {
            return None;
        }
        let in_front = quads.iter().enumerate().all(|(j, q)| {
            j == k
                || q.corners()
                    .iter()
                    .all(|p| side(p) * camera_side.signum() > 1e-9)
        });
        if !in_front {
            return None;
        }
        // Every ray hits the floor inside its edges iff the box of the rays
        // lies inside the floor's central projection on `z = 1`, a convex
        // quadrilateral when all four corners are in front of the camera.
        let mut projected = [Vector2::zeros(); 4];
        for (out, p) in projected.iter_mut().zip(floor.corners()) {
            if p.z <= 1e-9 {
                return None;
            }
            *out = Vector2::new(p.x / p.z, p.y / p.z);
        }
        let cross = |a: Vector2<f64>, b: Vector2<f64>, p: Vector2<f64>| {
            (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)
        };
        let turn = cross(projected[0], projected[1], projected[2]).signum();
        let inside = |p: Vector2<f64>| {
            (0..4).all(|e| cross(projected[e], projected[(e + 1) % 4], p) * turn > 1e-9)
        };
        [
            Vector2::new(lo.x, lo.y),
            Vector2::new(hi.x, lo.y),
            Vector2::new(hi.x, hi.y),
            Vector2::new(lo.x, hi.y),
        ]
        .into_iter()
        .all(inside)
        .then_some(k)
    }

    /// The camera.
    #[must_use]
    pub fn camera(&self) -> &Intrinsics {
        &self.camera
    }

    /// Render the quads (nearest wins where they overlap).
    #[must_use]
    pub fn render(&self, quads: &[Quad], options: &RenderOptions) -> Grey {
        self.render_with(quads, options, true)
    }

    /// [`Self::render`], painting the floor ([`Self::floor`]) as the
    /// background when `floor_as_background`, else ray-casting it too.
    fn render_with(
        &self,
        quads: &[Quad],
        options: &RenderOptions,
        floor_as_background: bool,
    ) -> Grey {
        let (w, h, ss) = (
            self.camera.width as usize,
            self.camera.height as usize,
            self.ss,
        );
        let (sw, sh) = (w * ss, h * ss);
        let background = f32::from(options.background);
        let mut value = vec![background; sw * sh];
        let floor = if floor_as_background {
            self.floor(quads)
        } else {
            None
        };
        if let Some(Texture::Uniform(g)) = floor.map(|k| &quads[k].texture) {
            value.fill(f32::from(*g));
            for &i in &self.nan_rays {
                value[i] = background;
            }
        }
        let mut depth = vec![f64::INFINITY; sw * sh];
        for (k, quad) in quads.iter().enumerate() {
            if Some(k) == floor {
                continue;
            }
            let Some((x0, y0, x1, y1)) = self.footprint(quad) else {
                continue;
            };
            let inv = quad.pose.inverse();
            let origin = inv * Point3::origin();
            let normal = quad.pose.rotation * Vector3::z();
            let centre = quad.pose.translation.vector;
            let denom_of = |d: &Vector3<f64>| normal.dot(d);
            let num = normal.dot(&centre);
            for sy in y0 * ss..y1 * ss {
                for sx in x0 * ss..x1 * ss {
                    let i = sy * sw + sx;
                    let r = self.rays[i];
                    let d = Vector3::new(r.x, r.y, 1.0);
                    let den = denom_of(&d);
                    if den.abs() < 1e-12 || !den.is_finite() {
                        continue;
                    }
                    let t = num / den;
                    if t <= 0.0 || t >= depth[i] {
                        continue;
                    }
                    let local = inv.rotation * d * t + origin.coords;
                    if let Some(g) = quad.shade(local.x, local.y, &options.light) {
                        value[i] = g;
                        depth[i] = t;
                    }
                }
            }
        }
        // Box-filter the samples into pixels (at one sample a pixel, the
        // samples are the pixels).
        let mut px = if ss == 1 {
            value
        } else {
            let mut px = vec![0f32; w * h];
            let norm = 1.0 / (ss * ss) as f32;
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0.0;
                    for dy in 0..ss {
                        let row = (y * ss + dy) * sw + x * ss;
                        s += value[row..row + ss].iter().sum::<f32>();
                    }
                    px[y * w + x] = s * norm;
                }
            }
            px
        };
        if options.blur_px > 0.0 {
            px = blur(&px, w, h, options.blur_px);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
        let noise = Normal::new(0.0, options.noise.max(0.0)).ok();
        let pixels = px
            .iter()
            .map(|v| {
                let n = match (&noise, options.noise > 0.0) {
                    (Some(d), true) => d.sample(&mut rng) as f32,
                    _ => 0.0,
                };
                (v + n).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        Grey {
            width: w,
            height: h,
            pixels,
        }
    }

    /// The pixel box a quad can cover (`None` if wholly outside), with a
    /// margin for the lens; the whole image if a corner is behind the
    /// camera.
    fn footprint(&self, quad: &Quad) -> Option<(usize, usize, usize, usize)> {
        let (w, h) = (f64::from(self.camera.width), f64::from(self.camera.height));
        let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for p in quad.corners() {
            let Some(uv) = self.camera.project(&p) else {
                return Some((0, 0, w as usize, h as usize));
            };
            lo = lo.inf(&uv);
            hi = hi.sup(&uv);
        }
        let margin = 2.0 + 0.02 * w.max(h);
        let x0 = (lo.x - margin).floor().clamp(0.0, w);
        let y0 = (lo.y - margin).floor().clamp(0.0, h);
        let x1 = (hi.x + margin).ceil().clamp(0.0, w);
        let y1 = (hi.y + margin).ceil().clamp(0.0, h);
        (x1 > x0 && y1 > y0).then_some((x0 as usize, y0 as usize, x1 as usize, y1 as usize))
    }
}

/// What a camera above the table sees, as quads in the camera frame.
#[derive(Debug, Clone, Default)]
pub struct TableScene {
    /// Parts: pose in the table frame and size (the top face is drawn).
    pub parts: Vec<(Isometry3<f64>, Vector3<f64>)>,
    /// Tags: bitmap, edge of the black square (m) and pose in the table
    /// frame.
    pub tags: Vec<(TagBitmap, f64, Isometry3<f64>)>,
    /// Hands: the gripper seen from above as a dark square of this half
    /// extent (m) at each pose in the table frame; empty for no occlusion.
    pub hands: Vec<(Isometry3<f64>, f64)>,
}

impl TableScene {
    /// The quads seen by a camera at `camera_in_table`: the table, each
    /// part's top face, its tags just above it, and the hands.
    #[must_use]
    pub fn quads(&self, camera_in_table: &Isometry3<f64>) -> Vec<Quad> {
        let to_camera = camera_in_table.inverse();
        let mut out = Vec::with_capacity(1 + self.parts.len() + self.tags.len() + self.hands.len());
        out.push(Quad {
            pose: to_camera,
            half: Vector2::new(5.0, 5.0),
            texture: Texture::Uniform(70),
        });
        for (pose, size) in &self.parts {
            out.push(Quad {
                pose: to_camera * pose * Isometry3::translation(0.0, 0.0, size.z / 2.0),
                half: Vector2::new(size.x / 2.0, size.y / 2.0),
                texture: Texture::Uniform(160),
            });
        }
        for (bitmap, size, pose) in &self.tags {
            // A hair above the face, so the tag wins the depth test.
            out.push(Quad::tag(
                to_camera * pose * Isometry3::translation(0.0, 0.0, 1e-4),
                bitmap.clone(),
                *size,
            ));
        }
        for (pose, half) in &self.hands {
            out.push(Quad {
                pose: to_camera * pose,
                half: Vector2::new(*half, *half),
                texture: Texture::Uniform(40),
            });
        }
        out
    }
}

/// The normalised Gaussian kernel of `sigma` pixels, radius `⌈3σ⌉`.
fn gaussian_kernel(sigma: f64) -> (usize, Vec<f32>) {
    let r = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    (r.unsigned_abs(), kernel.iter().map(|k| k / total).collect())
}

/// Separable Gaussian blur (edges clamped). Each output is the kernel's
/// taps summed in order from the first, in `f32`; the horizontal pass runs
/// along rows, the vertical one adds whole rows, so both stream through
/// memory (a frame is blurred in a few milliseconds, not tens).
fn blur(px: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let (r, kernel) = gaussian_kernel(sigma);
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut across = vec![0f32; w * h];
    for (src, out) in px.chunks_exact(w).zip(across.chunks_exact_mut(w)) {
        // The interior, tap by tap over the whole row (each pixel's sum
        // still in tap order, so the same bits), then the clamped edges.
        if w > 2 * r {
            for (k, kv) in kernel.iter().enumerate() {
                for (o, v) in out[r..w - r].iter_mut().zip(&src[k..k + w - 2 * r]) {
                    *o += kv * v;
                }
            }
        }
        for x in (0..w).filter(|&x| x < r || x + r >= w) {
            let mut s = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                s += kv * src[clamp(x as isize + k as isize - r as isize, w)];
            }
            out[x] = s;
        }
    }
    let mut out = vec![0f32; w * h];
    for (y, row) in out.chunks_exact_mut(w).enumerate() {
        for (k, kv) in kernel.iter().enumerate() {
            let yy = clamp(y as isize + k as isize - r as isize, h);
            for (o, v) in row.iter_mut().zip(&across[yy * w..(yy + 1) * w]) {
                *o += kv * v;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blur as first written, pixel by pixel with clamped taps: the
    /// streaming one must give the same bits.
    fn blur_by_pixel(px: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
        let (r, kernel) = gaussian_kernel(sigma);
        let r = r as isize;
        let pass = |src: &[f32], horizontal: bool| {
            let mut out = vec![0f32; w * h];
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0.0;
                    for (k, kv) in kernel.iter().enumerate() {
                        let o = k as isize - r;
                        let (xx, yy) = if horizontal {
                            ((x as isize + o).clamp(0, w as isize - 1) as usize, y)
                        } else {
                            (x, (y as isize + o).clamp(0, h as isize - 1) as usize)
                        };
                        s += kv * src[yy * w + xx];
                    }
                    out[y * w + x] = s;
                }
            }
            out
        };
        pass(&pass(px, true), false)
    }

    #[test]
    fn the_streaming_blur_gives_the_same_bits_as_the_pixel_by_pixel_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (w, h, sigma) in [
            (64, 48, 0.6),
            (5, 3, 0.6),
            (2, 9, 1.5),
            (1, 1, 0.6),
            (40, 30, 2.2),
        ] {
            let px: Vec<f32> = (0..w * h)
                .map(|_| rand::Rng::random_range(&mut rng, 0.0..255.0))
                .collect();
            let fast = blur(&px, w, h, sigma);
            let slow = blur_by_pixel(&px, w, h, sigma);
            assert!(
                fast.iter()
                    .zip(&slow)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{w}×{h}, σ {sigma}"
            );
        }
    }
    use crate::apriltag::Family;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A table under a camera looking down from 1.5 m, tilted a little,
    /// with parts, tags and hands on it.
    fn table_scene(tilt: f64) -> (TableScene, Isometry3<f64>) {
        let bitmap = |id| Family::Tag36h11.bitmap(id).expect("bitmap");
        let part = |x: f64, y: f64, yaw: f64| world_state_pose(x, y, 0.021, yaw);
        let scene = TableScene {
            parts: vec![
                (part(0.1, 0.05, 0.3), Vector3::new(0.5, 0.042, 0.042)),
                (part(-0.3, -0.2, -1.1), Vector3::new(0.042, 0.042, 0.042)),
            ],
            tags: vec![
                (
                    bitmap(0),
                    0.0336,
                    part(0.1, 0.05, 0.3) * Isometry3::translation(0.0, 0.0, 0.021),
                ),
                (
                    bitmap(5),
                    0.0336,
                    part(-0.3, -0.2, -1.1) * Isometry3::translation(0.0, 0.0, 0.021),
                ),
            ],
            hands: vec![(world_state_pose(0.2, 0.1, 0.3, 0.5), 0.04)],
        };
        let camera = Isometry3::from_parts(
            Translation3::new(0.05, -0.02, 1.5),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + tilt, 0.5 * tilt, 0.2),
        );
        (scene, camera)
    }

    fn world_state_pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    }

    #[test]
    fn painting_the_table_as_the_background_gives_the_same_bits_as_casting_its_rays() {
        let mut distorted = Intrinsics::ideal(160, 120, 70.0);
        distorted.distortion =
            crate::camera::Distortion::PlumbBob([-0.2, 0.05, 0.001, -0.001, 0.0, 0.0, 0.0, 0.0]);
        for cam in [Intrinsics::ideal(160, 120, 70.0), distorted] {
            for ss in [1, 2] {
                let r = Renderer::new(&cam, ss);
                for tilt in [0.0, 0.08, -0.15] {
                    let (scene, camera) = table_scene(tilt);
                    let quads = scene.quads(&camera);
                    assert_eq!(r.floor(&quads), Some(0), "the table is the floor");
                    let options = RenderOptions::default();
                    assert_eq!(
                        r.render_with(&quads, &options, true),
                        r.render_with(&quads, &options, false),
                        "ss {ss}, tilt {tilt}"
                    );
                }
            }
        }
        // A part below the table's plane, or a camera seeing past its edge:
        // no floor, every ray cast.
        let r = Renderer::new(&Intrinsics::ideal(160, 120, 70.0), 1);
        let (mut scene, camera) = table_scene(0.0);
        scene.parts[1].0 = world_state_pose(-0.3, -0.2, -0.05, 0.0);
        assert_eq!(r.floor(&scene.quads(&camera)), None);
        let (scene, _) = table_scene(0.0);
        let high = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 9.0),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        assert_eq!(r.floor(&scene.quads(&high)), None);
    }

    #[test]
    fn a_frontal_quad_covers_the_pixels_it_projects_to() {
        let cam = Intrinsics::ideal(64, 48, 60.0);
        let r = Renderer::new(&cam, 2);
        // A 0.2 m square 1 m ahead, facing the camera.
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let quad = Quad {
            pose,
            half: Vector2::new(0.1, 0.1),
            texture: Texture::Uniform(200),
        };
        let opts = RenderOptions {
            blur_px: 0.0,
            noise: 0.0,
            ..RenderOptions::default()
        };
        let g = r.render(&[quad], &opts);
        let half_px = 0.1 * cam.fx;
        let inside = |x: usize, y: usize| {
            (x as f64 - cam.cx).abs() < half_px - 1.0 && (y as f64 - cam.cy).abs() < half_px - 1.0
        };
        let outside = |x: usize, y: usize| {
            (x as f64 - cam.cx).abs() > half_px + 1.0 || (y as f64 - cam.cy).abs() > half_px + 1.0
        };
        for y in 0..48 {
            for x in 0..64 {
                let v = g.pixels[y * 64 + x];
                if inside(x, y) {
                    assert_eq!(v, 200, "({x}, {y})");
                } else if outside(x, y) {
                    assert_eq!(v, 90, "({x}, {y})");
                }
            }
        }
        // Deterministic for a seed, different for another.
        let noisy = RenderOptions::default();
        let a = r.render(&[], &noisy);
        assert_eq!(a, r.render(&[], &noisy));
        assert_ne!(a, r.render(&[], &RenderOptions { seed: 9, ..noisy }));
        let bitmap = Family::Tag36h11.bitmap(3).expect("bitmap");
        let t = Quad::tag(pose, bitmap, 0.08);
        assert!((t.half.x - 0.05).abs() < 1e-12, "10 cells of 1 cm");
    }
}
