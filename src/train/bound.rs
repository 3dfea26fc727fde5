//! The collapsed variational bound of Titsias (2009) for one output with Gaussian noise, and its
//! gradient with respect to the kernel matrices, the noise and the constant mean.
//!
//! With `r = y - c`, `Q = Knm Kmm^-1 Kmn` and noise variance `s2`:
//!
//! ```text
//! L = log N(r | 0, Q + s2 I) - tr(Knn - Q) / (2 s2)
//! ```
//!
//! Everything is computed through `L = chol(Kmm)`, `A = L^-1 Kmn / s`, `B = I + A A^T` and
//! `LB = chol(B)`, as GPy's `var_dtc` does: `B` has eigenvalues >= 1, so its factorisation never
//! fails, and no `n x n` matrix is ever formed. The gradient is split as GPy splits it:
//! `dL/dKmm`, `dL/dKmn` and `dL/dKnn`-diagonal here, and the kernel maps those to its own
//! parameters (`kernel_grad`), so each piece can be checked on its own.

use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Accum, Mat, MatRef, Par};

use crate::gp::GpError;

/// The bound's value and its partial derivatives, all for the *maximised* `L`.
#[derive(Debug, Clone)]
pub struct BoundGrads {
    pub value: f64,
    /// `dL/dKmm`, `m x m`, symmetric: `dL = sum_ij d_kmm[i, j] dKmm[i, j]`.
    pub d_kmm: Mat<f64>,
    /// `dL/dKmn`, `m x n`.
    pub d_kmn: Mat<f64>,
    /// `dL/dKnn[i, i]`, the same for every `i`: `-1 / (2 s2)`.
    pub d_knn_diag: f64,
    /// `dL/d s2` with the kernel matrices held fixed.
    pub d_noise: f64,
    /// `dL/dc`.
    pub d_mean: f64,
}

/// The shared factorisations of one bound evaluation.
struct Factors {
    /// `chol(Kmm)`, lower, full matrix with zeros above the diagonal.
    l: Mat<f64>,
    /// `L^-1 Kmn / s`, `m x n`.
    a: Mat<f64>,
    /// `I + A A^T`.
    b: Mat<f64>,
    /// `chol(B)`, lower.
    lb: Mat<f64>,
    /// `LB^-1 A r / s`.
    c: Mat<f64>,
    /// `r = y - mean`, `n x 1`.
    r: Mat<f64>,
}

fn check(kmm: MatRef<'_, f64>, kmn: MatRef<'_, f64>, y: &[f64], noise: f64) -> Result<(), GpError> {
    let m = kmm.nrows();
    if kmm.ncols() != m {
        return Err(GpError::Dimension {
            what: "Kmm columns",
            expected: m,
            got: kmm.ncols(),
        });
    }
    if kmn.nrows() != m {
        return Err(GpError::Dimension {
            what: "Kmn rows",
            expected: m,
            got: kmn.nrows(),
        });
    }
    if kmn.ncols() != y.len() {
        return Err(GpError::Dimension {
            what: "targets",
            expected: kmn.ncols(),
            got: y.len(),
        });
    }
    if !(noise.is_finite() && noise > 0.0) {
        return Err(GpError::NotPositive {
            what: "noise",
            value: noise,
        });
    }
    Ok(())
}

