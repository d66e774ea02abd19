//! Fitting the third-view camera from end-effector positions and pointed pixels (RANSAC DLT + refinement).
//!
//! For rigs without a calibration and with a noisy pointer: a pointing method (the ONNX pointer
//! or imported points) is run on a subset of frames; each pointed pixel and the end effector's
//! position in the base frame at that frame form a 2-D/3-D correspondence. One 3x4 projection
//! is fitted to all of them (the camera is fixed for the dataset):
//!
//! 1. RANSAC over minimal 6-point samples of the normalised DLT (Hartley's normalisation,
//!    the null vector from nalgebra's SVD), scored by truncated squared reprojection error
//!    (MSAC); the best model is re-estimated on its inliers.
//! 2. RQ decomposition of the projection into intrinsics (fx, fy, cx, cy; skew dropped) and
//!    `base_from_camera`, then Levenberg-Marquardt on the inliers' reprojection error over
//!    those 10 parameters; inliers are recomputed and refined once more.
//! 3. A per-episode check: an episode whose pointed pixels mostly disagree with the fitted
//!    camera keeps the method's raw points (and is reported), the rest are projected.
//!
//! A fit whose inlier ratio is below [`FitOptions::min_inlier_ratio`] is poor: every episode
//! then keeps the raw points and no camera is reported.

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::{DMatrix, Matrix3, Matrix3x4, Rotation3, UnitQuaternion, Vector3, Vector4};
use rayon::prelude::*;
use serde::Serialize;
use tracekit_schema::{
    Camera, CameraMeta, DatasetReader, ImageFlip, Pose, Step, StepProjection, format,
};

use crate::error::{Error, Result};
use crate::method::{EpisodeInput, FramePoint, PointMethod};

/// Options of the camera fit.
#[derive(Clone, Debug, Serialize)]
pub struct FitOptions {
    /// Frames (over the whole dataset) the inner method points at; spread evenly over
    /// episodes, at least `min_frames_per_episode` each. 0 = every frame. Methods that need no
    /// images (imported points) are always asked for every frame.
    pub frames: usize,
    pub min_frames_per_episode: usize,
    /// A correspondence is an inlier when it reprojects within this many pixels.
    pub inlier_px: f64,
    pub iterations: usize,
    pub seed: u64,
    /// Below this inlier ratio the fit is poor and raw points are kept everywhere.
    pub min_inlier_ratio: f64,
    /// An episode (with at least 5 pointed frames) whose inlier ratio is below this keeps its
    /// raw points.
    pub min_episode_inlier_ratio: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions::new()
    }
}

impl FitOptions {
    pub fn new() -> FitOptions {
        FitOptions {
            frames: 400,
            min_frames_per_episode: 8,
            inlier_px: 4.0,
            iterations: 2000,
            seed: 0,
            min_inlier_ratio: 0.5,
            min_episode_inlier_ratio: 0.5,
        }
    }
    pub fn frames(mut self, frames: usize) -> Self {
        self.frames = frames;
        self
    }
    pub fn inlier_px(mut self, px: f64) -> Self {
        self.inlier_px = px;
        self
    }
    pub fn iterations(mut self, n: usize) -> Self {
        self.iterations = n.max(1);
        self
    }
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    pub fn min_inlier_ratio(mut self, r: f64) -> Self {
        self.min_inlier_ratio = r;
        self
    }
}

// ---------------------------------------------------------------------------------------------
// The geometric fit

/// A camera fitted to correspondences, with its residuals.
#[derive(Clone, Debug)]
pub struct CameraFit {
    pub camera: Camera,
    /// Per correspondence: reprojection error in pixels (infinite when behind the camera).
    pub residuals_px: Vec<f64>,
    pub inliers: Vec<bool>,
    pub inlier_ratio: f64,
    /// Root mean square reprojection error of the inliers.
    pub rmse_px: f64,
    /// Median reprojection error of all correspondences.
    pub median_px: f64,
}

