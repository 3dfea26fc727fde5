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
use faer::{Accum, Mat, MatMut, MatRef, Par};

use envdrift_core::gp::GpError;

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
    /// `chol(B)`, lower.
    lb: Mat<f64>,
    /// `LB^-1 A r / s`.
    c: Mat<f64>,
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
    check_noise(noise)
}

fn check_noise(noise: f64) -> Result<(), GpError> {
    if !(noise.is_finite() && noise > 0.0) {
        return Err(GpError::NotPositive {
            what: "noise",
            value: noise,
        });
    }
    Ok(())
}

/// `chol(X)`, lower, as a full matrix with zeros above the diagonal.
pub fn cholesky(x: MatRef<'_, f64>) -> Result<Mat<f64>, GpError> {
    Ok(x.llt(faer::Side::Lower)
        .map_err(|_| GpError::NotPositiveDefinite { jitter: 0.0 })?
        .L()
        .to_owned())
}

/// The sums over rows that the bound takes from its first pass, for one block of rows or,
/// added up, for all of them. With `A = L^-1 Kmn / s` and `r = y - c`: `A A^T`, `A r`, `|r|^2`
/// and `|A|_F^2`. Only these `m x m` and `m` sized sums cross between blocks, so a fit can
/// evaluate its rows in blocks on several threads (`super::blocks`) and add the blocks' sums
/// in a fixed order: the result does not depend on the number of threads.
#[derive(Debug, Clone)]
pub struct RowSums {
    aat: Mat<f64>,
    ar: Mat<f64>,
    rr: f64,
    a_fro2: f64,
}

impl RowSums {
    /// The sums of one block: `kmn` holds its columns of `Kmn`, `y` its targets; `a` (the same
    /// shape as `kmn`) is scratch and is left holding the block's `A`.
    pub fn of_block(
        l: MatRef<'_, f64>,
        kmn: MatRef<'_, f64>,
        y: &[f64],
        mean: f64,
        inv_s: f64,
        mut a: MatMut<'_, f64>,
    ) -> Self {
        let m = kmn.nrows();
        a.copy_from(kmn);
        solve_lower_triangular_in_place(l, a.as_mut(), Par::Seq);
        a *= faer::Scale(inv_s);
        let mut aat = Mat::<f64>::zeros(m, m);
        matmul(
            aat.as_mut(),
            Accum::Replace,
            a.as_ref(),
            a.as_ref().transpose(),
            1.0,
            Par::Seq,
        );
        let r = Mat::from_fn(y.len(), 1, |i, _| y[i] - mean);
        let mut ar = Mat::<f64>::zeros(m, 1);
        matmul(
            ar.as_mut(),
            Accum::Replace,
            a.as_ref(),
            r.as_ref(),
            1.0,
            Par::Seq,
        );
        Self {
            aat,
            ar,
            rr: r.squared_norm_l2(),
            a_fro2: a.as_ref().squared_norm_l2(),
        }
    }

    /// Adds another block's sums.
    pub fn add(&mut self, other: &Self) {
        self.aat += &other.aat;
        self.ar += &other.ar;
        self.rr += other.rr;
        self.a_fro2 += other.a_fro2;
    }
}