fn factorise(
    kmm: MatRef<'_, f64>,
    kmn: MatRef<'_, f64>,
    y: &[f64],
    mean: f64,
    noise: f64,
) -> Result<Factors, GpError> {
    check(kmm, kmn, y, noise)?;
    let (m, n) = kmn.shape();
    let l = kmm
        .llt(faer::Side::Lower)
        .map_err(|_| GpError::NotPositiveDefinite { jitter: 0.0 })?
        .L()
        .to_owned();
    let inv_s = 1.0 / noise.sqrt();
    let mut a = kmn.to_owned();
    solve_lower_triangular_in_place(l.as_ref(), a.as_mut(), Par::Seq);
    a *= faer::Scale(inv_s);
    let mut b = Mat::<f64>::identity(m, m);
    matmul(
        b.as_mut(),
        Accum::Add,
        a.as_ref(),
        a.transpose(),
        1.0,
        Par::Seq,
    );
    let lb = b
        .llt(faer::Side::Lower)
        .map_err(|_| GpError::NotPositiveDefinite { jitter: 0.0 })?
        .L()
        .to_owned();
    let r = Mat::from_fn(n, 1, |i, _| y[i] - mean);
    let mut c = Mat::<f64>::zeros(m, 1);
    matmul(
        c.as_mut(),
        Accum::Replace,
        a.as_ref(),
        r.as_ref(),
        inv_s,
        Par::Seq,
    );
    solve_lower_triangular_in_place(lb.as_ref(), c.as_mut(), Par::Seq);
    Ok(Factors { l, a, b, lb, c, r })
}

/// `L^-T X L^-1` for symmetric `X`, symmetrised against rounding.
fn sandwich_inv(l: MatRef<'_, f64>, x: Mat<f64>) -> Mat<f64> {
    let mut t = x;
    solve_upper_triangular_in_place(l.transpose(), t.as_mut(), Par::Seq);
    let mut u = t.transpose().to_owned();
    solve_upper_triangular_in_place(l.transpose(), u.as_mut(), Par::Seq);
    let m = u.nrows();
    Mat::from_fn(m, m, |i, j| 0.5 * (u[(i, j)] + u[(j, i)]))
}

/// Evaluates the bound and its gradient. `kmm` must already carry the jitter the model uses;
/// `knn_diag` is `k(x_i, x_i)` for every row.
pub fn collapsed_bound(
    kmm: MatRef<'_, f64>,
    kmn: MatRef<'_, f64>,
    knn_diag: &[f64],
    y: &[f64],
    mean: f64,
    noise: f64,
) -> Result<BoundGrads, GpError> {
    if knn_diag.len() != y.len() {
        return Err(GpError::Dimension {
            what: "Knn diagonal",
            expected: y.len(),
            got: knn_diag.len(),
        });
    }
    let f = factorise(kmm, kmn, y, mean, noise)?;
    let (m, n) = kmn.shape();
    let nf = n as f64;
    let a_fro2: f64 = f.a.squared_norm_l2();
    let rr = f.r.squared_norm_l2();
    let cc = f.c.squared_norm_l2();
    let kdiag: f64 = knn_diag.iter().sum();
    let log_det_b: f64 = (0..m).map(|i| f.lb[(i, i)].ln()).sum::<f64>() * 2.0;
    let value = -0.5 * nf * (2.0 * std::f64::consts::PI).ln()
        - 0.5 * nf * noise.ln()
        - 0.5 * log_det_b
        - 0.5 * rr / noise
        + 0.5 * cc
        - 0.5 * kdiag / noise
        + 0.5 * a_fro2;

    // w = P^-1 Kmn r / s2 = L^-T LB^-T c: the predictive weights, mean(x) = c + k(x, Z) w.
    let mut w = f.c.clone();
    solve_upper_triangular_in_place(f.lb.transpose(), w.as_mut(), Par::Seq);
    solve_upper_triangular_in_place(f.l.transpose(), w.as_mut(), Par::Seq);
    // B^-1 = LB^-T LB^-1.
    let mut lb_inv = Mat::<f64>::identity(m, m);
    solve_lower_triangular_in_place(f.lb.as_ref(), lb_inv.as_mut(), Par::Seq);
    let mut b_inv = Mat::<f64>::zeros(m, m);
    matmul(
        b_inv.as_mut(),
        Accum::Replace,
        lb_inv.transpose(),
        lb_inv.as_ref(),
        1.0,
        Par::Seq,
    );
    let tr_b_inv: f64 = (0..m).map(|i| b_inv[(i, i)]).sum();
    let eye = Mat::<f64>::identity(m, m);
    // (Kmm^-1 - P^-1) = L^-T (I - B^-1) L^-1.
    let i_minus_binv = &eye - &b_inv;
    let m1 = sandwich_inv(f.l.as_ref(), i_minus_binv.clone());
    // Kmm^-1 - P^-1 - Kmm^-1 Kmn Knm Kmm^-1 / s2 = L^-T (I - B^-1 - (B - I)) L^-1.
    let m2 = sandwich_inv(f.l.as_ref(), &i_minus_binv - (&f.b - &eye));

    // e = r - Knm w.
    let mut e = f.r.clone();
    matmul(
        e.as_mut(),
        Accum::Add,
        kmn.transpose(),
        w.as_ref(),
        -1.0,
        Par::Seq,
    );
    let ee = e.squared_norm_l2();

    let mut d_kmm = Mat::<f64>::zeros(m, m);
    for j in 0..m {
        for i in 0..m {
            d_kmm[(i, j)] = 0.5 * m2[(i, j)] - 0.5 * w[(i, 0)] * w[(j, 0)];
        }
    }
    let inv_noise = 1.0 / noise;
    let mut d_kmn = Mat::<f64>::zeros(m, n);
    matmul(
        d_kmn.as_mut(),
        Accum::Replace,
        m1.as_ref(),
        kmn,
        inv_noise,
        Par::Seq,
    );
    matmul(
        d_kmn.as_mut(),
        Accum::Add,
        w.as_ref(),
        e.transpose(),
        inv_noise,
        Par::Seq,
    );
    let d_noise = -0.5 * nf * inv_noise
        + 0.5
            * inv_noise
            * inv_noise
            * (noise * (m as f64 - tr_b_inv) + ee + kdiag - noise * a_fro2);
    let d_mean = (0..n).map(|i| e[(i, 0)]).sum::<f64>() * inv_noise;
    if !value.is_finite() {
        return Err(GpError::NonFinite {
            what: "collapsed bound",
        });
    }
    Ok(BoundGrads {
        value,
        d_kmm,
        d_kmn,
        d_knn_diag: -0.5 * inv_noise,
        d_noise,
        d_mean,
    })
}

