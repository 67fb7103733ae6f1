//! Pose from tag corners: one tag or a bundle of a component's tags.
//!
//! - Initial poses of a planar point set from IPPE (T. Collins and A.
//!   Bartoli, "Infinitesimal Plane-Based Pose Estimation", IJCV 109, 2014),
//!   which gives both solutions of the planar ambiguity in closed form;
//! - each refined by orthogonal iteration (C.-P. Lu, G. D. Hager and E.
//!   Mjolsness, "Fast and Globally Convergent Pose Estimation from Video
//!   Images", IEEE TPAMI 22(6), 2000), which minimises the object-space
//!   error `Σ ‖(I − Fᵢ)(R pᵢ + t)‖²`, `Fᵢ = vᵢvᵢᵀ / vᵢᵀvᵢ` the projector on
//!   the line of sight of image point `vᵢ`;
//! - both kept, with their image-space errors, and the choice between them
//!   made by [`choose`]: the clearly better fit, else the table plane (parts
//!   lie flat), else the previous filtered pose;
//! - [`on_table`]: the pose refined with roll and pitch fixed to the table's
//!   (4 degrees of freedom), which is what makes a small tag's yaw
//!   trustworthy.
//!
//! Image points here are normalised and undistorted (`(X/Z, Y/Z)`, see
//! [`crate::camera::Intrinsics::undistort`]).
//!
//! Tag frame (this crate's, and the scenario files' tag offsets): origin at
//! the tag's centre, x along the printed tag's columns (left to right as the
//! tag is read), y up its rows, z out of the printed face. The detector's
//! corners `p[0..4]` sit at `(∓s/2, ∓s/2)` in that order: see
//! [`tag_corners`].

use nalgebra::{
    DMatrix, Isometry3, Matrix2, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2,
    Vector3,
};

/// A point of the object and where it is seen (normalised coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// The point in the object's frame, m.
    pub object: Point3<f64>,
    /// Its image, normalised undistorted coordinates.
    pub image: Vector2<f64>,
}

/// One pose hypothesis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    /// The object's frame in the camera frame.
    pub pose: Isometry3<f64>,
    /// Sum of squared image-space errors, normalised coordinates.
    pub image_error: f64,
    /// Orthogonal iteration's object-space error, m².
    pub object_error: f64,
}

/// Both solutions of the planar ambiguity, best first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solutions {
    /// The better fit.
    pub best: Solution,
    /// The other local minimum, if there is one in front of the camera.
    pub second: Option<Solution>,
}

impl Solutions {
    /// `best.image_error / second.image_error` ∈ [0, 1]: near 0 the fit
    /// decides, near 1 it cannot (0 with no second solution).
    #[must_use]
    pub fn ambiguity(&self) -> f64 {
        match self.second {
            Some(s) if s.image_error > 0.0 => (self.best.image_error / s.image_error).min(1.0),
            Some(_) => 1.0,
            None => 0.0,
        }
    }
}

/// A tag36h11 print, its white border included, is this many times its
/// black square's edge (10 cells of 8); other families differ
/// ([`print_per_square`]).
pub const PRINT_PER_SQUARE: f64 = 1.25;

/// A print of `family`, its white border (and any outer data ring)
/// included, over its black square's edge:
/// [`crate::apriltag::Family::print_per_square`] (tag36h11 10/8 =
/// [`PRINT_PER_SQUARE`], tagStandard41h12 9/5).
#[must_use]
pub fn print_per_square(family: crate::apriltag::Family) -> f64 {
    family.print_per_square()
}

/// The corners of a tag of edge `size` (the black square), in the tag
/// frame, in the detector's corner order.
#[must_use]
pub fn tag_corners(size: f64) -> [Point3<f64>; 4] {
    let h = size / 2.0;
    [
        Point3::new(-h, -h, 0.0),
        Point3::new(h, -h, 0.0),
        Point3::new(h, h, 0.0),
        Point3::new(-h, h, 0.0),
    ]
}

/// Errors of pose estimation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// Fewer than 4 points, or non-finite ones.
    #[error("pose needs at least 4 finite points, got {0}")]
    TooFewPoints(usize),
    /// Points on a line, or no solution in front of the camera.
    #[error("degenerate points: {0}")]
    Degenerate(&'static str),
}

