//! The SE-ARD kernel's matrices for a fit and the chain rule from `dL/dKmm`, `dL/dKmn` and
//! `dL/dKnn`-diagonal to the kernel's own parameters: log-lengthscales, log-outputscale and the
//! inducing inputs `Z`.
//!
//! With `k(a, b) = s exp(-0.5 sum_k (a_k - b_k)^2 / l_k^2)`:
//!
//! ```text
//! dk/dlog s   = k
//! dk/dlog l_k = k (a_k - b_k)^2 / l_k^2
//! dk/da_k     = -k (a_k - b_k) / l_k^2
//! ```
//!
//! `Kmm` carries a jitter proportional to `s` (`Kmm = k(Z, Z) + rel s I`), so `dKmm/dlog s` is
//! `Kmm` itself, jitter included, and the model's objective stays smooth in `s`.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use envdrift_core::gp::{SeArd, kernel_sum};

/// The gradient of a scalar with respect to the kernel's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelGrads {
    pub d_log_lengthscales: Vec<f64>,
    pub d_log_outputscale: f64,
    /// `m x d`, row-major like `Z`.
    pub d_inducing: Vec<f64>,
}

/// faer's AVX-512 kernels can leave the upper halves of the vector registers dirty; the scalar
/// (SSE) code that follows, glibc's `exp` above all, then runs several times slower (measured:
/// 5x on a whole fit). A tiny faer reduction, compiled with AVX and so ending in `vzeroupper`,
/// clears that state without `unsafe`.
fn clear_upper_simd_state() {
    std::hint::black_box(Mat::<f64>::zeros(8, 8).sum());
}

/// `k(Z, Z) + rel_jitter * s * I` (`m x m`) for row-major `z`.
pub fn kmm(kernel: &SeArd, z: &[f64], rel_jitter: f64) -> Mat<f64> {
    let mut k = kernel.cross(z, z);
    let j = rel_jitter * kernel.outputscale;
    for i in 0..k.nrows() {
        k[(i, i)] += j;
    }
    k
}

/// `k(Z, X)` (`m x n`) for row-major `z` and `x`.
pub fn kmn(kernel: &SeArd, z: &[f64], x: &[f64]) -> Mat<f64> {
    let d = kernel.dim().max(1);
    let mut k = Mat::<f64>::zeros(z.len() / d, x.len() / d);
    let zs = scaled_inducing(kernel, z);
    kmn_into(kernel, &zs, x, k.as_mut());
    k
}

/// `Z` divided by the lengthscales, row-major: computed once per evaluation for
/// [`kmn_into`], whose inner loop is then a plain squared distance.
pub fn scaled_inducing(kernel: &SeArd, z: &[f64]) -> Vec<f64> {
    let d = kernel.dim().max(1);
    z.chunks_exact(d)
        .flat_map(|row| row.iter().zip(&kernel.lengthscales).map(|(v, l)| v / l))
        .collect()
}

/// Writes `k(Z, X)` into `out` (`m x n_block`) for the rows `x` (row-major) of one block, from
/// the [`scaled_inducing`] `zs`. The distances are a scalar loop per column; the column's
/// exponentials are vectorised (`gp::kernel_sum::scaled_gaussians`).
pub fn kmn_into(kernel: &SeArd, zs: &[f64], x: &[f64], mut out: MatMut<'_, f64>) {
    let d = kernel.dim().max(1);
    let mut xs = vec![0.0; d];
    clear_upper_simd_state();
    for (j, xj) in x.chunks_exact(d).enumerate().take(out.ncols()) {
        for ((s, v), l) in xs.iter_mut().zip(xj).zip(&kernel.lengthscales) {
            *s = v / l;
        }
        let Some(col) = out.as_mut().col_mut(j).try_as_col_major_mut() else {
            continue;
        };
        let col = col.as_slice_mut();
        for (c, zi) in col.iter_mut().zip(zs.chunks_exact(d)) {
            *c = zi.iter().zip(&xs).map(|(a, b)| (a - b) * (a - b)).sum();
        }
        kernel_sum::scaled_gaussians(col, kernel.outputscale);
    }
}

/// The sums over rows of `W = dL/dKmn .* Kmn` that the kernel's gradient takes from `Kmn`:
/// `rowsum(W)` (`m`), `W X` (`m x d`) and `sum_j colsum(W)_j x_jk^2` (`d`). Like
/// [`super::bound::RowSums`], one block's sums add to another's, so the rows can be taken in
/// blocks on several threads.
#[derive(Debug, Clone)]
pub struct KmnSums {
    row_sum: Vec<f64>,
    wx: Mat<f64>,
    cx2: Vec<f64>,
}