/// The optimal `q(u) = N(m_u, S_u)` over `u = f(Z)` for the collapsed bound:
/// `Sigma = (Kmm + Kmn Knm / s2)^-1`, `m_u = Kmm Sigma Kmn r / s2`, `S_u = Kmm Sigma Kmm`.
/// Computed as `m_u = L LB^-T c` and `S_u = V^T V` with `V = LB^-1 L^T`, so `S_u` is symmetric
/// positive semi-definite by construction. Returned row-major, as [`crate::gp::SparseGp`] takes
/// them.
pub fn optimal_q(
    kmm: MatRef<'_, f64>,
    kmn: MatRef<'_, f64>,
    y: &[f64],
    mean: f64,
    noise: f64,
) -> Result<(Vec<f64>, Vec<f64>), GpError> {
    let f = factorise(kmm, kmn, y, mean, noise)?;
    let m = kmm.nrows();
    let mut t = f.c.clone();
    solve_upper_triangular_in_place(f.lb.transpose(), t.as_mut(), Par::Seq);
    let mut q_mean = Mat::<f64>::zeros(m, 1);
    matmul(
        q_mean.as_mut(),
        Accum::Replace,
        f.l.as_ref(),
        t.as_ref(),
        1.0,
        Par::Seq,
    );
    let mut v = f.l.transpose().to_owned();
    solve_lower_triangular_in_place(f.lb.as_ref(), v.as_mut(), Par::Seq);
    let mut s = Mat::<f64>::zeros(m, m);
    matmul(
        s.as_mut(),
        Accum::Replace,
        v.transpose(),
        v.as_ref(),
        1.0,
        Par::Seq,
    );
    let q_mean: Vec<f64> = (0..m).map(|i| q_mean[(i, 0)]).collect();
    let mut q_cov = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..m {
            q_cov[i * m + j] = 0.5 * (s[(i, j)] + s[(j, i)]);
        }
    }
    Ok((q_mean, q_cov))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::gp::SeArd;

    /// A small problem with random-looking but fixed data.
    pub(crate) fn problem() -> (Mat<f64>, Mat<f64>, Vec<f64>, Vec<f64>, f64, f64) {
        let k = SeArd::new(1.3, vec![0.8, 1.4]).unwrap();
        let x: Vec<f64> = (0..14)
            .map(|i| ((i * 37 % 11) as f64 / 5.0) - 1.0)
            .collect();
        let z = vec![-0.7, 0.2, 0.4, -0.9, 0.9, 0.8];
        let y: Vec<f64> = (0..7).map(|i| (i as f64 * 0.9).sin() + 0.3).collect();
        let mut kmm = k.cross(&z, &z);
        for i in 0..3 {
            kmm[(i, i)] += 1e-6;
        }
        let kmn = k.cross(&z, &x);
        let kdiag = vec![1.3; 7];
        (kmm, kmn, kdiag, y, 0.25, 0.15)
    }

    /// The bound from its definition with dense `n x n` algebra (no Woodbury, no `B`).
    fn dense_bound(
        kmm: &Mat<f64>,
        kmn: &Mat<f64>,
        kdiag: &[f64],
        y: &[f64],
        mean: f64,
        noise: f64,
    ) -> f64 {
        let n = y.len();
        let kinv_kmn = kmm.llt(faer::Side::Lower).unwrap().solve(kmn);
        let q = kmn.transpose() * &kinv_kmn;
        let mut c = q.clone();
        for i in 0..n {
            c[(i, i)] += noise;
        }
        let llt = c.llt(faer::Side::Lower).unwrap();
        let r = Mat::from_fn(n, 1, |i, _| y[i] - mean);
        let alpha = llt.solve(&r);
        let quad: f64 = (0..n).map(|i| r[(i, 0)] * alpha[(i, 0)]).sum();
        let logdet: f64 = (0..n).map(|i| llt.L()[(i, i)].ln()).sum::<f64>() * 2.0;
        let tr: f64 = (0..n).map(|i| kdiag[i] - q[(i, i)]).sum();
        -0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln()
            - 0.5 * logdet
            - 0.5 * quad
            - 0.5 * tr / noise
    }

    use faer::linalg::solvers::Solve;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn value_matches_the_dense_definition() {
        let (kmm, kmn, kdiag, y, mean, noise) = problem();
        let g = collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y, mean, noise).unwrap();
        let d = dense_bound(&kmm, &kmn, &kdiag, &y, mean, noise);
        assert!(close(g.value, d, 1e-10), "{} vs {d}", g.value);
    }

    const H: f64 = 1e-6;

    #[test]
    fn d_kmm_matches_central_differences() {
        let (kmm, kmn, kdiag, y, mean, noise) = problem();
        let g = collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y, mean, noise).unwrap();
        let m = kmm.nrows();
        for i in 0..m {
            for j in 0..=i {
                // A symmetric perturbation of entries (i, j) and (j, i).
                let eval = |h: f64| {
                    let mut k = kmm.clone();
                    k[(i, j)] += h;
                    if i != j {
                        k[(j, i)] += h;
                    }
                    dense_bound(&k, &kmn, &kdiag, &y, mean, noise)
                };
                let fd = (eval(H) - eval(-H)) / (2.0 * H);
                let an = if i == j {
                    g.d_kmm[(i, i)]
                } else {
                    g.d_kmm[(i, j)] + g.d_kmm[(j, i)]
                };
                assert!(close(an, fd, 1e-6), "Kmm[{i},{j}]: {an} vs {fd}");
            }
        }
    }

    #[test]
    fn d_kmn_matches_central_differences() {
        let (kmm, kmn, kdiag, y, mean, noise) = problem();
        let g = collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y, mean, noise).unwrap();
        for i in 0..kmn.nrows() {
            for j in 0..kmn.ncols() {
                let eval = |h: f64| {
                    let mut k = kmn.clone();
                    k[(i, j)] += h;
                    dense_bound(&kmm, &k, &kdiag, &y, mean, noise)
                };
                let fd = (eval(H) - eval(-H)) / (2.0 * H);
                assert!(
                    close(g.d_kmn[(i, j)], fd, 1e-6),
                    "Kmn[{i},{j}]: {} vs {fd}",
                    g.d_kmn[(i, j)]
                );
            }
        }
    }

    #[test]
    fn d_knn_diag_noise_and_mean_match_central_differences() {
        let (kmm, kmn, kdiag, y, mean, noise) = problem();
        let g = collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y, mean, noise).unwrap();
        for i in 0..kdiag.len() {
            let eval = |h: f64| {
                let mut k = kdiag.clone();
                k[i] += h;
                dense_bound(&kmm, &kmn, &k, &y, mean, noise)
            };
            let fd = (eval(H) - eval(-H)) / (2.0 * H);
            assert!(
                close(g.d_knn_diag, fd, 1e-6),
                "Knn[{i}]: {} vs {fd}",
                g.d_knn_diag
            );
        }
        let fd = (dense_bound(&kmm, &kmn, &kdiag, &y, mean, noise + H)
            - dense_bound(&kmm, &kmn, &kdiag, &y, mean, noise - H))
            / (2.0 * H);
        assert!(close(g.d_noise, fd, 1e-6), "noise: {} vs {fd}", g.d_noise);
        let fd = (dense_bound(&kmm, &kmn, &kdiag, &y, mean + H, noise)
            - dense_bound(&kmm, &kmn, &kdiag, &y, mean - H, noise))
            / (2.0 * H);
        assert!(close(g.d_mean, fd, 1e-6), "mean: {} vs {fd}", g.d_mean);
    }

    #[test]
    fn optimal_q_is_the_closed_form_posterior() {
        let (kmm, kmn, _, y, mean, noise) = problem();
        let (qm, qc) = optimal_q(kmm.as_ref(), kmn.as_ref(), &y, mean, noise).unwrap();
        let m = kmm.nrows();
        // Sigma = (Kmm + Kmn Knm / s2)^-1 directly.
        let p = &kmm + (&kmn * kmn.transpose()) * faer::Scale(1.0 / noise);
        let sigma = p
            .llt(faer::Side::Lower)
            .unwrap()
            .solve(Mat::<f64>::identity(m, m));
        let r = Mat::from_fn(y.len(), 1, |i, _| y[i] - mean);
        let mu = &kmm * &sigma * &kmn * &r * faer::Scale(1.0 / noise);
        let s = &kmm * &sigma * &kmm;
        for i in 0..m {
            assert!(
                close(qm[i], mu[(i, 0)], 1e-9),
                "{} vs {}",
                qm[i],
                mu[(i, 0)]
            );
            for j in 0..m {
                assert!(close(qc[i * m + j], s[(i, j)], 1e-9));
            }
        }
    }

    #[test]
    fn rejects_bad_shapes_and_noise() {
        let (kmm, kmn, kdiag, y, mean, _) = problem();
        assert!(collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y[..3], mean, 0.1).is_err());
        assert!(collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y, mean, 0.0).is_err());
        assert!(collapsed_bound(kmm.as_ref(), kmn.as_ref(), &kdiag, &y, mean, f64::NAN).is_err());
        let bad = Mat::<f64>::zeros(3, 3);
        assert!(matches!(
            collapsed_bound(bad.as_ref(), kmn.as_ref(), &kdiag, &y, mean, 0.1),
            Err(GpError::NotPositiveDefinite { .. })
        ));
    }
}