/// The bound once every row's [`RowSums`] are in: its value, `dL/dKmm`, and what the second
/// pass over the rows needs for `dL/dKmn`.
#[derive(Debug, Clone)]
pub struct Solved {
    pub value: f64,
    pub d_kmm: Mat<f64>,
    /// `w = P^-1 Kmn r / s2`: the predictive weights, `mean(x) = c + k(x, Z) w`.
    w: Mat<f64>,
    /// `Kmm^-1 - P^-1`.
    m1: Mat<f64>,
    noise: f64,
    n: usize,
    m: usize,
    tr_b_inv: f64,
    a_fro2: f64,
    kdiag: f64,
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

/// Factorises `B = I + A A^T` from all rows' sums and evaluates the bound: `l` is `chol(Kmm)`
/// (with the model's jitter), `kdiag` the sum of `k(x_i, x_i)` over the `n` rows.
pub fn solve(
    l: MatRef<'_, f64>,
    sums: &RowSums,
    kdiag: f64,
    n: usize,
    noise: f64,
) -> Result<Solved, GpError> {
    check_noise(noise)?;
    let m = l.nrows();
    if sums.aat.nrows() != m {
        return Err(GpError::Dimension {
            what: "row sums",
            expected: m,
            got: sums.aat.nrows(),
        });
    }
    let nf = n as f64;
    let inv_s = 1.0 / noise.sqrt();
    let eye = Mat::<f64>::identity(m, m);
    let b = &eye + &sums.aat;
    let lb = cholesky(b.as_ref())?;
    let mut c = &sums.ar * faer::Scale(inv_s);
    solve_lower_triangular_in_place(lb.as_ref(), c.as_mut(), Par::Seq);
    let cc = c.squared_norm_l2();
    let log_det_b: f64 = (0..m).map(|i| lb[(i, i)].ln()).sum::<f64>() * 2.0;
    let value = -0.5 * nf * (2.0 * std::f64::consts::PI).ln()
        - 0.5 * nf * noise.ln()
        - 0.5 * log_det_b
        - 0.5 * sums.rr / noise
        + 0.5 * cc
        - 0.5 * kdiag / noise
        + 0.5 * sums.a_fro2;
    if !value.is_finite() {
        return Err(GpError::NonFinite {
            what: "collapsed bound",
        });
    }

    // w = P^-1 Kmn r / s2 = L^-T LB^-T c.
    let mut w = c;
    solve_upper_triangular_in_place(lb.transpose(), w.as_mut(), Par::Seq);
    solve_upper_triangular_in_place(l.transpose(), w.as_mut(), Par::Seq);
    // B^-1 = LB^-T LB^-1.
    let mut lb_inv = Mat::<f64>::identity(m, m);
    solve_lower_triangular_in_place(lb.as_ref(), lb_inv.as_mut(), Par::Seq);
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
    // (Kmm^-1 - P^-1) = L^-T (I - B^-1) L^-1.
    let i_minus_binv = &eye - &b_inv;
    let m1 = sandwich_inv(l, i_minus_binv.clone());
    // Kmm^-1 - P^-1 - Kmm^-1 Kmn Knm Kmm^-1 / s2 = L^-T (I - B^-1 - (B - I)) L^-1.
    let m2 = sandwich_inv(l, &i_minus_binv - (&b - &eye));
    let d_kmm = Mat::from_fn(m, m, |i, j| 0.5 * m2[(i, j)] - 0.5 * w[(i, 0)] * w[(j, 0)]);
    Ok(Solved {
        value,
        d_kmm,
        w,
        m1,
        noise,
        n,
        m,
        tr_b_inv,
        a_fro2: sums.a_fro2,
        kdiag,
    })
}

/// The second pass's sums over rows: `|e|^2` and `sum e`, with `e = r - Knm w`.
#[derive(Debug, Clone, Copy, Default)]
pub struct ResidualSums {
    pub ee: f64,
    pub e: f64,
}

impl ResidualSums {
    pub fn add(&mut self, other: &Self) {
        self.ee += other.ee;
        self.e += other.e;
    }
}

impl Solved {
    /// Writes one block's `dL/dKmn` into `d_kmn` (the shape of `kmn`, the block's columns of
    /// `Kmn`; `y` its targets) and returns the block's residual sums.
    pub fn d_kmn_block(
        &self,
        kmn: MatRef<'_, f64>,
        y: &[f64],
        mean: f64,
        mut d_kmn: MatMut<'_, f64>,
    ) -> ResidualSums {
        let inv_noise = 1.0 / self.noise;
        // e = r - Knm w.
        let mut e = Mat::from_fn(y.len(), 1, |i, _| y[i] - mean);
        matmul(
            e.as_mut(),
            Accum::Add,
            kmn.transpose(),
            self.w.as_ref(),
            -1.0,
            Par::Seq,
        );
        matmul(
            d_kmn.as_mut(),
            Accum::Replace,
            self.m1.as_ref(),
            kmn,
            inv_noise,
            Par::Seq,
        );
        matmul(
            d_kmn,
            Accum::Add,
            self.w.as_ref(),
            e.transpose(),
            inv_noise,
            Par::Seq,
        );
        ResidualSums {
            ee: e.squared_norm_l2(),
            e: (0..y.len()).map(|i| e[(i, 0)]).sum(),
        }
    }