/// Solve the pose of an object from its correspondences: IPPE for coplanar
/// object points, or the given `seeds` (e.g. each tag's own solution for a
/// non-planar bundle), refined by orthogonal iteration; both planar
/// solutions kept.
///
/// # Errors
/// Too few or non-finite points, degenerate geometry.
pub fn solve(points: &[Correspondence], seeds: &[Isometry3<f64>]) -> Result<Solutions, PoseError> {
    let finite = points
        .iter()
        .all(|c| c.object.iter().all(|v| v.is_finite()) && c.image.iter().all(|v| v.is_finite()));
    if points.len() < 4 || !finite {
        return Err(PoseError::TooFewPoints(if finite {
            points.len()
        } else {
            0
        }));
    }
    let mut starts: Vec<UnitQuaternion<f64>> = seeds.iter().map(|s| s.rotation).collect();
    if let Some(plane) = plane_of(points) {
        starts.extend(ippe(points, &plane)?);
    }
    if starts.is_empty() {
        return Err(PoseError::Degenerate("non-planar points and no seed"));
    }
    let oi = OrthogonalIteration::new(points)?;
    // Orthogonal iteration from every start; distinct minima kept by their
    // object-space error; the two best polished on the image.
    let mut minima: Vec<(Isometry3<f64>, f64)> = Vec::new();
    for r in starts {
        let Some((pose, error)) = oi.refine(r, points) else {
            continue;
        };
        if !minima
            .iter()
            .any(|(m, _)| m.rotation.angle_to(&pose.rotation) < 1e-2)
        {
            minima.push((pose, error));
        }
    }
    minima.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut found: Vec<Solution> = Vec::new();
    for (pose, object_error) in minima.into_iter().take(2) {
        let Some((pose, image_error)) = polish(points, &pose) else {
            continue;
        };
        if !found
            .iter()
            .any(|f| f.pose.rotation.angle_to(&pose.rotation) < 1e-3)
        {
            found.push(Solution {
                pose,
                image_error,
                object_error,
            });
        }
    }
    found.sort_by(|a, b| a.image_error.total_cmp(&b.image_error));
    let mut it = found.into_iter();
    let best = it
        .next()
        .ok_or(PoseError::Degenerate("no solution in front of the camera"))?;
    Ok(Solutions {
        best,
        second: it.next(),
    })
}

