//! Fitting the third-view camera from end-effector positions and pointed pixels.
//!
//! For rigs without a full calibration and with a noisy pointer: a pointing method (the ONNX
//! pointer or imported points, e.g. Molmo's answers) gives pixels at some frames; each pixel and
//! the end effector's position in the base frame at that frame form a 2-D/3-D correspondence.
//! What is fitted depends on what the dataset already knows:
//!
//! - **Intrinsics known** (CameraInfo, LIBERO's MJCF camera, `--intrinsics FILE`): only the
//!   extrinsic `base_from_camera` (6 parameters). RANSAC over minimal three-point sets
//!   ([`crate::pnp::p3p`] on bearings with the distortion removed), scored by truncated squared
//!   reprojection error (MSAC), then Levenberg-Marquardt on the inliers' reprojection error
//!   through the full camera model (distortion and stored-image flip included). When the
//!   given focal length disagrees with the points (the refined focal length explains them
//!   clearly better), it is refined too ([`FitModel::ExtrinsicFocal`]).
//! - **Nothing known**: one 3x4 projection by RANSAC over minimal 6-point samples of the
//!   normalised DLT, RQ decomposition into fx, fy, cx, cy and the pose, then
//!   Levenberg-Marquardt over those 10 parameters ([`FitModel::Full`]).
//!
//! Both widen the inlier band to three times the measured pointing noise after the first
//! refinement (at most three times [`FitOptions::inlier_px`]).
//!
//! A camera that moved between recording days is handled by [`FitMethod`]: consecutive episodes
//! are split into groups, one camera per group, where splitting explains clearly more points.

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::{DMatrix, Matrix3, Matrix3x4, Rotation3, UnitQuaternion, Vector3, Vector4};
use rayon::prelude::*;
use serde::Serialize;
use tracekit_schema::Rng;
use tracekit_schema::{
    Camera, CameraMeta, DatasetReader, ImageFlip, Pose, Step, StepProjection, format,
};

use crate::error::{Error, FitProblem, Result, StateProblem};
use crate::method::{EpisodeInput, FramePoint, PointMethod};
use crate::pnp::{CameraFromBase, p3p};

/// Options of the camera fit.
#[derive(Clone, Debug, Serialize)]
pub struct FitOptions {
    /// Frames (over the whole dataset) the inner method points at; spread evenly over
    /// episodes, at least `min_frames_per_episode` each. 0 = every frame. Methods that need no
    /// images (imported points) are always asked for every frame.
    pub frames: usize,
    /// Fewest frames pointed at per episode.
    pub min_frames_per_episode: usize,
    /// A correspondence is an inlier when it reprojects within this many pixels (widened to
    /// three times the measured noise, at most three times this value).
    pub inlier_px: f64,
    /// RANSAC iterations (at least 1).
    pub iterations: usize,
    /// Seed of the RANSAC sampling.
    pub seed: u64,
    /// Below this inlier ratio the fit is poor and raw points are kept everywhere.
    pub min_inlier_ratio: f64,
    /// An episode (with at least 5 pointed frames) whose inlier ratio is below this keeps its
    /// raw points.
    pub min_episode_inlier_ratio: f64,
    /// Use the dataset's intrinsics (fit the extrinsic only) when the camera has them.
    pub use_intrinsics: bool,
    /// With known intrinsics, refine the focal length when the given one disagrees.
    pub refine_focal: bool,
    /// Most cameras (groups of consecutive episodes) one dataset is split into; 1 = never split.
    pub max_cameras: usize,
    /// Intrinsics to use instead of the dataset's (a calibration file).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<Camera>,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions::new()
    }
}

impl FitOptions {
    /// 400 frames, 4 px inliers, 2000 iterations, seed 0, up to 8 cameras, the dataset's intrinsics.
    pub fn new() -> FitOptions {
        FitOptions {
            frames: 400,
            min_frames_per_episode: 8,
            inlier_px: 4.0,
            iterations: 2000,
            seed: 0,
            min_inlier_ratio: 0.5,
            min_episode_inlier_ratio: 0.5,
            use_intrinsics: true,
            refine_focal: true,
            max_cameras: 8,
            intrinsics: None,
        }
    }
    /// Frames pointed at over the whole dataset (0: every frame).
    pub fn frames(mut self, frames: usize) -> Self {
        self.frames = frames;
        self
    }
    /// Inlier threshold, pixels.
    pub fn inlier_px(mut self, px: f64) -> Self {
        self.inlier_px = px;
        self
    }
    /// RANSAC iterations (at least 1).
    pub fn iterations(mut self, n: usize) -> Self {
        self.iterations = n.max(1);
        self
    }
    /// Seed of the RANSAC sampling.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Inlier ratio below which the fit is poor.
    pub fn min_inlier_ratio(mut self, r: f64) -> Self {
        self.min_inlier_ratio = r;
        self
    }
    /// Whether the dataset's intrinsics are used (false: always the full DLT fit).
    pub fn use_intrinsics(mut self, yes: bool) -> Self {
        self.use_intrinsics = yes;
        self
    }
    /// Whether a disagreeing focal length is refined (known intrinsics only).
    pub fn refine_focal(mut self, yes: bool) -> Self {
        self.refine_focal = yes;
        self
    }
    /// Most cameras per dataset (1: one camera for every episode).
    pub fn max_cameras(mut self, n: usize) -> Self {
        self.max_cameras = n.max(1);
        self
    }
    /// Intrinsics (and distortion, flip) to use instead of the dataset's; the pose is ignored.
    pub fn intrinsics(mut self, camera: Option<Camera>) -> Self {
        self.intrinsics = camera;
        self
    }
}

// ---------------------------------------------------------------------------------------------
// The geometric fit

/// What a fit estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FitModel {
    /// Known intrinsics and distortion; only `base_from_camera` was fitted.
    Extrinsic,
    /// Known intrinsics whose focal length disagreed with the points: pose and focal length.
    ExtrinsicFocal,
    /// No intrinsics: focal lengths, principal point and pose.
    Full,
}

