//! The minimal solver of the extrinsic-only camera fit: Grunert's three-point pose (P3P) as
//! reviewed by Haralick et al. (IJCV 1994), and the absolute orientation that turns its depths
//! into a rotation and translation.
//!
//! Input: three points in the base frame and the unit bearing vectors (camera optical frame)
//! of their pixels, known intrinsics and distortion removed. Output: up to four candidate poses
//! `camera_from_base`; RANSAC scores each on all correspondences.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// A candidate pose: `x_camera = rotation * x_base + translation`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CameraFromBase {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

/// Value of the polynomial with coefficients `c` (ascending powers) at `x`.
fn eval(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, v| acc * x + v)
}

/// Real roots of the polynomial with coefficients `c` (ascending powers), by bisection between
/// the real roots of its derivative (found the same way), inside Cauchy's bound. Multiple roots
/// where the polynomial only touches zero are not reported; that is a degenerate pose anyway.
fn real_roots(c: &[f64]) -> Vec<f64> {
    let mut c = c.to_vec();
    let scale = c.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    while c.len() > 1 && c.last().is_some_and(|v| v.abs() <= 1e-14 * scale) {
        c.pop();
    }
    if c.len() < 2 || !c.iter().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let lead = c[c.len() - 1];
    if c.len() == 2 {
        return vec![-c[0] / lead];
    }
    let bound = 1.0
        + c[..c.len() - 1]
            .iter()
            .fold(0.0f64, |a, v| a.max((v / lead).abs()));
    let deriv: Vec<f64> = c
        .iter()
        .enumerate()
        .skip(1)
        .map(|(i, v)| i as f64 * v)
        .collect();
    let mut edges = vec![-bound];
    let mut crit = real_roots(&deriv);
    crit.retain(|x| x.abs() < bound);
    crit.sort_by(f64::total_cmp);
    edges.extend(crit);
    edges.push(bound);
    let mut roots = Vec::new();
    for w in edges.windows(2) {
        let (mut a, mut b) = (w[0], w[1]);
        let (mut fa, fb) = (eval(&c, a), eval(&c, b));
        if fa == 0.0 {
            roots.push(a);
            continue;
        }
        if fa.signum() == fb.signum() {
            continue;
        }
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            let fm = eval(&c, m);
            if m <= a || m >= b || fm == 0.0 {
                a = m;
                b = m;
                break;
            }
            if fm.signum() == fa.signum() {
                a = m;
                fa = fm;
            } else {
                b = m;
            }
        }
        roots.push(0.5 * (a + b));
    }
    roots.dedup_by(|x, y| (*x - *y).abs() <= 1e-12 * (1.0 + y.abs()));
    roots
}

/// Real roots of `c[4] x^4 + c[3] x^3 + c[2] x^2 + c[1] x + c[0]`.
fn quartic_roots(c: [f64; 5]) -> Vec<f64> {
    real_roots(&c)
}

/// Rotation and translation with `cam_i = R base_i + t` in the least-squares sense (Kabsch).
pub(crate) fn absolute_orientation(
    base: &[Vector3<f64>],
    cam: &[Vector3<f64>],
) -> Option<CameraFromBase> {
    let n = base.len() as f64;
    if base.len() < 3 || base.len() != cam.len() {
        return None;
    }
    let mb = base.iter().sum::<Vector3<f64>>() / n;
    let mc = cam.iter().sum::<Vector3<f64>>() / n;
    let h: Matrix3<f64> = base
        .iter()
        .zip(cam)
        .map(|(b, c)| (c - mc) * (b - mb).transpose())
        .sum();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    let rotation = Rotation3::from_matrix_unchecked(r);
    let translation = mc - rotation * mb;
    (r.iter().all(|v| v.is_finite()) && translation.iter().all(|v| v.is_finite())).then_some(
        CameraFromBase {
            rotation,
            translation,
        },
    )
}