impl KmnSums {
    /// One block's sums: `x` is its rows (`n_block x d`, any layout), `kmn` its columns of
    /// `Kmn`; `w` holds the block's `dL/dKmn` on entry and `W` on return.
    pub fn of_block(x: MatRef<'_, f64>, kmn: MatRef<'_, f64>, mut w: MatMut<'_, f64>) -> Self {
        let (m, n) = kmn.shape();
        let d = x.ncols();
        let mut row_sum = vec![0.0; m];
        let mut col_sum = vec![0.0; n];
        // One pass down the columns (contiguous in faer's column-major layout).
        for (j, cs) in col_sum.iter_mut().enumerate() {
            let kc = kmn.col(j);
            let mut acc = 0.0;
            let mut wc = w.as_mut().col_mut(j);
            for (i, rs) in row_sum.iter_mut().enumerate() {
                let v = wc[i] * kc[i];
                wc[i] = v;
                *rs += v;
                acc += v;
            }
            *cs = acc;
        }
        let mut wx = Mat::<f64>::zeros(m, d);
        matmul(wx.as_mut(), Accum::Replace, w.as_ref(), x, 1.0, Par::Seq);
        let cx2 = (0..d)
            .map(|k| {
                let xk = x.col(k);
                (0..n).map(|j| col_sum[j] * xk[j] * xk[j]).sum::<f64>()
            })
            .collect();
        Self { row_sum, wx, cx2 }
    }

    /// Adds another block's sums.
    pub fn add(&mut self, other: &Self) {
        for (a, b) in self.row_sum.iter_mut().zip(&other.row_sum) {
            *a += b;
        }
        self.wx += &other.wx;
        for (a, b) in self.cx2.iter_mut().zip(&other.cx2) {
            *a += b;
        }
    }
}

/// Maps `dL/dKmm`, `dL/dKmn` and the (uniform) `dL/dKnn[i,i]` to the kernel parameters.
/// `kmm_matrix` and `kmn_matrix` are the matrices the bound saw (`Kmm` with its jitter); `x` is
/// `n x d` column-major for the one matrix product this needs.
#[allow(clippy::too_many_arguments)]
pub fn se_ard_grads(
    kernel: &SeArd,
    z: &[f64],
    x: MatRef<'_, f64>,
    kmm_matrix: MatRef<'_, f64>,
    kmn_matrix: &Mat<f64>,
    d_kmm: MatRef<'_, f64>,
    d_kmn: &Mat<f64>,
    d_knn_diag: f64,
) -> KernelGrads {
    let mut w = d_kmn.clone();
    let sums = KmnSums::of_block(x, kmn_matrix.as_ref(), w.as_mut());
    se_ard_grads_from_sums(
        kernel,
        z,
        kmn_matrix.ncols(),
        &sums,
        kmm_matrix,
        d_kmm,
        d_knn_diag,
    )
}

