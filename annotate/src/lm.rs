//! Levenberg-Marquardt on a residual function with a numerical Jacobian: the refinement step
//! of every camera fit (full camera, extrinsic only, extrinsic and focal length).

use nalgebra::{DMatrix, DVector};

/// Minimise the sum of squared residuals `f(params, out)` (`out` has `residuals` entries) from
/// `params`, with central-difference derivatives. Returns the refined parameters.
pub(crate) fn minimise<F>(mut prm: Vec<f64>, residuals: usize, f: F) -> Vec<f64>
where
    F: Fn(&[f64], &mut [f64]),
{
    let m = prm.len();
    let n = residuals;
    let mut r = vec![0.0; n];
    let mut ra = vec![0.0; n];
    let mut rb = vec![0.0; n];
    f(&prm, &mut r);
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    let mut jac = DMatrix::<f64>::zeros(n, m);
    for _ in 0..100 {
        for j in 0..m {
            let h = 1e-6 * prm[j].abs().max(1e-3);
            let mut a = prm.clone();
            let mut b = prm.clone();
            a[j] += h;
            b[j] -= h;
            f(&a, &mut ra);
            f(&b, &mut rb);
            for i in 0..n {
                jac[(i, j)] = (ra[i] - rb[i]) / (2.0 * h);
            }
        }
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let g = &jt * DVector::from_column_slice(&r);
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for d in 0..m {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let cand: Vec<f64> = prm.iter().zip(step.iter()).map(|(p, s)| p + s).collect();
            f(&cand, &mut ra);
            let c2: f64 = ra.iter().map(|v| v * v).sum();
            if c2 < cost {
                let rel = (cost - c2) / cost.max(1e-300);
                prm = cand;
                std::mem::swap(&mut r, &mut ra);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_an_exponential() {
        // y = a exp(b x) sampled exactly: LM recovers (a, b) from a poor start.
        let xs: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
        let ys: Vec<f64> = xs.iter().map(|x| 2.5 * (-1.3 * x).exp()).collect();
        let p = minimise(vec![1.0, 0.0], xs.len(), |p, out| {
            for (i, (x, y)) in xs.iter().zip(&ys).enumerate() {
                out[i] = p[0] * (p[1] * x).exp() - y;
            }
        });
        assert!(
            (p[0] - 2.5).abs() < 1e-6 && (p[1] + 1.3).abs() < 1e-6,
            "{p:?}"
        );
    }
}