/// A frame whose xy plane holds all object points, if they are coplanar
/// (to 1e-6 of their spread).
fn plane_of(points: &[Correspondence]) -> Option<Isometry3<f64>> {
    let n = points.len() as f64;
    let centroid = points.iter().map(|c| c.object.coords).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for c in points {
        let d = c.object.coords - centroid;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (big, small) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[2]]);
    if big <= 0.0 || small.max(0.0).sqrt() > 1e-6 * big.sqrt() {
        return None;
    }
    let x = eig.eigenvectors.column(order[0]).into_owned();
    let mut z = eig.eigenvectors.column(order[2]).into_owned();
    let y = z.cross(&x);
    z = x.cross(&y);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Some(Isometry3::from_parts(
        Translation3::from(centroid),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// IPPE's two rotations of the object (not the plane) in the camera frame.
fn ippe(
    points: &[Correspondence],
    plane: &Isometry3<f64>,
) -> Result<Vec<UnitQuaternion<f64>>, PoseError> {
    let inv = plane.inverse();
    let planar: Vec<(Vector2<f64>, Vector2<f64>)> = points
        .iter()
        .map(|c| {
            let p = inv * c.object;
            (Vector2::new(p.x, p.y), c.image)
        })
        .collect();
    let h = homography(&planar).ok_or(PoseError::Degenerate("no homography"))?;
    if h[(2, 2)].abs() < 1e-12 {
        return Err(PoseError::Degenerate("plane seen edge-on"));
    }
    let h = h / h[(2, 2)];
    let (u0, v0) = (h[(0, 2)], h[(1, 2)]);
    let j = Matrix2::new(
        h[(0, 0)] - h[(2, 0)] * u0,
        h[(0, 1)] - h[(2, 1)] * u0,
        h[(1, 0)] - h[(2, 0)] * v0,
        h[(1, 1)] - h[(2, 1)] * v0,
    );
    // Rv turns the optical axis onto the line of sight of the plane origin.
    let s = u0.hypot(v0);
    let t = (u0 * u0 + v0 * v0 + 1.0).sqrt();
    let rv = if s < 1e-15 {
        Matrix3::identity()
    } else {
        let k = Vector3::new(-v0 / s, u0 / s, 0.0);
        let kx = k.cross_matrix();
        Matrix3::identity() + kx * (s / t) + kx * kx * (1.0 - 1.0 / t)
    };
    let b = Matrix2::new(
        rv[(0, 0)] - u0 * rv[(2, 0)],
        rv[(0, 1)] - u0 * rv[(2, 1)],
        rv[(1, 0)] - v0 * rv[(2, 0)],
        rv[(1, 1)] - v0 * rv[(2, 1)],
    );
    let a = b
        .try_inverse()
        .ok_or(PoseError::Degenerate("singular IPPE basis"))?
        * j;
    let aat = a * a.transpose();
    let gamma = (0.5
        * (aat[(0, 0)]
            + aat[(1, 1)]
            + ((aat[(0, 0)] - aat[(1, 1)]).powi(2) + 4.0 * aat[(0, 1)].powi(2)).sqrt()))
    .sqrt();
    if !(gamma.is_finite() && gamma > 0.0) {
        return Err(PoseError::Degenerate("plane seen edge-on"));
    }
    let r22 = a / gamma;
    let hh = Matrix2::identity() - r22.transpose() * r22;
    let b0 = hh[(0, 0)].max(0.0).sqrt();
    let mut b1 = hh[(1, 1)].max(0.0).sqrt();
    if hh[(0, 1)] < 0.0 {
        b1 = -b1;
    }
    let c1 = Vector3::new(r22[(0, 0)], r22[(1, 0)], b0);
    let c2 = Vector3::new(r22[(0, 1)], r22[(1, 1)], b1);
    let d = c1.cross(&c2);
    let candidates = [
        Matrix3::from_columns(&[c1, c2, d]),
        Matrix3::from_columns(&[
            Vector3::new(c1.x, c1.y, -c1.z),
            Vector3::new(c2.x, c2.y, -c2.z),
            Vector3::new(-d.x, -d.y, d.z),
        ]),
    ];
    Ok(candidates
        .iter()
        .map(|m| {
            let plane_in_camera =
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rv * m));
            plane_in_camera * plane.rotation.inverse()
        })
        .collect())
}