/// The same map from all `n` rows' [`KmnSums`] and `Kmm`'s part.
pub fn se_ard_grads_from_sums(
    kernel: &SeArd,
    z: &[f64],
    n: usize,
    sums: &KmnSums,
    kmm_matrix: MatRef<'_, f64>,
    d_kmm: MatRef<'_, f64>,
    d_knn_diag: f64,
) -> KernelGrads {
    let d = kernel.dim();
    let m = sums.row_sum.len();
    let inv_l2: Vec<f64> = kernel.lengthscales.iter().map(|l| 1.0 / (l * l)).collect();
    let mut d_ls = vec![0.0; d];
    let mut d_z = vec![0.0; m * d];
    let mut d_s = d_knn_diag * n as f64 * kernel.outputscale;

    // Kmn: the sums over j via rowsum(W) and W X.
    let (row_sum, wx) = (&sums.row_sum, &sums.wx);
    d_s += row_sum.iter().sum::<f64>();
    for k in 0..d {
        let mut acc = 0.0;
        for i in 0..m {
            let zik = z[i * d + k];
            acc += zik * zik * row_sum[i] - 2.0 * zik * wx[(i, k)];
            d_z[i * d + k] -= (zik * row_sum[i] - wx[(i, k)]) * inv_l2[k];
        }
        acc += sums.cx2[k];
        d_ls[k] += acc * inv_l2[k];
    }

    // Kmm: both arguments are Z; entry (a, b) moves with z_a and z_b.
    clear_upper_simd_state();
    for a in 0..m {
        for b in 0..m {
            let wab = d_kmm[(a, b)] * kmm_matrix[(a, b)];
            d_s += wab;
            if a == b {
                continue;
            }
            // (G_ab + G_ba) K_ab is the weight on z_a for the symmetric pair.
            let sym = (d_kmm[(a, b)] + d_kmm[(b, a)]) * kmm_matrix[(a, b)];
            for k in 0..d {
                let diff = z[a * d + k] - z[b * d + k];
                d_ls[k] += wab * diff * diff * inv_l2[k];
                d_z[a * d + k] -= sym * diff * inv_l2[k];
            }
        }
    }
    KernelGrads {
        d_log_lengthscales: d_ls,
        d_log_outputscale: d_s,
        d_inducing: d_z,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fixed weights `G` turn the kernel matrices into a scalar whose gradient the map must give:
    /// `f = sum G_mm .* Kmm + sum G_mn .* Kmn + g sum diag Knn`.
    struct Case {
        d: usize,
        x: Vec<f64>,
        z: Vec<f64>,
        g_mm: Mat<f64>,
        g_mn: Mat<f64>,
        g_diag: f64,
        rel: f64,
    }

    fn case() -> Case {
        let (n, m, d) = (6, 4, 3);
        let x = (0..n * d)
            .map(|i| ((i * 29 % 13) as f64 / 6.0) - 1.0)
            .collect();
        let z = (0..m * d)
            .map(|i| ((i * 17 % 7) as f64 / 3.0) - 1.0)
            .collect();
        // A deliberately non-symmetric G_mm exercises the symmetric-pair handling.
        let g_mm = Mat::from_fn(m, m, |i, j| ((i * 3 + j * 5) % 7) as f64 / 7.0 - 0.4);
        let g_mn = Mat::from_fn(m, n, |i, j| ((i * 5 + j * 3) % 11) as f64 / 11.0 - 0.5);
        Case {
            d,
            x,
            z,
            g_mm,
            g_mn,
            g_diag: -0.7,
            rel: 1e-3,
        }
    }

    fn scalar(c: &Case, kernel: &SeArd, z: &[f64]) -> f64 {
        let kmm = kmm(kernel, z, c.rel);
        let kmn = kmn(kernel, z, &c.x);
        let n = c.x.len() / c.d;
        let mut f = c.g_diag * n as f64 * kernel.outputscale;
        for i in 0..kmm.nrows() {
            for j in 0..kmm.ncols() {
                f += c.g_mm[(i, j)] * kmm[(i, j)];
            }
        }
        for i in 0..kmn.nrows() {
            for j in 0..kmn.ncols() {
                f += c.g_mn[(i, j)] * kmn[(i, j)];
            }
        }
        f
    }

    fn grads(c: &Case, kernel: &SeArd) -> KernelGrads {
        let n = c.x.len() / c.d;
        let xm = Mat::from_fn(n, c.d, |i, k| c.x[i * c.d + k]);
        let kmm_m = kmm(kernel, &c.z, c.rel);
        let kmn_m = kmn(kernel, &c.z, &c.x);
        se_ard_grads(
            kernel,
            &c.z,
            xm.as_ref(),
            kmm_m.as_ref(),
            &kmn_m,
            c.g_mm.as_ref(),
            &c.g_mn,
            c.g_diag,
        )
    }

    const H: f64 = 1e-6;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-7 * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn kmn_matches_the_kernel_formula() {
        let c = case();
        let k = SeArd::new(1.7, vec![0.6, 1.1, 2.0]).unwrap();
        let fast = kmn(&k, &c.z, &c.x);
        let slow = k.cross(&c.z, &c.x);
        for i in 0..fast.nrows() {
            for j in 0..fast.ncols() {
                assert!((fast[(i, j)] - slow[(i, j)]).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn log_lengthscale_and_outputscale_match_central_differences() {
        let c = case();
        let k = SeArd::new(1.7, vec![0.6, 1.1, 2.0]).unwrap();
        let g = grads(&c, &k);
        for dim in 0..c.d {
            let eval = |h: f64| {
                let mut kk = k.clone();
                kk.lengthscales[dim] *= h.exp();
                scalar(&c, &kk, &c.z)
            };
            let fd = (eval(H) - eval(-H)) / (2.0 * H);
            assert!(
                close(g.d_log_lengthscales[dim], fd),
                "log l[{dim}]: {} vs {fd}",
                g.d_log_lengthscales[dim]
            );
        }
        let eval = |h: f64| {
            let mut kk = k.clone();
            kk.outputscale *= h.exp();
            scalar(&c, &kk, &c.z)
        };
        let fd = (eval(H) - eval(-H)) / (2.0 * H);
        assert!(
            close(g.d_log_outputscale, fd),
            "log s: {} vs {fd}",
            g.d_log_outputscale
        );
    }

    #[test]
    fn inducing_inputs_match_central_differences() {
        let c = case();
        let k = SeArd::new(1.7, vec![0.6, 1.1, 2.0]).unwrap();
        let g = grads(&c, &k);
        for p in 0..c.z.len() {
            let eval = |h: f64| {
                let mut z = c.z.clone();
                z[p] += h;
                scalar(&c, &k, &z)
            };
            let fd = (eval(H) - eval(-H)) / (2.0 * H);
            assert!(
                close(g.d_inducing[p], fd),
                "Z[{p}]: {} vs {fd}",
                g.d_inducing[p]
            );
        }
    }
}