/// A camera fitted to correspondences, with its residuals.
#[derive(Clone, Debug)]
pub struct CameraFit {
    /// The fitted camera, with its pose (`base_from_camera`).
    pub camera: Camera,
    /// What was fitted.
    pub model: FitModel,
    /// Fitted focal length over the given one (1 unless [`FitModel::ExtrinsicFocal`]).
    pub focal_scale: f64,
    /// Per correspondence: reprojection error in pixels (infinite when behind the camera).
    pub residuals_px: Vec<f64>,
    /// Per correspondence: whether it is an inlier.
    pub inliers: Vec<bool>,
    /// Share of the correspondences that are inliers.
    pub inlier_ratio: f64,
    /// Root mean square reprojection error of the inliers.
    pub rmse_px: f64,
    /// Median reprojection error of all correspondences.
    pub median_px: f64,
}

impl CameraFit {
    /// Number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|b| **b).count()
    }
}

/// `K` distinct indices below `n` (n >= K), for a minimal RANSAC sample.
fn sample<const K: usize>(rng: &mut Rng, n: usize) -> [usize; K] {
    let mut idx = [0usize; K];
    let mut k = 0;
    while k < K {
        let c = rng.below(n);
        if !idx[..k].contains(&c) {
            idx[k] = c;
            k += 1;
        }
    }
    idx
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
pub(crate) fn dlt(pts: &[Vector3<f64>], px: &[[f64; 2]]) -> Option<Matrix3x4<f64>> {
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

/// Full-model parameters: fx, fy, cx, cy, rotation vector, t (camera_from_base).
fn full_project(prm: &[f64], x: &Vector3<f64>) -> Option<[f64; 2]> {
    let rot = Rotation3::from_scaled_axis(Vector3::new(prm[4], prm[5], prm[6]));
    let c = rot * x + Vector3::new(prm[7], prm[8], prm[9]);
    if c.z <= 1e-9 {
        return None;
    }
    Some([prm[0] * c.x / c.z + prm[2], prm[1] * c.y / c.z + prm[3]])
}

fn full_params(k: &Matrix3<f64>, rot: &Matrix3<f64>, t: &Vector3<f64>) -> Vec<f64> {
    let rv = Rotation3::from_matrix(rot).scaled_axis();
    vec![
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

fn pose_of(rv: &[f64], t: &[f64]) -> Pose {
    let camera_from_base = Pose::new(
        Vector3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(rv[0], rv[1], rv[2])),
    );
    camera_from_base.inverse()
}

fn full_camera(prm: &[f64], width: u32, height: u32, flip: ImageFlip) -> Camera {
    Camera::pinhole(width, height, prm[0], prm[1], prm[2], prm[3])
        .with_base_from_camera(pose_of(&prm[4..7], &prm[7..10]))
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

fn dist(a: [f64; 2], b: &[f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Eigenvalues of the positions' covariance, ascending.
fn spread(pts: &[Vector3<f64>]) -> [f64; 3] {
    let n = pts.len() as f64;
    let mean = pts.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let cov = pts.iter().fold(Matrix3::zeros(), |a, p| {
        a + (p - mean) * (p - mean).transpose()
    }) / n;
    let mut e: Vec<f64> = cov.symmetric_eigenvalues().iter().copied().collect();
    e.sort_by(f64::total_cmp);
    [e[0], e[1], e[2]]
}

/// Levenberg-Marquardt on the inliers of `project`'s model, three rounds; after the first the
/// band is widened to three times the measured noise. Returns the parameters and the band.
fn refine<P>(
    mut prm: Vec<f64>,
    project: P,
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    opts: &FitOptions,
    min_inliers: usize,
) -> Option<(Vec<f64>, f64)>
where
    P: Fn(&[f64], &Vector3<f64>) -> Option<[f64; 2]>,
{
    let n = pts.len();
    let mut thr = opts.inlier_px;
    for round in 0..3 {
        let res: Vec<f64> = (0..n)
            .map(|i| project(&prm, &pts[i]).map_or(f64::INFINITY, |q| dist(q, &px[i])))
            .collect();
        if round == 1 {
            // Three sigma of the pointer's noise as measured: the median of a 2-D Gaussian's
            // residual norm is 1.1774 sigma (residuals within a wide window, where the rare
            // gross outlier hardly moves the median).
            let mut near: Vec<f64> = res
                .iter()
                .copied()
                .filter(|r| *r < 3.0 * opts.inlier_px)
                .collect();
            let sigma = median(&mut near) / 1.1774;
            if sigma.is_finite() {
                thr = (3.0 * sigma).clamp(opts.inlier_px, 3.0 * opts.inlier_px);
            }
        }
        let inl: Vec<usize> = (0..n).filter(|&i| res[i] < thr).collect();
        if inl.len() < min_inliers {
            return None;
        }
        let ip: Vec<Vector3<f64>> = inl.iter().map(|&i| pts[i]).collect();
        let iq: Vec<[f64; 2]> = inl.iter().map(|&i| px[i]).collect();
        prm = crate::lm::minimise(prm, 2 * ip.len(), |p, out| {
            for (i, (x, q)) in ip.iter().zip(&iq).enumerate() {
                let (ex, ey) = match project(p, x) {
                    Some(r) => (r[0] - q[0], r[1] - q[1]),
                    None => (1e6, 1e6),
                };
                out[2 * i] = ex;
                out[2 * i + 1] = ey;
            }
        });
    }
    Some((prm, thr))
}

/// Residuals, inliers and statistics of a final camera against the pixels as given.
fn summarise(
    camera: Camera,
    model: FitModel,
    focal_scale: f64,
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    thr: f64,
) -> CameraFit {
    let residuals_px: Vec<f64> = pts
        .iter()
        .zip(px)
        .map(|(x, q)| {
            camera
                .project(x)
                .map_or(f64::INFINITY, |p| dist([p.x, p.y], q))
        })
        .collect();
    let inliers: Vec<bool> = residuals_px.iter().map(|r| *r < thr).collect();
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
    CameraFit {
        camera,
        model,
        focal_scale,
        median_px: median(&mut all),
        inlier_ratio: count as f64 / pts.len().max(1) as f64,
        residuals_px,
        inliers,
        rmse_px,
    }
}

/// MSAC: the sum of squared residuals truncated at the band `thr`, and the inlier count.
fn msac(residuals: impl Iterator<Item = f64>, thr: f64) -> (f64, usize) {
    residuals.fold((0.0, 0), |(score, inl), e| {
        if e < thr {
            (score + e * e, inl + 1)
        } else {
            (score + thr * thr, inl)
        }
    })
}

/// RANSAC iterations for 99.9 % confidence of one all-inlier sample of `k` points, given
/// `inliers` of `n` (at least 50).
fn needed_iterations(inliers: usize, n: usize, k: i32) -> usize {
    let w = inliers as f64 / n.max(1) as f64;
    let denom = (1.0 - w.powi(k)).max(1e-12).ln();
    let need = ((1.0f64 - 0.999).ln() / denom).ceil();
    if denom < 0.0 && need.is_finite() {
        (need as usize).max(50)
    } else {
        usize::MAX
    }
}

/// Fewest correspondences of a fit with known intrinsics.
pub(crate) const MIN_POINTS_EXTRINSIC: usize = 6;
/// Fewest correspondences of a full (DLT) fit.
pub(crate) const MIN_POINTS_FULL: usize = 12;

/// Fit a camera to base-frame points and their stored-image pixels: the extrinsic only when
/// `intrinsics` is given (its pose, if any, is ignored), else the full camera.
pub(crate) fn fit_points(
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    width: u32,
    height: u32,
    intrinsics: Option<&Camera>,
    opts: &FitOptions,
) -> Result<CameraFit, FitProblem> {
    match intrinsics {
        Some(known) => fit_extrinsic(pts, px, known, opts),
        None => fit_camera(pts, px, width, height, opts),
    }
}

/// Fit `base_from_camera` of a camera whose intrinsics, distortion and flip are known
/// (`known`; its own pose is ignored) to base-frame points and their stored-image pixels.
pub fn fit_extrinsic(
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    known: &Camera,
    opts: &FitOptions,
) -> Result<CameraFit, FitProblem> {
    if pts.len() != px.len() {
        return Err(FitProblem::CountMismatch);
    }
    let n = pts.len();
    if n < MIN_POINTS_EXTRINSIC {
        return Err(FitProblem::TooFewPoints {
            found: n,
            needed: MIN_POINTS_EXTRINSIC,
            intrinsics_known: true,
        });
    }
    known.check().map_err(FitProblem::Intrinsics)?;
    let e = spread(pts);
    if e[2] <= 0.0 || (e[1] / e[2]).sqrt() < 1e-3 {
        return Err(FitProblem::Degenerate {
            intrinsics_known: true,
        });
    }
    let local = Camera {
        base_from_camera: None,
        ..*known
    };
    let bearings: Vec<Vector3<f64>> = px
        .iter()
        .map(|q| {
            local
                .unproject(&nalgebra::Point2::new(q[0], q[1]))
                .direction
        })
        .collect();
    let project_pose = |pose: &CameraFromBase, x: &Vector3<f64>| {
        local
            .project_camera(&(pose.rotation * x + pose.translation))
            .map(|p| [p.x, p.y])
    };
    let thr = opts.inlier_px;
    let mut rng = Rng::from_state(opts.seed ^ 0x5EED_CAFE);
    let mut best: Option<(f64, CameraFromBase)> = None;
    let mut iterations = opts.iterations;
    let mut it = 0;
    while it < iterations {
        it += 1;
        let idx = sample::<3>(&mut rng, n);
        let base = idx.map(|i| pts[i]);
        let rays = idx.map(|i| bearings[i]);
        for pose in p3p(&base, &rays) {
            let (score, inl) = msac(
                pts.iter()
                    .zip(px)
                    .map(|(x, q)| project_pose(&pose, x).map_or(f64::INFINITY, |p| dist(p, q))),
                thr,
            );
            if best.as_ref().is_none_or(|(s, _)| score < *s) {
                best = Some((score, pose));
                iterations = iterations.min(needed_iterations(inl, n, 3));
            }
        }
    }
    let (_, pose) = best.ok_or(FitProblem::NoPose)?;
    let rv = pose.rotation.scaled_axis();
    let t = pose.translation;
    let start = vec![rv.x, rv.y, rv.z, t.x, t.y, t.z];
    let six = |p: &[f64], x: &Vector3<f64>| {
        let rot = Rotation3::from_scaled_axis(Vector3::new(p[0], p[1], p[2]));
        local
            .project_camera(&(rot * x + Vector3::new(p[3], p[4], p[5])))
            .map(|q| [q.x, q.y])
    };
    let (prm, thr) = refine(start, six, pts, px, opts, 4).ok_or(FitProblem::TooFewInliers)?;
    let with_pose = |p: &[f64], scale: f64| {
        let mut cam = local.with_base_from_camera(pose_of(&p[0..3], &p[3..6]));
        cam.intrinsics.fx *= scale;
        cam.intrinsics.fy *= scale;
        cam
    };
    let fixed = summarise(with_pose(&prm, 1.0), FitModel::Extrinsic, 1.0, pts, px, thr);
    if !opts.refine_focal || n < 2 * MIN_POINTS_EXTRINSIC {
        return Ok(fixed);
    }
    // The focal length as a log-scale of the given one, so it stays positive.
    let seven = |p: &[f64], x: &Vector3<f64>| {
        let rot = Rotation3::from_scaled_axis(Vector3::new(p[0], p[1], p[2]));
        let c = rot * x + Vector3::new(p[3], p[4], p[5]);
        let mut cam = local;
        cam.intrinsics.fx *= p[6].exp();
        cam.intrinsics.fy *= p[6].exp();
        cam.project_camera(&c).map(|q| [q.x, q.y])
    };
    let mut start = prm.clone();
    start.push(0.0);
    let Some((prm7, thr7)) = refine(start, seven, pts, px, opts, 4) else {
        return Ok(fixed);
    };
    let scale = prm7[6].exp();
    // Both compared within the same band.
    let band = thr7.max(thr);
    let focal = summarise(
        with_pose(&prm7, scale),
        FitModel::ExtrinsicFocal,
        scale,
        pts,
        px,
        band,
    );
    let same = summarise(
        with_pose(&prm, 1.0),
        FitModel::Extrinsic,
        1.0,
        pts,
        px,
        band,
    );
    // Only when the given focal length clearly disagrees: more inliers, or the same ones
    // explained much better. Otherwise the extra parameter fits noise.
    tracing::debug!(
        focal_inliers = focal.inlier_count(),
        focal_rmse_px = focal.rmse_px,
        inliers = same.inlier_count(),
        rmse_px = same.rmse_px,
        scale,
        "focal length refinement"
    );
    let more = focal.inlier_count() as f64 >= 1.1 * same.inlier_count() as f64 + 2.0;
    let better = focal.inlier_count() >= same.inlier_count() && focal.rmse_px < 0.8 * same.rmse_px;
    Ok(if more || better { focal } else { fixed })
}

/// Fit a full camera (intrinsics and pose) of the given image size to base-frame points and
/// their stored-image pixels. A mirrored image (no proper rotation explains the points) is
/// fitted as a flipped camera.
pub fn fit_camera(
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    width: u32,
    height: u32,
    opts: &FitOptions,
) -> Result<CameraFit, FitProblem> {
    if pts.len() != px.len() {
        return Err(FitProblem::CountMismatch);
    }
    if pts.len() < MIN_POINTS_FULL {
        return Err(FitProblem::TooFewPoints {
            found: pts.len(),
            needed: MIN_POINTS_FULL,
            intrinsics_known: false,
        });
    }
    // Degenerate geometry: the end effector must move in all three directions.
    let e = spread(pts);
    if e[2] <= 0.0 || (e[0] / e[2]).sqrt() < 1e-3 {
        return Err(FitProblem::Degenerate {
            intrinsics_known: false,
        });
    }
    let mut best: Option<CameraFit> = None;
    // A noisy pointer leaves too few 6-point samples within the first band: then once more
    // with a band twice as wide.
    let wide = FitOptions {
        inlier_px: 2.0 * opts.inlier_px,
        ..opts.clone()
    };
    for (flip, opts) in [
        (ImageFlip::None, opts),
        (ImageFlip::Vertical, opts),
        (ImageFlip::None, &wide),
        (ImageFlip::Vertical, &wide),
    ] {
        if best.is_some() && opts.inlier_px > wide.inlier_px * 0.75 {
            break;
        }
        let q: Vec<[f64; 2]> = px.iter().map(|p| flip_px(p, flip, width, height)).collect();
        if let Some(fit) = fit_oriented(pts, &q, px, width, height, flip, opts) {
            let better = best
                .as_ref()
                .is_none_or(|b| fit.inlier_ratio > b.inlier_ratio + 1e-9);
            if better {
                best = Some(fit);
            }
            if best.as_ref().is_some_and(|b| b.inlier_ratio > 0.5) {
                break;
            }
        }
    }
    best.ok_or(FitProblem::NoModel)
}

/// The full fit with pixels `px` already mapped into the pinhole image of `flip`; `stored`
/// are the pixels as given, for the final residuals.
fn fit_oriented(
    pts: &[Vector3<f64>],
    px: &[[f64; 2]],
    stored: &[[f64; 2]],
    width: u32,
    height: u32,
    flip: ImageFlip,
    opts: &FitOptions,
) -> Option<CameraFit> {
    let n = pts.len();
    let thr = opts.inlier_px;
    let mut rng = Rng::from_state(opts.seed ^ 0x5EED_CAFE);
    let mut best: Option<(f64, Matrix3x4<f64>)> = None;
    let mut iterations = opts.iterations;
    let mut it = 0;
    let mut sample_p = Vec::with_capacity(6);
    let mut sample_q = Vec::with_capacity(6);
    while it < iterations {
        it += 1;
        let idx = sample::<6>(&mut rng, n);
        sample_p.clear();
        sample_q.clear();
        for &i in &idx {
            sample_p.push(pts[i]);
            sample_q.push(px[i]);
        }
        let Some(p) = dlt(&sample_p, &sample_q) else {
            continue;
        };
        let (score, inl) = msac(pts.iter().zip(px).map(|(x, q)| reproj(&p, x, q)), thr);
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            best = Some((score, p));
            iterations = iterations.min(needed_iterations(inl, n, 6));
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
    let (prm, thr) = refine(full_params(&k, &rot, &t), full_project, pts, px, opts, 6)?;
    Some(summarise(
        full_camera(&prm, width, height, flip),
        FitModel::Full,
        1.0,
        pts,
        stored,
        thr,
    ))
}

// ---------------------------------------------------------------------------------------------
// The method

/// Per-episode outcome of the check.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeCheck {
    /// The episode.
    pub episode: i64,
    /// Frames pointed at during the fit, and how many had a point.
    pub frames: usize,
    /// Of those frames, the ones with a point.
    pub pointed: usize,
    /// The camera (index into [`FitReport::cameras`]) whose group the episode is in.
    pub camera: Option<usize>,
    /// Share of the pointed frames that are inliers of the camera.
    pub inlier_ratio: f64,
    /// Median reprojection error of its pointed frames, pixels.
    pub median_px: f64,
    /// The episode keeps the inner method's raw points.
    pub fallback: bool,
    /// Why it falls back.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// One fitted camera and the group of consecutive episodes it explains.
#[derive(Clone, Debug, Serialize)]
pub struct CameraGroup {
    /// The fitted camera, with its pose (`base_from_camera`).
    pub camera: Camera,
    /// What was fitted.
    pub model: FitModel,
    /// Fitted focal length over the given one (1 unless [`FitModel::ExtrinsicFocal`]).
    pub focal_scale: f64,
    /// The episodes projected with this camera (fallback episodes of the group excluded).
    pub episodes: Vec<i64>,
    /// First episode of the group.
    pub first_episode: i64,
    /// Last episode of the group.
    pub last_episode: i64,
    /// Correspondences of the group.
    pub correspondences: usize,
    /// Inlier correspondences.
    pub inliers: usize,
    /// Share of the correspondences that are inliers.
    pub inlier_ratio: f64,
    /// Root mean square reprojection error of the inliers, pixels.
    pub rmse_px: f64,
    /// Median reprojection error of all correspondences, pixels.
    pub median_px: f64,
    /// Good enough to project its episodes.
    pub good: bool,
    /// `[episode, frame]` of the inlier correspondences: the frames the camera rests on.
    pub frames_used: Vec<[i64; 2]>,
}

/// What the fit found, for the summary and `annotation.json`.
#[derive(Clone, Debug, Serialize)]
pub struct FitReport {
    /// The fitted camera's name in `dataset.json`.
    pub camera_name: String,
    /// Whether known intrinsics were used (only the extrinsic fitted).
    pub intrinsics_known: bool,
    /// Correspondences over all groups.
    pub correspondences: usize,
    /// Inlier correspondences over all groups.
    pub inliers: usize,
    /// Share of the correspondences that are inliers.
    pub inlier_ratio: f64,
    /// Root mean square reprojection error of the inliers, pixels.
    pub rmse_px: f64,
    /// Median reprojection error of all correspondences, pixels.
    pub median_px: f64,
    /// At least one camera was good enough to project its episodes.
    pub good: bool,
    /// One camera per group of consecutive episodes (one for a camera that never moved).
    pub cameras: Vec<CameraGroup>,
    /// The check of every episode, in episode order.
    pub episodes: Vec<EpisodeCheck>,
    /// How long the fit took.
    pub fit_secs: f64,
    /// How long the inner method took on the fit frames.
    pub pointing_secs: f64,
}

impl FitReport {
    /// Episodes that keep the inner method's raw points.
    pub fn fallback_episodes(&self) -> Vec<i64> {
        self.episodes
            .iter()
            .filter(|e| e.fallback)
            .map(|e| e.episode)
            .collect()
    }
}

/// Gripper pixels from cameras fitted to another method's points.
pub struct FitMethod {
    inner_name: String,
    /// Per group: the camera, None when its fit was poor.
    cameras: Vec<Option<Camera>>,
    /// Episode -> group, for projected episodes.
    assign: BTreeMap<i64, usize>,
    report: FitReport,
    options: FitOptions,
    /// Raw points of episodes that fall back: episode -> (frame_index -> point).
    fallback: BTreeMap<i64, BTreeMap<i64, FramePoint>>,
}

struct Sampled {
    episode: i64,
    frames: usize,
    /// (frame index, position in base, pointed pixel) for frames with a point.
    pairs: Vec<(i64, Vector3<f64>, [f64; 2])>,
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
            problem: StateProblem::Position,
        })
    }
}

/// Intrinsics for the fit, scaled to the stored image size when a calibration was made at
/// another resolution.
fn known_intrinsics(camera: &CameraMeta, opts: &FitOptions) -> Option<Camera> {
    if !opts.use_intrinsics {
        return None;
    }
    let mut k = opts.intrinsics.or(camera.calibration)?;
    if k.width != camera.width || k.height != camera.height {
        let (sx, sy) = (
            f64::from(camera.width) / f64::from(k.width.max(1)),
            f64::from(camera.height) / f64::from(k.height.max(1)),
        );
        k.intrinsics.fx *= sx;
        k.intrinsics.cx = (k.intrinsics.cx + 0.5) * sx - 0.5;
        k.intrinsics.fy *= sy;
        k.intrinsics.cy = (k.intrinsics.cy + 0.5) * sy - 0.5;
        k.width = camera.width;
        k.height = camera.height;
    }
    k.base_from_camera = None;
    Some(k)
}

/// A fitted group: sampled[start..end] and its camera.
struct Segment {
    start: usize,
    end: usize,
    fit: CameraFit,
}

struct Fitter<'a> {
    sampled: &'a [Sampled],
    known: Option<Camera>,
    width: u32,
    height: u32,
    opts: &'a FitOptions,
}

impl Fitter<'_> {
    fn pairs(&self, start: usize, end: usize) -> (Vec<Vector3<f64>>, Vec<[f64; 2]>) {
        self.sampled[start..end]
            .iter()
            .flat_map(|s| s.pairs.iter().map(|p| (p.1, p.2)))
            .unzip()
    }

    fn fit(&self, start: usize, end: usize) -> Result<CameraFit, FitProblem> {
        let (pts, px) = self.pairs(start, end);
        fit_points(
            &pts,
            &px,
            self.width,
            self.height,
            self.known.as_ref(),
            self.opts,
        )
    }

    /// Split a segment in two where that explains clearly more points, recursively.
    fn split(&self, seg: Segment, depth: usize) -> Vec<Segment> {
        if depth == 0 {
            return vec![seg];
        }
        let (start, end) = (seg.start, seg.end);
        let n: usize = self.sampled[start..end].iter().map(|s| s.pairs.len()).sum();
        // A boundary right after an episode with points and before another one.
        let mut candidates: Vec<usize> = (start + 1..end)
            .filter(|&s| {
                !self.sampled[s - 1].pairs.is_empty()
                    && self.sampled[s..end].iter().any(|e| !e.pairs.is_empty())
            })
            .collect();
        const MAX_CANDIDATES: usize = 24;
        if candidates.len() > MAX_CANDIDATES {
            let m = candidates.len();
            candidates = (0..MAX_CANDIDATES)
                .map(|k| candidates[k * (m - 1) / (MAX_CANDIDATES - 1)])
                .collect();
            candidates.dedup();
        }
        // Truncated squared residuals (MSAC with the widest band), summed over all points.
        let band = 3.0 * self.opts.inlier_px;
        let cost = |r: &[f64]| r.iter().map(|e| e.min(band).powi(2)).sum::<f64>();
        let best = candidates
            .par_iter()
            .filter_map(|&s| {
                let left = self.fit(start, s).ok()?;
                let right = self.fit(s, end).ok()?;
                let ok = left.inlier_ratio >= self.opts.min_inlier_ratio
                    && right.inlier_ratio >= self.opts.min_inlier_ratio;
                let c = cost(&left.residuals_px) + cost(&right.residuals_px);
                ok.then_some((c, s, left, right))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let Some((_, s, left, right)) = best else {
            return vec![seg];
        };
        // Two cameras where one camera's inliers are clearly fewer, or clearly worse explained
        // than the extra parameters alone would explain them (an F-test-like margin: splitting
        // one camera's points only fits noise, a reduction of about p / (2n - p)).
        let split_res: Vec<f64> = left
            .residuals_px
            .iter()
            .chain(&right.residuals_px)
            .copied()
            .collect();
        let whole_inliers = seg.fit.inlier_count();
        let gain = (left.inlier_count() + right.inlier_count()) as f64 - whole_inliers as f64;
        let (ssq_whole, ssq_split) = seg
            .fit
            .inliers
            .iter()
            .zip(&seg.fit.residuals_px)
            .zip(&split_res)
            .filter(|((inl, _), _)| **inl)
            .fold((0.0, 0.0), |(a, b), ((_, w), s)| {
                (a + w * w, b + s.min(band).powi(2))
            });
        let p = if self.known.is_some() { 6.0 } else { 10.0 };
        let obs = 2.0 * whole_inliers as f64;
        let margin = 0.6 * (1.0 - p / (obs - p).max(p));
        let more = gain >= (0.1 * n as f64).max(4.0);
        let better = obs > 2.0 * p && ssq_split < margin * ssq_whole;
        tracing::debug!(
            start,
            end,
            split = s,
            gain,
            ssq_whole,
            ssq_split,
            margin,
            "camera split candidate"
        );
        if !(more || better) {
            return vec![seg];
        }
        let mut out = self.split(
            Segment {
                start,
                end: s,
                fit: left,
            },
            depth - 1,
        );
        out.extend(self.split(
            Segment {
                start: s,
                end,
                fit: right,
            },
            depth - 1,
        ));
        out
    }
}

impl FitMethod {
    /// Point with `inner` at a subset of frames, fit the third-view camera (one per group of
    /// consecutive episodes when it moved), check every episode, and compute the raw points of
    /// episodes that fall back.
    pub fn prepare(
        reader: &DatasetReader,
        inner: &dyn PointMethod,
        opts: &FitOptions,
    ) -> Result<FitMethod> {
        let (camera_index, camera) = crate::stage::pick_camera(reader, None)?;
        let camera = camera.clone();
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
        let fit_err = |problem: FitProblem| Error::Fit {
            camera: camera.name.clone(),
            problem,
        };
        let t_point = Instant::now();
        let mut sampled: Vec<Sampled> = records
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
                    return Err(Error::PointCount {
                        method: inner.name().to_string(),
                        episode: record.episode_index,
                        points: points.len(),
                        frames: sub_steps.len(),
                    });
                }
                let mut pairs = Vec::new();
                for ((step, frame), fp) in sub_steps.iter().zip(&sub_frames).zip(&points) {
                    if let Some(q) = fp.point_px
                        && q.iter().all(|v| v.is_finite())
                    {
                        pairs.push((*frame, position(step, record.episode_index, *frame)?, q));
                    }
                }
                Ok(Sampled {
                    episode: record.episode_index,
                    frames: sub_steps.len(),
                    pairs,
                })
            })
            .collect::<Result<_>>()?;
        sampled.sort_by_key(|s| s.episode);
        let pointing_secs = t_point.elapsed().as_secs_f64();

        let t_fit = Instant::now();
        let known = known_intrinsics(&camera, opts);
        let fitter = Fitter {
            sampled: &sampled,
            known,
            width: camera.width,
            height: camera.height,
            opts,
        };
        let whole = fitter.fit(0, sampled.len()).map_err(fit_err)?;
        let depth = (usize::BITS - 1 - opts.max_cameras.max(1).leading_zeros()) as usize;
        let segments = fitter.split(
            Segment {
                start: 0,
                end: sampled.len(),
                fit: whole,
            },
            depth,
        );
        let fit_secs = t_fit.elapsed().as_secs_f64();

        let mut groups = Vec::with_capacity(segments.len());
        let mut episodes = Vec::with_capacity(sampled.len());
        let mut assign = BTreeMap::new();
        for (g, seg) in segments.iter().enumerate() {
            let fit = &seg.fit;
            let good = fit.inlier_ratio >= opts.min_inlier_ratio;
            // Episodes before the group's first pointed one lie between two groups: which
            // camera saw them is unknown.
            let first_pointed = (seg.start..seg.end)
                .find(|&i| !sampled[i].pairs.is_empty())
                .unwrap_or(seg.end);
            let mut offset = 0;
            let mut members = Vec::new();
            let mut frames_used = Vec::new();
            for (i, s) in sampled.iter().enumerate().take(seg.end).skip(seg.start) {
                let n = s.pairs.len();
                let res = &fit.residuals_px[offset..offset + n];
                let inl = &fit.inliers[offset..offset + n];
                offset += n;
                frames_used.extend(
                    s.pairs
                        .iter()
                        .zip(inl)
                        .filter(|(_, b)| **b)
                        .map(|(p, _)| [s.episode, p.0]),
                );
                let count = inl.iter().filter(|b| **b).count();
                let ratio = if n > 0 {
                    count as f64 / n as f64
                } else {
                    f64::NAN
                };
                let reason = if !good {
                    Some(format!(
                        "the camera fit of its group is poor (inlier ratio {:.2})",
                        fit.inlier_ratio
                    ))
                } else if g > 0 && i < first_pointed {
                    Some(format!(
                        "no pointed frame between episode {} and episode {}: which camera saw it is unknown",
                        sampled[seg.start - 1].episode,
                        sampled[first_pointed.min(seg.end - 1)].episode
                    ))
                } else if n >= 5 && ratio < opts.min_episode_inlier_ratio {
                    Some(format!(
                        "its pointed frames disagree with the fitted camera (inlier ratio {ratio:.2})"
                    ))
                } else {
                    None
                };
                let mut r = res.to_vec();
                if reason.is_none() {
                    members.push(s.episode);
                    assign.insert(s.episode, g);
                }
                episodes.push(EpisodeCheck {
                    episode: s.episode,
                    frames: s.frames,
                    pointed: n,
                    camera: Some(g),
                    inlier_ratio: ratio,
                    median_px: median(&mut r),
                    fallback: reason.is_some(),
                    reason,
                });
            }
            groups.push(CameraGroup {
                camera: fit.camera,
                model: fit.model,
                focal_scale: fit.focal_scale,
                episodes: members,
                first_episode: sampled[seg.start].episode,
                last_episode: sampled[seg.end - 1].episode,
                correspondences: fit.residuals_px.len(),
                inliers: fit.inlier_count(),
                inlier_ratio: fit.inlier_ratio,
                rmse_px: fit.rmse_px,
                median_px: fit.median_px,
                good,
                frames_used,
            });
        }
        let good = groups.iter().any(|g| g.good);
        // The CLI reports the fit from the returned report; these are for -v.
        for g in &groups {
            if g.good {
                tracing::debug!(
                    camera = %camera.name,
                    episodes = %format!("{}..={}", g.first_episode, g.last_episode),
                    model = ?g.model,
                    inlier_ratio = g.inlier_ratio,
                    rmse_px = g.rmse_px,
                    "camera fitted"
                );
            } else {
                tracing::debug!(
                    camera = %camera.name,
                    episodes = %format!("{}..={}", g.first_episode, g.last_episode),
                    inlier_ratio = g.inlier_ratio,
                    "the camera fit is poor; these episodes keep the raw points"
                );
            }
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
            tracing::debug!(episodes = ?fallback_eps, "episodes keep the raw points: see annotation.json method_info.episodes");
        }
        let correspondences: usize = groups.iter().map(|g| g.correspondences).sum();
        let inliers: usize = groups.iter().map(|g| g.inliers).sum();
        let rmse_px = (groups
            .iter()
            .map(|g| g.rmse_px * g.rmse_px * g.inliers as f64)
            .sum::<f64>()
            / inliers.max(1) as f64)
            .sqrt();
        let mut all: Vec<f64> = segments
            .iter()
            .flat_map(|s| s.fit.residuals_px.iter().copied())
            .collect();
        let report = FitReport {
            camera_name: camera.name.clone(),
            intrinsics_known: known.is_some(),
            correspondences,
            inliers,
            inlier_ratio: inliers as f64 / correspondences.max(1) as f64,
            rmse_px,
            median_px: median(&mut all),
            good,
            cameras: groups,
            episodes,
            fit_secs,
            pointing_secs,
        };
        Ok(FitMethod {
            inner_name: inner.name().to_string(),
            cameras: report
                .cameras
                .iter()
                .map(|g| g.good.then_some(g.camera))
                .collect(),
            assign,
            report,
            options: opts.clone(),
            fallback,
        })
    }

    /// The fit's numbers, the cameras and the per-episode check.
    pub fn report(&self) -> &FitReport {
        &self.report
    }

    /// The camera of the largest good group (None when every fit was poor).
    pub fn camera(&self) -> Option<&Camera> {
        self.report
            .cameras
            .iter()
            .zip(&self.cameras)
            .filter_map(|(g, c)| c.as_ref().map(|c| (g.episodes.len(), c)))
            .max_by_key(|(n, _)| *n)
            .map(|(_, c)| c)
    }

    /// The camera an episode is projected with (None: it keeps raw points).
    pub fn camera_of(&self, episode: i64) -> Option<&Camera> {
        self.assign
            .get(&episode)
            .and_then(|&g| self.cameras[g].as_ref())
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
        let Some(camera) = self.camera_of(ep) else {
            return Err(Error::Fit {
                camera: self.report.camera_name.clone(),
                problem: FitProblem::EpisodeNotFitted(ep),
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

    fn keeps_raw_points(&self, episode: i64) -> bool {
        self.fallback.contains_key(&episode)
    }

    fn fitted_camera(&self) -> Option<Camera> {
        self.camera().copied()
    }

    fn info(&self) -> serde_json::Value {
        let r = &self.report;
        let round = |v: f64| {
            if v.is_finite() {
                serde_json::json!((v * 1e6).round() / 1e6)
            } else {
                serde_json::Value::Null
            }
        };
        serde_json::json!({
            "inner": self.inner_name,
            "options": self.options,
            "intrinsics_known": r.intrinsics_known,
            "correspondences": r.correspondences,
            "inliers": r.inliers,
            "inlier_ratio": round(r.inlier_ratio),
            "rmse_px": round(r.rmse_px),
            "good": r.good,
            "cameras": r.cameras.iter().map(|g| serde_json::json!({
                "camera": g.camera,
                "model": g.model,
                "focal_scale": round(g.focal_scale),
                "first_episode": g.first_episode,
                "last_episode": g.last_episode,
                "episodes": g.episodes,
                "correspondences": g.correspondences,
                "inliers": g.inliers,
                "inlier_ratio": round(g.inlier_ratio),
                "rmse_px": round(g.rmse_px),
                "good": g.good,
                "frames_used": g.frames_used,
            })).collect::<Vec<_>>(),
            "fallback_episodes": r.fallback_episodes(),
            "episodes": r.episodes.iter().filter(|e| e.fallback).map(|e| serde_json::json!({
                "episode": e.episode,
                "pointed": e.pointed,
                "reason": e.reason,
            })).collect::<Vec<_>>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracekit_schema::Distortion;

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

    /// The scenes' draws as they always were (their points and noise stay the same).
    fn uniform(rng: &mut Rng) -> f64 {
        rng.next_u64() as f64 / u64::MAX as f64
    }

    fn gauss(rng: &mut Rng) -> f64 {
        let u1 = (rng.next_u64() as f64 + 1.0) / (u64::MAX as f64 + 2.0);
        let u2 = rng.next_u64() as f64 / u64::MAX as f64;
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn scene(
        n: usize,
        noise: f64,
        outliers: f64,
        seed: u64,
    ) -> (Vec<Vector3<f64>>, Vec<[f64; 2]>, Camera) {
        let cam = true_camera();
        let mut rng = Rng::from_state(seed);
        let mut pts = Vec::new();
        let mut px = Vec::new();
        while pts.len() < n {
            let p = Vector3::new(
                0.25 + 0.45 * uniform(&mut rng),
                -0.3 + 0.6 * uniform(&mut rng),
                0.02 + 0.3 * uniform(&mut rng),
            );
            let Some(q) = cam.project(&p) else { continue };
            if !cam.contains(&q) {
                continue;
            }
            let q = if uniform(&mut rng) < outliers {
                [uniform(&mut rng) * 320.0, uniform(&mut rng) * 240.0]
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
                .to_string()
                .contains("12")
        );
        let flat: Vec<Vector3<f64>> = (0..40)
            .map(|i| Vector3::new(0.3 + 0.01 * i as f64, 0.1 * (i % 5) as f64, 0.1))
            .collect();
        let px: Vec<[f64; 2]> = flat.iter().map(|_| [10.0, 10.0]).collect();
        assert!(
            fit_camera(&flat, &px, 320, 240, &FitOptions::new())
                .unwrap_err()
                .to_string()
                .contains("coplanar")
        );
    }

    fn errors_against(cam: &Camera, fit: &Camera, seed: u64) -> (f64, f64) {
        let (fresh, _, _) = scene(500, 0.0, 0.0, seed);
        let mut e: Vec<f64> = fresh
            .iter()
            .map(|p| (cam.project(p).unwrap() - fit.project(p).unwrap()).norm())
            .collect();
        let med = median(&mut e);
        (med, e[e.len() * 95 / 100])
    }

    #[test]
    fn known_intrinsics_fit_the_pose_from_few_noisy_points() {
        // 60 correspondences, 3 px noise (per axis), 20 % outliers: what 1 % of 6000 frames gives.
        for seed in [5, 17, 29, 31, 77, 91] {
            let (pts, px, cam) = scene(60, 3.0, 0.2, seed);
            let fit = fit_extrinsic(&pts, &px, &cam, &FitOptions::new()).unwrap();
            assert_eq!(fit.model, FitModel::Extrinsic, "seed {seed}");
            let (med, p95) = errors_against(&cam, &fit.camera, seed + 500);
            assert!(
                med < 1.5 && p95 < 3.0,
                "seed {seed}: median {med:.2}, p95 {p95:.2}"
            );
            assert!(fit.inlier_ratio > 0.6, "seed {seed}: {}", fit.inlier_ratio);
        }
        let (pts, px, cam) = scene(40, 0.0, 0.0, 3);
        let fit = fit_extrinsic(&pts, &px, &cam, &FitOptions::new()).unwrap();
        let b = fit.camera.base_from_camera.unwrap();
        let t = cam.base_from_camera.unwrap();
        assert!((b.position - t.position).norm() < 1e-6 && b.rotation.angle_to(&t.rotation) < 1e-6);
    }

    #[test]
    fn distortion_and_flip_of_known_intrinsics_are_respected() {
        let d = Distortion {
            k1: -0.25,
            k2: 0.08,
            p1: 0.002,
            p2: -0.001,
            k3: 0.0,
        };
        let cam = true_camera()
            .with_distortion(d)
            .with_flip(ImageFlip::Vertical);
        let (pts, _, _) = scene(30, 0.0, 0.0, 8);
        let px: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| {
                let q = cam.project(p).unwrap();
                [q.x, q.y]
            })
            .collect();
        let fit = fit_extrinsic(&pts, &px, &cam, &FitOptions::new()).unwrap();
        assert_eq!(fit.camera.distortion, Some(d));
        assert_eq!(fit.camera.flip, ImageFlip::Vertical);
        assert!(fit.rmse_px < 1e-6, "{}", fit.rmse_px);
    }

    #[test]
    fn a_focal_length_30_percent_off_is_refined() {
        let (pts, px, cam) = scene(60, 0.5, 0.1, 12);
        let mut wrong = cam;
        wrong.intrinsics.fx *= 0.7;
        wrong.intrinsics.fy *= 0.7;
        let fit = fit_extrinsic(&pts, &px, &wrong, &FitOptions::new()).unwrap();
        assert_eq!(fit.model, FitModel::ExtrinsicFocal);
        assert!(
            (fit.focal_scale - 1.0 / 0.7).abs() < 0.03,
            "{}",
            fit.focal_scale
        );
        // Without the refinement the pose absorbs part of the error (the camera moves along
        // its axis), and the residuals stay well above the noise.
        let fixed =
            fit_extrinsic(&pts, &px, &wrong, &FitOptions::new().refine_focal(false)).unwrap();
        assert!(
            fixed.rmse_px > 2.0 * fit.rmse_px,
            "{} vs {}",
            fixed.rmse_px,
            fit.rmse_px
        );
        let (med, _) = errors_against(&cam, &fit.camera, 99);
        assert!(med < 1.0, "{med}");
        // The right focal length is kept.
        let fit = fit_extrinsic(&pts, &px, &cam, &FitOptions::new()).unwrap();
        assert_eq!(fit.model, FitModel::Extrinsic);
    }

    #[test]
    fn high_noise_full_fit_finds_a_model() {
        // 5 px noise per axis and 30 % outliers leave few 6-point samples within the 4 px band.
        // The bound is 3.5 px: over 16 sampler seeds the 90-point scene's median error spans
        // 1.97 to 3.00 px (the default seed 3.00), 300 points 0.95 to 1.86, 870 points 0.42
        // to 1.07; a failed fit is tens of pixels off.
        for (n, seed) in [(870, 1), (90, 2), (300, 3)] {
            let (pts, px, cam) = scene(n, 5.0, 0.3, seed);
            let fit = fit_camera(&pts, &px, 320, 240, &FitOptions::new())
                .unwrap_or_else(|e| panic!("{n} points: {e}"));
            let (med, _) = errors_against(&cam, &fit.camera, seed + 50);
            assert!(med < 3.5, "{n} points: median {med}");
        }
    }
}