/// DLT homography from plane points to image points (Hartley-normalised).
fn homography(pairs: &[(Vector2<f64>, Vector2<f64>)]) -> Option<Matrix3<f64>> {
    let normaliser = |pts: &mut dyn Iterator<Item = Vector2<f64>>| {
        let v: Vec<Vector2<f64>> = pts.collect();
        let n = v.len() as f64;
        let c = v.iter().sum::<Vector2<f64>>() / n;
        let spread = v.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
        if spread <= 0.0 {
            return None;
        }
        let k = std::f64::consts::SQRT_2 / spread;
        Some(Matrix3::new(
            k,
            0.0,
            -k * c.x,
            0.0,
            k,
            -k * c.y,
            0.0,
            0.0,
            1.0,
        ))
    };
    let ta = normaliser(&mut pairs.iter().map(|p| p.0))?;
    let tb = normaliser(&mut pairs.iter().map(|p| p.1))?;
    let mut m = DMatrix::<f64>::zeros(2 * pairs.len().max(5), 9);
    for (i, (a, b)) in pairs.iter().enumerate() {
        let a = ta * Vector3::new(a.x, a.y, 1.0);
        let b = tb * Vector3::new(b.x, b.y, 1.0);
        let (x, y, u, v) = (a.x, a.y, b.x, b.y);
        let r = 2 * i;
        for (k, val) in [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]
            .iter()
            .enumerate()
        {
            m[(r, k)] = *val;
        }
        for (k, val) in [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]
            .iter()
            .enumerate()
        {
            m[(r + 1, k)] = *val;
        }
    }
    // The null vector: the eigenvector of MᵀM with the smallest eigenvalue.
    let eig = (m.transpose() * &m).symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(k);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let out = tb.try_inverse()? * hn * ta;
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Orthogonal iteration's precomputed terms.
struct OrthogonalIteration {
    projectors: Vec<Matrix3<f64>>,
    t_factor: Matrix3<f64>,
}

impl OrthogonalIteration {
    fn new(points: &[Correspondence]) -> Result<Self, PoseError> {
        let projectors: Vec<Matrix3<f64>> = points
            .iter()
            .map(|c| {
                let v = Vector3::new(c.image.x, c.image.y, 1.0);
                v * v.transpose() / v.norm_squared()
            })
            .collect();
        let n = points.len() as f64;
        let mean = projectors.iter().sum::<Matrix3<f64>>() / n;
        let t_factor = (Matrix3::identity() - mean)
            .try_inverse()
            .ok_or(PoseError::Degenerate("all points on one line of sight"))?
            / n;
        Ok(Self {
            projectors,
            t_factor,
        })
    }

    /// The optimal translation for rotation `r`.
    fn translation(&self, r: &UnitQuaternion<f64>, points: &[Correspondence]) -> Vector3<f64> {
        let sum: Vector3<f64> = self
            .projectors
            .iter()
            .zip(points)
            .map(|(f, c)| (f - Matrix3::identity()) * (r * c.object.coords))
            .sum();
        self.t_factor * sum
    }

    fn object_error(
        &self,
        r: &UnitQuaternion<f64>,
        t: &Vector3<f64>,
        points: &[Correspondence],
    ) -> f64 {
        self.projectors
            .iter()
            .zip(points)
            .map(|(f, c)| ((Matrix3::identity() - f) * (r * c.object.coords + t)).norm_squared())
            .sum()
    }

    /// Refine from rotation `r` (at most 20 iterations, to a relative
    /// change of 1e-8: the image-space polish finishes the job); `None` if
    /// the result puts a point behind the camera.
    fn refine(
        &self,
        mut r: UnitQuaternion<f64>,
        points: &[Correspondence],
    ) -> Option<(Isometry3<f64>, f64)> {
        let mut t = self.translation(&r, points);
        let mut error = self.object_error(&r, &t, points);
        let n = points.len() as f64;
        let p_mean = points.iter().map(|c| c.object.coords).sum::<Vector3<f64>>() / n;
        for _ in 0..20 {
            let q: Vec<Vector3<f64>> = self
                .projectors
                .iter()
                .zip(points)
                .map(|(f, c)| f * (r * c.object.coords + t))
                .collect();
            let q_mean = q.iter().sum::<Vector3<f64>>() / n;
            let mut m = Matrix3::zeros();
            for (qi, c) in q.iter().zip(points) {
                m += (qi - q_mean) * (c.object.coords - p_mean).transpose();
            }
            let svd = m.svd(true, true);
            let (u, v_t) = (svd.u?, svd.v_t?);
            let mut fix = Matrix3::identity();
            fix[(2, 2)] = (u * v_t).determinant().signum();
            r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                u * fix * v_t,
            ));
            t = self.translation(&r, points);
            let next = self.object_error(&r, &t, points);
            let done = (error - next).abs() <= 1e-8 * error.max(1e-30);
            error = next;
            if done {
                break;
            }
        }
        let pose = Isometry3::from_parts(Translation3::from(t), r);
        points
            .iter()
            .all(|c| (pose * c.object).z > 1e-9)
            .then_some((pose, error))
    }
}

/// How to choose between the two solutions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// Below this [`Solutions::ambiguity`] the better fit wins outright.
    pub decisive_ratio: f64,
    /// Tilt difference (rad) of the two solutions' z axes from the table's
    /// normal beyond which the flatter one wins.
    pub tilt_margin: f64,
}

impl Default for Choice {
    fn default() -> Self {
        Self {
            decisive_ratio: 0.2,
            tilt_margin: 5f64.to_radians(),
        }
    }
}