/// Deterministic splitmix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Similarity that moves the points' centroid to 0 and their mean distance to sqrt(dim).
fn normaliser2(px: &[[f64; 2]]) -> Matrix3<f64> {
    let n = px.len() as f64;
    let (mx, my) = px.iter().fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
    let (mx, my) = (mx / n, my / n);
    let d = px
        .iter()
        .map(|p| ((p[0] - mx).powi(2) + (p[1] - my).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    let s = if d > 1e-12 { 2f64.sqrt() / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
}

fn normaliser3(pts: &[Vector3<f64>]) -> nalgebra::Matrix4<f64> {
    let n = pts.len() as f64;
    let m = pts.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let d = pts.iter().map(|p| (p - m).norm()).sum::<f64>() / n;
    let s = if d > 1e-12 { 3f64.sqrt() / d } else { 1.0 };
    let mut t = nalgebra::Matrix4::identity() * s;
    t[(3, 3)] = 1.0;
    t[(0, 3)] = -s * m.x;
    t[(1, 3)] = -s * m.y;
    t[(2, 3)] = -s * m.z;
    t
}

/// The normalised DLT: the 3x4 projection minimising the algebraic error, or None when the
/// points are degenerate.
pub fn dlt(pts: &[Vector3<f64>], px: &[[f64; 2]]) -> Option<Matrix3x4<f64>> {
    if pts.len() < 6 || pts.len() != px.len() {
        return None;
    }
    let t2 = normaliser2(px);
    let t3 = normaliser3(pts);
    let mut a = DMatrix::<f64>::zeros(2 * pts.len().max(6), 12);
    for (i, (p, q)) in pts.iter().zip(px).enumerate() {
        let x = t3 * Vector4::new(p.x, p.y, p.z, 1.0);
        let u = t2 * Vector3::new(q[0], q[1], 1.0);
        for k in 0..4 {
            a[(2 * i, 4 + k)] = -x[k];
            a[(2 * i, 8 + k)] = u.y * x[k];
            a[(2 * i + 1, k)] = x[k];
            a[(2 * i + 1, 8 + k)] = -u.x * x[k];
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t?;
    let (min_i, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let row = v_t.row(min_i);
    let pn = Matrix3x4::from_fn(|r, c| row[4 * r + c]);
    let t2_inv = t2.try_inverse()?;
    let p = t2_inv * pn * t3;
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// Reprojection error of one point under P (infinite when behind the camera).
fn reproj(p: &Matrix3x4<f64>, x: &Vector3<f64>, q: &[f64; 2]) -> f64 {
    let h = p * Vector4::new(x.x, x.y, x.z, 1.0);
    if h.z.abs() < 1e-12 {
        return f64::INFINITY;
    }
    ((h.x / h.z - q[0]).powi(2) + (h.y / h.z - q[1]).powi(2)).sqrt()
}

/// P = K [R | t] with K upper triangular with a positive diagonal and R a rotation; None when
/// the points lie behind such a camera (a mirrored image).
fn decompose(
    p: &Matrix3x4<f64>,
    pts: &[Vector3<f64>],
) -> Option<(Matrix3<f64>, Matrix3<f64>, Vector3<f64>)> {
    let mut p = *p;
    let m = p.fixed_view::<3, 3>(0, 0).into_owned();
    if m.determinant() < 0.0 {
        p = -p;
    }
    let m = p.fixed_view::<3, 3>(0, 0).into_owned();
    // RQ via QR of the row-reversed transpose.
    let flip = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (flip * m).transpose().qr();
    let (q, r) = (qr.q(), qr.r());
    let mut k = flip * r.transpose() * flip;
    let mut rot = flip * q.transpose();
    let d = Matrix3::from_diagonal(&Vector3::new(
        k[(0, 0)].signum(),
        k[(1, 1)].signum(),
        k[(2, 2)].signum(),
    ));
    k *= d;
    rot = d * rot;
    if rot.determinant() < 0.0 {
        return None;
    }
    let t = k.try_inverse()? * p.column(3);
    let scale = k[(2, 2)];
    if scale.abs() < 1e-15 {
        return None;
    }
    k /= scale;
    // Points must be in front of the camera.
    let front = pts.iter().filter(|x| (rot * *x + t).z > 0.0).count();
    (2 * front > pts.len()).then_some((k, rot, t))
}

/// Camera parameters refined by Levenberg-Marquardt: fx, fy, cx, cy, rotation vector, t.
type Params = [f64; 10];

fn params_project(prm: &Params, x: &Vector3<f64>) -> Option<[f64; 2]> {
    let rot = Rotation3::from_scaled_axis(Vector3::new(prm[4], prm[5], prm[6]));
    let c = rot * x + Vector3::new(prm[7], prm[8], prm[9]);
    if c.z <= 1e-9 {
        return None;
    }
    Some([prm[0] * c.x / c.z + prm[2], prm[1] * c.y / c.z + prm[3]])
}

fn residuals(prm: &Params, pts: &[Vector3<f64>], px: &[[f64; 2]], out: &mut [f64]) {
    for (i, (x, q)) in pts.iter().zip(px).enumerate() {
        let (ex, ey) = match params_project(prm, x) {
            Some(p) => (p[0] - q[0], p[1] - q[1]),
            None => (1e6, 1e6),
        };
        out[2 * i] = ex;
        out[2 * i + 1] = ey;
    }
}

fn levenberg_marquardt(mut prm: Params, pts: &[Vector3<f64>], px: &[[f64; 2]]) -> Params {
    let n = 2 * pts.len();
    let mut r = vec![0.0; n];
    let mut r2 = vec![0.0; n];
    residuals(&prm, pts, px, &mut r);
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    let mut jac = DMatrix::<f64>::zeros(n, 10);
    for _ in 0..100 {
        for j in 0..10 {
            let h = 1e-6 * prm[j].abs().max(1e-3);
            let mut a = prm;
            let mut b = prm;
            a[j] += h;
            b[j] -= h;
            residuals(&a, pts, px, &mut r2);
            let ra = r2.clone();
            residuals(&b, pts, px, &mut r2);
            for i in 0..n {
                jac[(i, j)] = (ra[i] - r2[i]) / (2.0 * h);
            }
        }
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let rv = nalgebra::DVector::from_column_slice(&r);
        let g = &jt * rv;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for d in 0..10 {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let mut cand = prm;
            for d in 0..10 {
                cand[d] += step[d];
            }
            residuals(&cand, pts, px, &mut r2);
            let c2: f64 = r2.iter().map(|v| v * v).sum();
            if c2 < cost {
                let rel = (cost - c2) / cost.max(1e-300);
                prm = cand;
                std::mem::swap(&mut r, &mut r2);
                cost = c2;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if rel < 1e-12 {
                    return prm;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    prm
}

fn params_from(k: &Matrix3<f64>, rot: &Matrix3<f64>, t: &Vector3<f64>) -> Params {
    let rv = Rotation3::from_matrix(rot).scaled_axis();
    [
        k[(0, 0)],
        k[(1, 1)],
        k[(0, 2)],
        k[(1, 2)],
        rv.x,
        rv.y,
        rv.z,
        t.x,
        t.y,
        t.z,
    ]
}

fn camera_from(prm: &Params, width: u32, height: u32, flip: ImageFlip) -> Camera {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(prm[4], prm[5], prm[6]));
    let camera_from_base = Pose::new(Vector3::new(prm[7], prm[8], prm[9]), rot);
    Camera::pinhole(width, height, prm[0], prm[1], prm[2], prm[3])
        .with_base_from_camera(camera_from_base.inverse())
        .with_flip(flip)
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

fn flip_px(q: &[f64; 2], flip: ImageFlip, w: u32, h: u32) -> [f64; 2] {
    let (w, h) = (f64::from(w) - 1.0, f64::from(h) - 1.0);
    match flip {
        ImageFlip::None => *q,
        ImageFlip::Vertical => [q[0], h - q[1]],
        ImageFlip::Horizontal => [w - q[0], q[1]],
        ImageFlip::Both => [w - q[0], h - q[1]],
    }
}

/// Fit a camera of the given image size to base-frame points and their stored-image pixels.
/// A mirrored image (no proper rotation explains the points) is fitted as a flipped camera.
pub fn fit_camera(
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    width: u32,
    height: u32,
    opts: &FitOptions,
) -> Result<CameraFit, String> {
    if pts.len() != px.len() {
        return Err("points and pixels differ in number".into());
    }
    if pts.len() < 12 {
        return Err(format!(
            "{} correspondences; at least 12 pointed frames are needed",
            pts.len()
        ));
    }
    // Degenerate geometry: the end effector must move in all three directions.
    let n = pts.len() as f64;
    let mean = pts.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let cov = pts.iter().fold(Matrix3::zeros(), |a, p| {
        a + (p - mean) * (p - mean).transpose()
    }) / n;
    let eig = cov.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if hi <= 0.0 || (lo / hi).sqrt() < 1e-3 {
        return Err(
            "the end-effector positions are (nearly) collinear or coplanar; a camera cannot be fitted"
                .into(),
        );
    }
    let mut best: Option<CameraFit> = None;
    for flip in [ImageFlip::None, ImageFlip::Vertical] {
        let q: Vec<[f64; 2]> = px.iter().map(|p| flip_px(p, flip, width, height)).collect();
        if let Some(fit) = fit_oriented(pts, &q, width, height, flip, opts) {
            let better = best
                .as_ref()
                .is_none_or(|b| fit.inlier_ratio > b.inlier_ratio + 1e-9);
            best = Some(match best {
                Some(b) if !better => b,
                _ => fit,
            });
            if best.as_ref().is_some_and(|b| b.inlier_ratio > 0.5) {
                break;
            }
        }
    }
    let mut fit =
        best.ok_or_else(|| "no camera explains the points (RANSAC found no model)".to_string())?;
    // Residuals against the pixels as given (stored image).
    for (i, (x, q)) in pts.iter().zip(px).enumerate() {
        fit.residuals_px[i] = match fit.camera.project(x) {
            Some(p) => ((p.x - q[0]).powi(2) + (p.y - q[1]).powi(2)).sqrt(),
            None => f64::INFINITY,
        };
    }
    Ok(fit)
}

fn fit_oriented(
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    width: u32,
    height: u32,
    flip: ImageFlip,
    opts: &FitOptions,
) -> Option<CameraFit> {
    let n = pts.len();
    let thr = opts.inlier_px;
    let mut rng = Rng(opts.seed ^ 0x5EED_CAFE);
    let mut best: Option<(f64, Matrix3x4<f64>)> = None;
    let mut iterations = opts.iterations;
    let mut it = 0;
    let mut sample_p = Vec::with_capacity(6);
    let mut sample_q = Vec::with_capacity(6);
    while it < iterations {
        it += 1;
        let mut idx = [0usize; 6];
        let mut k = 0;
        while k < 6 {
            let c = rng.below(n);
            if !idx[..k].contains(&c) {
                idx[k] = c;
                k += 1;
            }
        }
        sample_p.clear();
        sample_q.clear();
        for &i in &idx {
            sample_p.push(pts[i]);
            sample_q.push(px[i]);
        }
        let Some(p) = dlt(&sample_p, &sample_q) else {
            continue;
        };
        let mut score = 0.0;
        let mut inl = 0usize;
        for (x, q) in pts.iter().zip(px) {
            let e = reproj(&p, x, q);
            if e < thr {
                inl += 1;
                score += e * e;
            } else {
                score += thr * thr;
            }
        }
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            best = Some((score, p));
            // Adaptive stopping at 99.9 % confidence of an all-inlier sample.
            let w = inl as f64 / n as f64;
            let denom = (1.0 - w.powi(6)).max(1e-12).ln();
            if denom < 0.0 {
                let need = ((1.0f64 - 0.999).ln() / denom).ceil();
                if need.is_finite() {
                    iterations = iterations.min((need as usize).max(50));
                }
            }
        }
    }
    let (_, mut p) = best?;
    // Re-estimate on the inliers, twice (the inlier set grows as the model improves).
    for _ in 0..2 {
        let inl: Vec<usize> = (0..n)
            .filter(|&i| reproj(&p, &pts[i], &px[i]) < thr)
            .collect();
        let ip: Vec<Vector3<f64>> = inl.iter().map(|&i| pts[i]).collect();
        let iq: Vec<[f64; 2]> = inl.iter().map(|&i| px[i]).collect();
        if let Some(p2) = dlt(&ip, &iq) {
            p = p2;
        }
    }
    let inl: Vec<usize> = (0..n)
        .filter(|&i| reproj(&p, &pts[i], &px[i]) < thr)
        .collect();
    let ip: Vec<Vector3<f64>> = inl.iter().map(|&i| pts[i]).collect();
    let (k, rot, t) = decompose(&p, &ip)?;
    let mut prm = params_from(&k, &rot, &t);
    let mut inliers = vec![false; n];
    let mut thr = thr;
    for round in 0..3 {
        if round == 1 {
            // Widen the inlier band to 3 sigma of the pointer's noise as measured: the median
            // of a 2-D Gaussian's residual norm is 1.1774 sigma (residuals within a wide
            // window, where the rare gross outlier hardly moves the median).
            let mut near: Vec<f64> = (0..n)
                .filter_map(|i| {
                    params_project(&prm, &pts[i])
                        .map(|q| ((q[0] - px[i][0]).powi(2) + (q[1] - px[i][1]).powi(2)).sqrt())
                })
                .filter(|r| *r < 3.0 * opts.inlier_px)
                .collect();
            let sigma = median(&mut near) / 1.1774;
            if sigma.is_finite() {
                thr = (3.0 * sigma).clamp(opts.inlier_px, 3.0 * opts.inlier_px);
            }
        }
        let inl: Vec<usize> = (0..n)
            .filter(|&i| {
                params_project(&prm, &pts[i]).is_some_and(|q| {
                    ((q[0] - px[i][0]).powi(2) + (q[1] - px[i][1]).powi(2)).sqrt() < thr
                })
            })
            .collect();
        if inl.len() < 6 {
            return None;
        }
        let ip: Vec<Vector3<f64>> = inl.iter().map(|&i| pts[i]).collect();
        let iq: Vec<[f64; 2]> = inl.iter().map(|&i| px[i]).collect();
        prm = levenberg_marquardt(prm, &ip, &iq);
        inliers = vec![false; n];
        for i in inl {
            inliers[i] = true;
        }
    }
    let camera = camera_from(&prm, width, height, flip);
    let residuals_px: Vec<f64> = pts
        .iter()
        .zip(px)
        .map(|(x, q)| match params_project(&prm, x) {
            Some(p) => ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt(),
            None => f64::INFINITY,
        })
        .collect();
    for (i, r) in residuals_px.iter().enumerate() {
        inliers[i] = *r < thr;
    }
    let count = inliers.iter().filter(|b| **b).count();
    let rmse_px = (residuals_px
        .iter()
        .zip(&inliers)
        .filter(|(_, b)| **b)
        .map(|(r, _)| r * r)
        .sum::<f64>()
        / count.max(1) as f64)
        .sqrt();
    let mut all = residuals_px.clone();
    Some(CameraFit {
        camera,
        median_px: median(&mut all),
        residuals_px,
        inliers,
        inlier_ratio: count as f64 / n as f64,
        rmse_px,
    })
}

// ---------------------------------------------------------------------------------------------
// The method

/// Per-episode outcome of the check.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeCheck {
    pub episode: i64,
    /// Frames pointed at during the fit, and how many had a point.
    pub frames: usize,
    pub pointed: usize,
    pub inlier_ratio: f64,
    pub median_px: f64,
    /// The episode keeps the inner method's raw points.
    pub fallback: bool,
}

/// What the fit found, for the summary and `annotation.json`.
#[derive(Clone, Debug, Serialize)]
pub struct FitReport {
    pub camera_name: String,
    pub correspondences: usize,
    pub inliers: usize,
    pub inlier_ratio: f64,
    pub rmse_px: f64,
    pub median_px: f64,
    /// The fit was good enough to project every (checked) episode.
    pub good: bool,
    pub episodes: Vec<EpisodeCheck>,
    pub fit_secs: f64,
    /// How long the inner method took on the fit frames.
    pub pointing_secs: f64,
}

/// Gripper pixels from a camera fitted to another method's points.
pub struct FitMethod {
    inner_name: String,
    camera: Option<Camera>,
    report: FitReport,
    options: FitOptions,
    /// Raw points of episodes that fall back: episode -> (frame_index -> point).
    fallback: BTreeMap<i64, BTreeMap<i64, FramePoint>>,
}

struct Sampled {
    episode: i64,
    frames: usize,
    /// (position in base, pointed pixel) for frames with a point.
    pairs: Vec<(Vector3<f64>, [f64; 2])>,
}

fn frame_indices(reader: &DatasetReader, episode: i64, len: usize) -> Result<Vec<i64>> {
    use arrow::array::{Array, Int64Array};
    let mut out = Vec::with_capacity(len);
    for batch in reader.read_batches(episode, Some(&[format::FRAME_INDEX]))? {
        if let Some(col) = batch
            .column_by_name(format::FRAME_INDEX)
            .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
        {
            out.extend((0..col.len()).map(|i| col.value(i)));
        }
    }
    if out.len() != len {
        // Steps are stored in frame order; fall back to their positions.
        out = (0..len as i64).collect();
    }
    Ok(out)
}

fn position(step: &Step, episode: i64, frame: i64) -> Result<Vector3<f64>> {
    let s = &step.state;
    let p = Vector3::new(f64::from(s[0]), f64::from(s[1]), f64::from(s[2]));
    if p.iter().all(|v| v.is_finite()) {
        Ok(p)
    } else {
        Err(Error::BadState {
            episode,
            frame,
            message: "the end-effector position is not finite".into(),
        })
    }
}

fn third_view(reader: &DatasetReader) -> Result<(CameraMeta, usize)> {
    let meta = reader.meta();
    let cam = meta.third_view().ok_or_else(|| Error::NoCamera {
        dataset: reader.dir().to_path_buf(),
        message: "no camera of role third_view to fit".into(),
    })?;
    let index = meta
        .cameras
        .iter()
        .position(|c| c.name == cam.name)
        .unwrap_or(0);
    Ok((cam.clone(), index))
}

impl FitMethod {
    /// Point with `inner` at a subset of frames, fit the third-view camera, check every
    /// episode, and compute the raw points of episodes that fall back.
    pub fn prepare(
        reader: &DatasetReader,
        inner: &dyn PointMethod,
        opts: &FitOptions,
    ) -> Result<FitMethod> {
        let (camera, camera_index) = third_view(reader)?;
        let projection = if inner.needs_images() {
            StepProjection::cameras(&[camera.name.as_str()])
        } else {
            StepProjection::without_images()
        };
        let records = reader.episodes();
        let total: usize = records.iter().map(|r| r.length.max(0) as usize).sum();
        let want = if opts.frames == 0 || !inner.needs_images() {
            usize::MAX
        } else {
            opts.frames
        };
        let fit_err = |message: String| Error::Fit {
            camera: camera.name.clone(),
            message,
        };
        let t_point = Instant::now();
        let sampled: Vec<Sampled> = records
            .par_iter()
            .map(|record| -> Result<Sampled> {
                let steps = reader.read_steps(record.episode_index, &projection)?;
                let len = steps.len();
                let frames = frame_indices(reader, record.episode_index, len)?;
                let share = if want == usize::MAX {
                    len
                } else {
                    ((want as f64 * len as f64 / total.max(1) as f64).round() as usize)
                        .max(opts.min_frames_per_episode)
                        .min(len)
                };
                let picks: Vec<usize> = if share >= len {
                    (0..len).collect()
                } else {
                    (0..share)
                        .map(|k| k * (len - 1) / (share - 1).max(1))
                        .collect()
                };
                let sub_steps: Vec<Step> = picks.iter().map(|&i| steps[i].clone()).collect();
                let sub_frames: Vec<i64> = picks.iter().map(|&i| frames[i]).collect();
                let input = EpisodeInput {
                    record,
                    camera: &camera,
                    camera_index,
                    steps: &sub_steps,
                    frame_indices: &sub_frames,
                };
                let points = inner.points(&input)?;
                if points.len() != sub_steps.len() {
                    return Err(Error::Method {
                        method: inner.name().to_string(),
                        episode: record.episode_index,
                        message: format!("{} points for {} frames", points.len(), sub_steps.len()),
                    });
                }
                let mut pairs = Vec::new();
                for ((step, frame), fp) in sub_steps.iter().zip(&sub_frames).zip(&points) {
                    if let Some(q) = fp.point_px
                        && q.iter().all(|v| v.is_finite())
                    {
                        pairs.push((position(step, record.episode_index, *frame)?, q));
                    }
                }
                Ok(Sampled {
                    episode: record.episode_index,
                    frames: sub_steps.len(),
                    pairs,
                })
            })
            .collect::<Result<_>>()?;
        let pointing_secs = t_point.elapsed().as_secs_f64();

        let t_fit = Instant::now();
        let pts: Vec<Vector3<f64>> = sampled
            .iter()
            .flat_map(|s| s.pairs.iter().map(|p| p.0))
            .collect();
        let px: Vec<[f64; 2]> = sampled
            .iter()
            .flat_map(|s| s.pairs.iter().map(|p| p.1))
            .collect();
        let fit = fit_camera(&pts, &px, camera.width, camera.height, opts).map_err(fit_err)?;
        let fit_secs = t_fit.elapsed().as_secs_f64();
        let good = fit.inlier_ratio >= opts.min_inlier_ratio;
        let mut offset = 0;
        let mut episodes = Vec::with_capacity(sampled.len());
        for s in &sampled {
            let n = s.pairs.len();
            let res = &fit.residuals_px[offset..offset + n];
            let inl = fit.inliers[offset..offset + n]
                .iter()
                .filter(|b| **b)
                .count();
            offset += n;
            let ratio = if n > 0 {
                inl as f64 / n as f64
            } else {
                f64::NAN
            };
            let mut r = res.to_vec();
            let fallback = !good || (n >= 5 && ratio < opts.min_episode_inlier_ratio);
            episodes.push(EpisodeCheck {
                episode: s.episode,
                frames: s.frames,
                pointed: n,
                inlier_ratio: ratio,
                median_px: median(&mut r),
                fallback,
            });
        }
        if good {
            tracing::info!(
                camera = %camera.name,
                inlier_ratio = fit.inlier_ratio,
                rmse_px = fit.rmse_px,
                "camera fitted"
            );
        } else {
            tracing::warn!(
                camera = %camera.name,
                inlier_ratio = fit.inlier_ratio,
                "the camera fit is poor; every episode keeps the raw points"
            );
        }
        // Raw points of the episodes that fall back (the full episode this time).
        let fallback_eps: Vec<i64> = episodes
            .iter()
            .filter(|e| e.fallback)
            .map(|e| e.episode)
            .collect();
        let fallback: BTreeMap<i64, BTreeMap<i64, FramePoint>> = fallback_eps
            .par_iter()
            .map(|&ep| -> Result<(i64, BTreeMap<i64, FramePoint>)> {
                let record = reader.episode(ep)?;
                let steps = reader.read_steps(ep, &projection)?;
                let frames = frame_indices(reader, ep, steps.len())?;
                let input = EpisodeInput {
                    record,
                    camera: &camera,
                    camera_index,
                    steps: &steps,
                    frame_indices: &frames,
                };
                let points = inner.points(&input)?;
                Ok((ep, frames.into_iter().zip(points).collect()))
            })
            .collect::<Result<_>>()?;
        if !fallback.is_empty() && good {
            tracing::warn!(episodes = ?fallback_eps, "episodes disagree with the fitted camera and keep the raw points");
        }
        let report = FitReport {
            camera_name: camera.name.clone(),
            correspondences: pts.len(),
            inliers: fit.inliers.iter().filter(|b| **b).count(),
            inlier_ratio: fit.inlier_ratio,
            rmse_px: fit.rmse_px,
            median_px: fit.median_px,
            good,
            episodes,
            fit_secs,
            pointing_secs,
        };
        Ok(FitMethod {
            inner_name: inner.name().to_string(),
            camera: good.then_some(fit.camera),
            report,
            options: opts.clone(),
            fallback,
        })
    }

    /// The fit's numbers and the per-episode check.
    pub fn report(&self) -> &FitReport {
        &self.report
    }

    /// The fitted camera (None when the fit was poor).
    pub fn camera(&self) -> Option<&Camera> {
        self.camera.as_ref()
    }
}

impl PointMethod for FitMethod {
    fn name(&self) -> &str {
        "fit"
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn points(&self, episode: &EpisodeInput<'_>) -> Result<Vec<FramePoint>> {
        let ep = episode.episode_index();
        if let Some(raw) = self.fallback.get(&ep) {
            return Ok(episode
                .frame_indices
                .iter()
                .map(|f| raw.get(f).copied().unwrap_or(FramePoint::missing()))
                .collect());
        }
        let Some(camera) = &self.camera else {
            return Err(Error::Fit {
                camera: self.report.camera_name.clone(),
                message: format!("episode {ep} was not part of the fit"),
            });
        };
        episode
            .steps
            .iter()
            .zip(episode.frame_indices)
            .map(|(step, &frame)| {
                let p = position(step, ep, frame)?;
                Ok(match camera.project(&p) {
                    Some(q) => FramePoint::found([q.x, q.y], 1.0),
                    None => FramePoint::missing(),
                })
            })
            .collect()
    }

    fn fitted_camera(&self) -> Option<Camera> {
        self.camera
    }

    fn info(&self) -> serde_json::Value {
        let r = &self.report;
        let round = |v: f64| (v * 1e6).round() / 1e6;
        serde_json::json!({
            "inner": self.inner_name,
            "options": self.options,
            "correspondences": r.correspondences,
            "inliers": r.inliers,
            "inlier_ratio": round(r.inlier_ratio),
            "rmse_px": round(r.rmse_px),
            "good": r.good,
            "fallback_episodes": r.episodes.iter().filter(|e| e.fallback).map(|e| e.episode).collect::<Vec<_>>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn true_camera() -> Camera {
        // Looking down at the table at an angle, as the synthetic third view does.
        let eye = Vector3::new(1.2, 0.0, 0.9);
        let target = Vector3::new(0.45, 0.0, 0.05);
        let z = (target - eye).normalize();
        let x = z.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        Camera::pinhole(320, 240, 260.0, 255.0, 161.0, 118.5)
            .with_base_from_camera(Pose::new(eye, UnitQuaternion::from_rotation_matrix(&rot)))
    }

    fn gauss(rng: &mut Rng) -> f64 {
        let u1 = (rng.next() as f64 + 1.0) / (u64::MAX as f64 + 2.0);
        let u2 = rng.next() as f64 / u64::MAX as f64;
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn scene(
        n: usize,
        noise: f64,
        outliers: f64,
        seed: u64,
    ) -> (Vec<Vector3<f64>>, Vec<[f64; 2]>, Camera) {
        let cam = true_camera();
        let mut rng = Rng(seed);
        let mut pts = Vec::new();
        let mut px = Vec::new();
        while pts.len() < n {
            let u = |r: &mut Rng| r.next() as f64 / u64::MAX as f64;
            let p = Vector3::new(
                0.25 + 0.45 * u(&mut rng),
                -0.3 + 0.6 * u(&mut rng),
                0.02 + 0.3 * u(&mut rng),
            );
            let Some(q) = cam.project(&p) else { continue };
            if !cam.contains(&q) {
                continue;
            }
            let q = if u(&mut rng) < outliers {
                [u(&mut rng) * 320.0, u(&mut rng) * 240.0]
            } else {
                [q.x + noise * gauss(&mut rng), q.y + noise * gauss(&mut rng)]
            };
            pts.push(p);
            px.push(q);
        }
        (pts, px, cam)
    }

    #[test]
    fn exact_dlt_recovers_the_camera() {
        let (pts, px, cam) = scene(30, 0.0, 0.0, 1);
        let fit = fit_camera(&pts, &px, 320, 240, &FitOptions::new()).unwrap();
        let k = fit.camera.intrinsics;
        assert!(
            (k.fx - 260.0).abs() < 1e-3 && (k.fy - 255.0).abs() < 1e-3,
            "{k:?}"
        );
        assert!(
            (k.cx - 161.0).abs() < 1e-3 && (k.cy - 118.5).abs() < 1e-3,
            "{k:?}"
        );
        let b = fit.camera.base_from_camera.unwrap();
        let t = cam.base_from_camera.unwrap();
        assert!((b.position - t.position).norm() < 1e-5);
        assert!(b.rotation.angle_to(&t.rotation) < 1e-6);
        assert!(fit.rmse_px < 1e-6);
    }

    #[test]
    fn noisy_points_with_outliers_project_within_a_pixel() {
        // 2 px Gaussian noise and 30 % gross outliers, as a poor pointer gives; several draws
        // so the bound is not a lucky seed.
        for seed in [7, 11, 23, 42, 101, 202, 303, 404] {
            let (pts, px, cam) = scene(800, 2.0, 0.3, seed);
            let fit = fit_camera(&pts, &px, 320, 240, &FitOptions::new()).unwrap();
            assert!(
                (0.55..0.8).contains(&fit.inlier_ratio),
                "{}",
                fit.inlier_ratio
            );
            // The fitted camera against ground truth at the frames' true positions, and on
            // fresh points spread over the same workspace. With 2 px noise on ~550 inliers
            // the estimation error is ~0.25 px typical; it grows towards the corners of the
            // workspace (extrapolation), hence the 95th percentile within 1 px and the worst
            // within 2 px.
            let mut at_frames: Vec<f64> = pts
                .iter()
                .map(|p| (cam.project(p).unwrap() - fit.camera.project(p).unwrap()).norm())
                .collect();
            let (fresh, _, _) = scene(500, 0.0, 0.0, seed + 1000);
            let mut errs: Vec<f64> = fresh
                .iter()
                .map(|p| (cam.project(p).unwrap() - fit.camera.project(p).unwrap()).norm())
                .collect();
            for (what, e) in [("frames", &mut at_frames), ("fresh points", &mut errs)] {
                let med = median(e);
                let p95 = e[e.len() * 95 / 100];
                let worst = e[e.len() - 1];
                assert!(
                    med < 0.5 && p95 < 1.0 && worst < 2.0,
                    "seed {seed}, {what}: median {med:.3}, p95 {p95:.3}, worst {worst:.3} px"
                );
            }
        }
    }

    #[test]
    fn mirrored_image_is_fitted_as_flipped() {
        let (pts, px, cam) = scene(60, 0.5, 0.0, 3);
        let flipped: Vec<[f64; 2]> = px.iter().map(|q| [q[0], 239.0 - q[1]]).collect();
        let fit = fit_camera(&pts, &flipped, 320, 240, &FitOptions::new()).unwrap();
        assert_eq!(fit.camera.flip, ImageFlip::Vertical);
        let p = Vector3::new(0.5, 0.1, 0.1);
        let a = cam.project(&p).unwrap();
        let b = fit.camera.project(&p).unwrap();
        assert!(
            (a.x - b.x).abs() < 1.0 && (239.0 - a.y - b.y).abs() < 1.0,
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn degenerate_and_too_few_points_are_errors() {
        let (pts, px, _) = scene(8, 0.0, 0.0, 1);
        assert!(
            fit_camera(&pts, &px, 320, 240, &FitOptions::new())
                .unwrap_err()
                .contains("12")
        );
        let flat: Vec<Vector3<f64>> = (0..40)
            .map(|i| Vector3::new(0.3 + 0.01 * i as f64, 0.1 * (i % 5) as f64, 0.1))
            .collect();
        let px: Vec<[f64; 2]> = flat.iter().map(|_| [10.0, 10.0]).collect();
        assert!(
            fit_camera(&flat, &px, 320, 240, &FitOptions::new())
                .unwrap_err()
                .contains("coplanar")
        );
    }
}
