//! A small dense Levenberg-Marquardt least-squares solver for the geometric
//! refinements (circle, ellipse, sphere, tilt-aware level fit).
//!
//! Written here rather than taken from a crate: the problems have 4 to 8
//! parameters, the `levenberg-marquardt` crate pins its own nalgebra major
//! version, and fifty lines of damped Gauss-Newton with Marquardt's diagonal
//! scaling are easier to audit than a version-matching dependency.

use nalgebra::{DMatrix, DVector};

/// A least-squares problem: minimise `sum r_i(p)^2`.
pub(crate) trait LeastSquares {
    fn n_params(&self) -> usize;
    fn n_residuals(&self) -> usize;
    fn residuals(&self, p: &[f64], r: &mut [f64]);
    /// Row i = d r_i / d p. Default: central differences.
    fn jacobian(&self, p: &[f64], j: &mut DMatrix<f64>) {
        let n = self.n_residuals();
        let mut rp = vec![0.0; n];
        let mut rm = vec![0.0; n];
        let mut q = p.to_vec();
        for k in 0..p.len() {
            let h = 1e-6 * p[k].abs().max(1e-3);
            q[k] = p[k] + h;
            self.residuals(&q, &mut rp);
            q[k] = p[k] - h;
            self.residuals(&q, &mut rm);
            q[k] = p[k];
            for i in 0..n {
                j[(i, k)] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
    }
}

pub(crate) struct LmOutcome {
    pub params: Vec<f64>,
    /// `J^T J` at the solution (for conditioning).
    pub jtj: DMatrix<f64>,
    /// Final residuals.
    pub residuals: Vec<f64>,
}

fn cost(r: &[f64]) -> f64 {
    r.iter().map(|v| v * v).sum()
}

/// Minimise from `p0`. Never fails: returns the best point reached (the
/// callers judge the result by its residuals and conditioning).
pub(crate) fn minimize<P: LeastSquares>(prob: &P, p0: Vec<f64>, max_iter: usize) -> LmOutcome {
    let (n, m) = (prob.n_residuals(), prob.n_params());
    let mut p = p0;
    let mut r = vec![0.0; n];
    prob.residuals(&p, &mut r);
    let mut c = cost(&r);
    let mut j = DMatrix::<f64>::zeros(n, m);
    prob.jacobian(&p, &mut j);
    let mut jtj = j.tr_mul(&j);
    let mut g = j.tr_mul(&DVector::from_column_slice(&r));
    let mut lambda = 1e-3;
    let mut r_new = vec![0.0; n];
    let mut q = vec![0.0; m];
    for _ in 0..max_iter {
        if !c.is_finite() || c == 0.0 {
            break;
        }
        let mut a = jtj.clone();
        for i in 0..m {
            let d = jtj[(i, i)].max(1e-300);
            a[(i, i)] += lambda * d;
        }
        let step = match a.cholesky() {
            Some(ch) => ch.solve(&(-&g)),
            None => {
                lambda *= 10.0;
                if lambda > 1e16 {
                    break;
                }
                continue;
            }
        };
        for i in 0..m {
            q[i] = p[i] + step[i];
        }
        prob.residuals(&q, &mut r_new);
        let c_new = cost(&r_new);
        if c_new.is_finite() && c_new < c {
            let small_step = step
                .iter()
                .zip(&p)
                .all(|(s, v)| s.abs() <= 1e-12 * (v.abs() + 1e-12));
            let small_gain = c - c_new <= 1e-12 * c;
            p.copy_from_slice(&q);
            std::mem::swap(&mut r, &mut r_new);
            c = c_new;
            prob.jacobian(&p, &mut j);
            jtj = j.tr_mul(&j);
            g = j.tr_mul(&DVector::from_column_slice(&r));
            lambda = (lambda / 3.0).max(1e-12);
            if small_step || small_gain {
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e16 {
                break;
            }
        }
    }
    LmOutcome {
        params: p,
        jtj,
        residuals: r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Line {
        x: Vec<f64>,
        y: Vec<f64>,
    }
    impl LeastSquares for Line {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            self.x.len()
        }
        fn residuals(&self, p: &[f64], r: &mut [f64]) {
            for ((ri, x), y) in r.iter_mut().zip(&self.x).zip(&self.y) {
                *ri = p[0] * (p[1] * x).exp() - y;
            }
        }
    }

    #[test]
    fn recovers_exponential() {
        let x: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
        let y = x.iter().map(|v| 3.0 * (-0.7 * v).exp()).collect();
        let out = minimize(&Line { x, y }, vec![1.0, 0.0], 200);
        assert!((out.params[0] - 3.0).abs() < 1e-10, "{:?}", out.params);
        assert!((out.params[1] + 0.7).abs() < 1e-10, "{:?}", out.params);
    }
}