/// Why a solution was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Chosen {
    /// Only one solution.
    Unique,
    /// The clearly better fit.
    Fit,
    /// The one lying flatter on the table.
    TablePlane,
    /// The one nearer the previous filtered pose.
    Previous,
    /// Still ambiguous: the better fit, by a small margin.
    FitAmbiguous,
}

/// Choose between the two solutions of a component's pose in the table
/// frame (`component_in_table = camera_in_table · solution`): the clearly
/// better fit; else the one whose z axis is nearer the table's normal (by
/// more than `tilt_margin`); else the one nearer `previous`; else the
/// better fit.
#[must_use]
pub fn choose(
    solutions: &Solutions,
    camera_in_table: &Isometry3<f64>,
    previous: Option<&Isometry3<f64>>,
    choice: &Choice,
) -> (Solution, Chosen) {
    let best = solutions.best;
    let Some(second) = solutions.second else {
        return (best, Chosen::Unique);
    };
    if solutions.ambiguity() < choice.decisive_ratio {
        return (best, Chosen::Fit);
    }
    let tilt = |s: &Solution| {
        let z = (camera_in_table * s.pose).rotation * Vector3::z();
        z.z.clamp(-1.0, 1.0).acos()
    };
    let (tb, ts) = (tilt(&best), tilt(&second));
    if (tb - ts).abs() > choice.tilt_margin {
        return if tb < ts {
            (best, Chosen::TablePlane)
        } else {
            (second, Chosen::TablePlane)
        };
    }
    if let Some(prev) = previous {
        let d = |s: &Solution| (camera_in_table * s.pose).rotation.angle_to(&prev.rotation);
        if (d(&best) - d(&second)).abs() > choice.tilt_margin {
            return if d(&best) <= d(&second) {
                (best, Chosen::Previous)
            } else {
                (second, Chosen::Previous)
            };
        }
    }
    (best, Chosen::FitAmbiguous)
}

/// Refine a component pose with roll and pitch fixed to the table's: the
/// component's z axis is the table's normal, and `(x, y, z, yaw)` minimise
/// the image-space error, from `start`'s position and yaw. With `height`
/// given (a part known to rest on the table, or on a part of known height)
/// z is fixed too and `(x, y, yaw)` are solved: a small tag's depth is its
/// weakest coordinate (a 2 cm tag at 1 m and f = 600 px is 12 px wide, so
/// 0.3 px of corner noise moves it about 2.5 cm along the line of sight).
/// `camera_in_table` maps camera to table coordinates; the points are in
/// the component's frame. Returns the component in the table frame and the
/// sum of squared image-space errors.
#[must_use]
pub fn on_table(
    points: &[Correspondence],
    camera_in_table: &Isometry3<f64>,
    start: &Isometry3<f64>,
    height: Option<f64>,
) -> Option<(Isometry3<f64>, f64)> {
    let table_in_camera = camera_in_table.inverse();
    let yaw = world_state::yaw_of(start);
    let t = start.translation.vector;
    let flat = |x: f64, y: f64, z: f64, yaw: f64| {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    };
    match height {
        Some(h) => {
            let (x, cost) = gauss_newton([t.x, t.y, yaw], |x, r| {
                image_residuals(points, &(table_in_camera * flat(x[0], x[1], h, x[2])), r)
            })?;
            Some((flat(x[0], x[1], h, x[2]), cost))
        }
        None => {
            let (x, cost) = gauss_newton([t.x, t.y, t.z, yaw], |x, r| {
                image_residuals(points, &(table_in_camera * flat(x[0], x[1], x[2], x[3])), r)
            })?;
            Some((flat(x[0], x[1], x[2], x[3]), cost))
        }
    }
}