/// Up to four poses that put `base[i]` on the ray `bearing[i]` (unit vectors in the camera
/// frame), in front of the camera.
pub(crate) fn p3p(base: &[Vector3<f64>; 3], bearing: &[Vector3<f64>; 3]) -> Vec<CameraFromBase> {
    let aa = (base[1] - base[2]).norm_squared();
    let bb = (base[0] - base[2]).norm_squared();
    let cc = (base[0] - base[1]).norm_squared();
    if aa < 1e-12 || bb < 1e-12 || cc < 1e-12 {
        return Vec::new();
    }
    let ca = bearing[1].dot(&bearing[2]);
    let cb = bearing[0].dot(&bearing[2]);
    let cg = bearing[0].dot(&bearing[1]);
    let (caca, cbcb, cgcg) = (ca * ca, cb * cb, cg * cg);
    let q1 = (aa - cc) / bb;
    let q2 = (aa + cc) / bb;
    let q3 = (bb - cc) / bb;
    let q4 = (bb - aa) / bb;
    let a4 = (q1 - 1.0).powi(2) - 4.0 * cc / bb * caca;
    let a3 = 4.0 * (q1 * (1.0 - q1) * cb - (1.0 - q2) * ca * cg + 2.0 * cc / bb * caca * cb);
    let a2 = 2.0
        * (q1 * q1 - 1.0 + 2.0 * q1 * q1 * cbcb + 2.0 * q3 * caca - 4.0 * q2 * ca * cb * cg
            + 2.0 * q4 * cgcg);
    let a1 = 4.0 * (-q1 * (1.0 + q1) * cb + 2.0 * aa / bb * cgcg * cb - (1.0 - q2) * ca * cg);
    let a0 = (1.0 + q1).powi(2) - 4.0 * aa / bb * cgcg;
    let mut out = Vec::new();
    for v in quartic_roots([a0, a1, a2, a3, a4]) {
        if v <= 0.0 {
            continue;
        }
        let denom = 2.0 * (cg - v * ca);
        if denom.abs() < 1e-12 {
            continue;
        }
        let u = ((-1.0 + q1) * v * v - 2.0 * q1 * cb * v + 1.0 + q1) / denom;
        if u <= 0.0 {
            continue;
        }
        let s1_sq = bb / (1.0 + v * v - 2.0 * v * cb);
        if s1_sq.is_nan() || s1_sq <= 0.0 {
            continue;
        }
        let s1 = s1_sq.sqrt();
        let cam = [
            bearing[0] * s1,
            bearing[1] * (u * s1),
            bearing[2] * (v * s1),
        ];
        if let Some(pose) = absolute_orientation(base, &cam) {
            out.push(pose);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn quartic_with_known_roots() {
        // (x - 1)(x - 2)(x + 3)(x^2 + 1 has none) -> use (x-1)(x-2)(x+3)(x-0.5)
        let roots = [1.0, 2.0, -3.0, 0.5];
        // expand
        let mut c = vec![1.0];
        for r in roots {
            let mut next = vec![0.0; c.len() + 1];
            for (i, v) in c.iter().enumerate() {
                next[i] -= r * v;
                next[i + 1] += v;
            }
            c = next;
        }
        let mut found = quartic_roots([c[0], c[1], c[2], c[3], c[4]]);
        found.sort_by(f64::total_cmp);
        assert_eq!(found.len(), 4);
        for (a, b) in found.iter().zip([-3.0, 0.5, 1.0, 2.0]) {
            assert!((a - b).abs() < 1e-9, "{found:?}");
        }
        // x^4 + 1 has no real root.
        assert!(quartic_roots([1.0, 0.0, 0.0, 0.0, 1.0]).is_empty());
    }

    #[test]
    fn p3p_finds_the_true_pose_among_its_candidates() {
        let rotation = Rotation3::from(UnitQuaternion::from_euler_angles(2.1, -0.3, 0.7));
        let translation = Vector3::new(0.1, -0.2, 1.4);
        let base = [
            Vector3::new(0.4, 0.1, 0.05),
            Vector3::new(0.55, -0.2, 0.2),
            Vector3::new(0.3, 0.25, 0.3),
        ];
        let bearing = base.map(|b| (rotation * b + translation).normalize());
        let poses = p3p(&base, &bearing);
        assert!(!poses.is_empty() && poses.len() <= 4);
        let best = poses
            .iter()
            .map(|p| {
                (
                    p.rotation.angle_to(&rotation),
                    (p.translation - translation).norm(),
                )
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        assert!(
            best.0 < 1e-7 && best.1 < 1e-7,
            "{best:?} of {}",
            poses.len()
        );
        // Every candidate puts the three points on their rays.
        for p in &poses {
            for (b, f) in base.iter().zip(&bearing) {
                let c = p.rotation * b + p.translation;
                assert!(c.z > 0.0 && (c.normalize() - f).norm() < 1e-6);
            }
        }
    }
}