    /// `dL/dKnn[i, i]`, the same for every `i`.
    pub fn d_knn_diag(&self) -> f64 {
        -0.5 / self.noise
    }

    /// `dL/d s2` (kernel matrices held fixed) and `dL/dc` from all rows' residual sums.
    pub fn d_noise_and_mean(&self, res: &ResidualSums) -> (f64, f64) {
        let (noise, nf) = (self.noise, self.n as f64);
        let inv_noise = 1.0 / noise;
        let d_noise = -0.5 * nf * inv_noise
            + 0.5
                * inv_noise
                * inv_noise
                * (noise * (self.m as f64 - self.tr_b_inv) + res.ee + self.kdiag
                    - noise * self.a_fro2);
        (d_noise, res.e * inv_noise)
    }
}

fn factorise(
    kmm: MatRef<'_, f64>,
    kmn: MatRef<'_, f64>,
    y: &[f64],
    mean: f64,
    noise: f64,
) -> Result<Factors, GpError> {
    check(kmm, kmn, y, noise)?;
    let l = cholesky(kmm)?;
    let inv_s = 1.0 / noise.sqrt();
    let mut a = Mat::<f64>::zeros(kmn.nrows(), kmn.ncols());
    let sums = RowSums::of_block(l.as_ref(), kmn, y, mean, inv_s, a.as_mut());
    let b = Mat::<f64>::identity(l.nrows(), l.nrows()) + &sums.aat;
    let lb = cholesky(b.as_ref())?;
    let mut c = &sums.ar * faer::Scale(inv_s);
    solve_lower_triangular_in_place(lb.as_ref(), c.as_mut(), Par::Seq);
    Ok(Factors { l, lb, c })
}

/// Evaluates the bound and its gradient over all rows at once (one block): `kmm` must already
/// carry the jitter the model uses; `knn_diag` is `k(x_i, x_i)` for every row. A fit evaluates
/// the same pieces block by block (`super::blocks`); this is their composition for one block,
/// which the tests check against the dense definition.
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
    check(kmm, kmn, y, noise)?;
    let l = cholesky(kmm)?;
    let (m, n) = kmn.shape();
    let mut scratch = Mat::<f64>::zeros(m, n);
    let sums = RowSums::of_block(
        l.as_ref(),
        kmn,
        y,
        mean,
        1.0 / noise.sqrt(),
        scratch.as_mut(),
    );
    let solved = solve(l.as_ref(), &sums, knn_diag.iter().sum(), n, noise)?;
    let res = solved.d_kmn_block(kmn, y, mean, scratch.as_mut());
    let (d_noise, d_mean) = solved.d_noise_and_mean(&res);
    Ok(BoundGrads {
        value: solved.value,
        d_knn_diag: solved.d_knn_diag(),
        d_kmm: solved.d_kmm,
        d_kmn: scratch,
        d_noise,
        d_mean,
    })
}

/// The optimal `q(u) = N(m_u, S_u)` over `u = f(Z)` for the collapsed bound:
/// `Sigma = (Kmm + Kmn Knm / s2)^-1`, `m_u = Kmm Sigma Kmn r / s2`, `S_u = Kmm Sigma Kmm`.
/// Computed as `m_u = L LB^-T c` and `S_u = V^T V` with `V = LB^-1 L^T`, so `S_u` is symmetric
/// positive semi-definite by construction. Returned row-major, as [`envdrift_core::gp::SparseGp`] takes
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
    use envdrift_core::gp::SeArd;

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