/// Refine a pose by Gauss-Newton on the image-space error (6 degrees of
/// freedom): orthogonal iteration converges linearly, and this brings its
/// result to the image-space optimum in a few steps.
#[must_use]
pub fn polish(points: &[Correspondence], start: &Isometry3<f64>) -> Option<(Isometry3<f64>, f64)> {
    let pose_of = |x: &[f64; 6]| {
        Isometry3::from_parts(
            Translation3::new(x[0], x[1], x[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(x[3], x[4], x[5])),
        ) * start
    };
    let (x, cost) = gauss_newton([0.0; 6], |x, r| image_residuals(points, &pose_of(x), r))?;
    Some((pose_of(&x), cost))
}

/// Image-space residuals of a pose into `r`; false with a point behind
/// the camera.
fn image_residuals(
    points: &[Correspondence],
    object_in_camera: &Isometry3<f64>,
    r: &mut Vec<f64>,
) -> bool {
    r.clear();
    for c in points {
        let p = object_in_camera * c.object;
        if p.z <= 1e-9 {
            return false;
        }
        r.push(p.x / p.z - c.image.x);
        r.push(p.y / p.z - c.image.y);
    }
    true
}

/// Gauss-Newton with a forward-difference Jacobian and step halving, at
/// most 20 steps, on `N` parameters; `residuals` fills its buffer and
/// returns false where the parameters are invalid (a point behind the
/// camera). Returns the parameters and the sum of squared residuals.
fn gauss_newton<const N: usize>(
    x0: [f64; N],
    residuals: impl Fn(&[f64; N], &mut Vec<f64>) -> bool,
) -> Option<([f64; N], f64)> {
    let sq = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut x = x0;
    let mut r = Vec::new();
    if !residuals(&x, &mut r) {
        return None;
    }
    let mut cost = sq(&r);
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); N];
    let mut trial = Vec::new();
    for _ in 0..20 {
        for (k, col) in columns.iter_mut().enumerate() {
            let h = 1e-8 * x[k].abs().max(1.0);
            let mut xk = x;
            xk[k] += h;
            if !residuals(&xk, col) {
                return Some((x, cost));
            }
            for (c, b) in col.iter_mut().zip(&r) {
                *c = (*c - b) / h;
            }
        }
        let mut jtj = nalgebra::SMatrix::<f64, N, N>::zeros();
        let mut jtr = nalgebra::SVector::<f64, N>::zeros();
        for i in 0..N {
            jtr[i] = columns[i].iter().zip(&r).map(|(a, b)| a * b).sum();
            for j in i..N {
                let v: f64 = columns[i].iter().zip(&columns[j]).map(|(a, b)| a * b).sum();
                jtj[(i, j)] = v;
                jtj[(j, i)] = v;
            }
        }
        let Some(step) = jtj.cholesky().map(|c| c.solve(&jtr)) else {
            break;
        };
        let mut scale = 1.0;
        let mut improved = None;
        for _ in 0..8 {
            let mut next = x;
            for (n, d) in next.iter_mut().zip(step.iter()) {
                *n -= scale * d;
            }
            if residuals(&next, &mut trial) {
                let cn = sq(&trial);
                if cn <= cost {
                    improved = Some((next, cn));
                    break;
                }
            }
            scale /= 2.0;
        }
        let Some((next, cn)) = improved else {
            break;
        };
        let converged = cost - cn <= 1e-10 * cost.max(1e-300);
        x = next;
        std::mem::swap(&mut r, &mut trial);
        cost = cn;
        if converged {
            break;
        }
    }
    Some((x, cost))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(pose: &Isometry3<f64>, object: &[Point3<f64>]) -> Vec<Correspondence> {
        object
            .iter()
            .map(|p| {
                let c = pose * p;
                Correspondence {
                    object: *p,
                    image: Vector2::new(c.x / c.z, c.y / c.z),
                }
            })
            .collect()
    }

    fn looking_at(x: f64, y: f64, z: f64, tilt: f64, yaw: f64) -> Isometry3<f64> {
        // A tag facing the camera (its z towards the camera: camera z is
        // forward, so tag z ≈ −camera z), tilted about its x and turned.
        let face = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            face * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    }

    #[test]
    fn an_exact_tag_gives_its_pose_back_and_the_mirror_solution_second() {
        for (x, y, z, tilt, yaw) in [
            (0.0, 0.0, 1.0, 0.3, 0.2),
            (0.2, -0.1, 0.8, -0.5, 2.0),
            (-0.3, 0.2, 1.4, 0.1, -1.0),
        ] {
            let truth = looking_at(x, y, z, tilt, yaw);
            let pts = seen(&truth, &tag_corners(0.05));
            let s = solve(&pts, &[]).expect("pose");
            assert!(
                (s.best.pose.translation.vector - truth.translation.vector).norm() < 1e-9,
                "{:?}",
                s.best.pose
            );
            assert!(s.best.pose.rotation.angle_to(&truth.rotation) < 1e-7);
            assert!(s.best.image_error < 1e-18);
            let second = s.second.expect("the planar ambiguity's other minimum");
            assert!(second.image_error > s.best.image_error);
            assert!(second.pose.rotation.angle_to(&truth.rotation) > 0.05);
        }
    }

    #[test]
    fn a_frontal_small_tag_is_ambiguous_and_the_table_prior_picks() {
        // A 2 cm tag 1 m below a downward camera, tilted 4°, corners with a
        // 0.3 px (at f = 600) bias: the two solutions fit about equally.
        let camera_in_table = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let truth_in_table = Isometry3::translation(0.1, 0.05, 0.0);
        let truth = camera_in_table.inverse() * truth_in_table;
        let mut pts = seen(&truth, &tag_corners(0.02));
        let noise = [0.3, -0.2, 0.25, -0.3, -0.1, 0.2, 0.3, 0.1];
        for (k, c) in pts.iter_mut().enumerate() {
            c.image += Vector2::new(noise[2 * k], noise[2 * k + 1]) / 600.0;
        }
        let s = solve(&pts, &[]).expect("pose");
        assert!(s.second.is_some());
        let (chosen, why) = choose(&s, &camera_in_table, None, &Choice::default());
        let tilt = ((camera_in_table * chosen.pose).rotation * Vector3::z())
            .z
            .acos();
        let other = if chosen == s.best {
            s.second.expect("second")
        } else {
            s.best
        };
        let other_tilt = ((camera_in_table * other.pose).rotation * Vector3::z())
            .z
            .acos();
        assert!(tilt <= other_tilt, "{why:?}: {tilt} vs {other_tilt}");
        // On the table the yaw is right whatever the tilt did.
        let (flat, _) = on_table(
            &pts,
            &camera_in_table,
            &(camera_in_table * chosen.pose),
            None,
        )
        .expect("on table");
        assert!(flat.rotation.angle_to(&truth_in_table.rotation) < 0.02);
        let e = flat.translation.vector - truth_in_table.translation.vector;
        assert!(e.xy().norm() < 0.005 && e.z.abs() < 0.05, "{e:?}");
        // Resting on the table (known height) the depth error goes, and
        // with it most of the position error.
        let (rest, _) = on_table(
            &pts,
            &camera_in_table,
            &(camera_in_table * chosen.pose),
            Some(0.0),
        )
        .expect("on table");
        let e = rest.translation.vector - truth_in_table.translation.vector;
        assert!(e.norm() < 0.0005, "{e:?}");
        assert!(rest.rotation.angle_to(&truth_in_table.rotation) < 0.02);
    }

    #[test]
    fn a_bundle_of_tags_on_two_faces_solves_from_seeds() {
        let truth = looking_at(0.05, 0.02, 0.9, 0.4, 0.7);
        let mut object: Vec<Point3<f64>> = tag_corners(0.03).to_vec();
        let side = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, -0.02),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5),
        );
        object.extend(tag_corners(0.03).iter().map(|p| side * p));
        let pts = seen(&truth, &object);
        assert!(solve(&pts, &[]).is_err(), "non-planar without a seed");
        let seed = truth * Isometry3::rotation(Vector3::new(0.1, -0.05, 0.08));
        let s = solve(&pts, &[seed]).expect("pose");
        assert!((s.best.pose.translation.vector - truth.translation.vector).norm() < 1e-8);
    }

    #[test]
    fn bad_points_are_errors() {
        let p = Correspondence {
            object: Point3::origin(),
            image: Vector2::zeros(),
        };
        assert!(solve(&[p; 3], &[]).is_err());
        let mut four = [p; 4];
        four[0].image.x = f64::NAN;
        assert!(solve(&four, &[]).is_err());
        assert!(solve(&[p; 4], &[]).is_err(), "coincident points");
    }
}
