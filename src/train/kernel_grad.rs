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
use faer::{Accum, Mat, MatRef, Par};

use crate::gp::SeArd;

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

/// Squared scaled distances beyond this give `exp(-r/2) < 1e-304`: taken as exactly 0.
const UNDERFLOW: f64 = 1400.0;

/// `k(Z, Z) + rel_jitter * s * I` (`m x m`) for row-major `z`.
pub fn kmm(kernel: &SeArd, z: &[f64], rel_jitter: f64) -> Mat<f64> {
    let mut k = kernel.cross(z, z);
    let j = rel_jitter * kernel.outputscale;
    for i in 0..k.nrows() {
        k[(i, i)] += j;
    }
    k
}

/// `k(Z, X)` (`m x n`) for row-major `z` and `x`. Scales both by the lengthscales once, so the
/// inner loop is a plain squared distance and one `exp`.
pub fn kmn(kernel: &SeArd, z: &[f64], x: &[f64]) -> Mat<f64> {
    let d = kernel.dim();
    let inv_l: Vec<f64> = kernel.lengthscales.iter().map(|l| 1.0 / l).collect();
    let scale = |p: &[f64]| -> Vec<f64> {
        p.chunks_exact(d)
            .flat_map(|row| row.iter().zip(&inv_l).map(|(v, il)| v * il))
            .collect()
    };
    let (zs, xs) = (scale(z), scale(x));
    let (m, n) = (zs.len() / d, xs.len() / d);
    let s = kernel.outputscale;
    let mut k = Mat::<f64>::zeros(m, n);
    clear_upper_simd_state();
    for (j, xj) in xs.chunks_exact(d).enumerate() {
        let col = k.col_mut(j).try_as_col_major_mut();
        let Some(col) = col else { continue };
        let col = col.as_slice_mut();
        for (c, zi) in col.iter_mut().zip(zs.chunks_exact(d)) {
            let r: f64 = zi.iter().zip(xj).map(|(a, b)| (a - b) * (a - b)).sum();
            // exp underflows past ~-708 and glibc's underflow path is ~50x slower than the
            // normal one; such a value is 0 against any outputscale anyway.
            *c = if r < UNDERFLOW {
                s * (-0.5 * r).exp()
            } else {
                0.0
            };
        }
    }
    k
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
    let d = kernel.dim();
    let (m, n) = kmn_matrix.shape();
    let inv_l2: Vec<f64> = kernel.lengthscales.iter().map(|l| 1.0 / (l * l)).collect();
    let mut d_ls = vec![0.0; d];
    let mut d_z = vec![0.0; m * d];
    let mut d_s = d_knn_diag * n as f64 * kernel.outputscale;

    // Kmn: W = dL/dKmn .* Kmn; sums over j via rowsum(W) and W X.
    // One pass down the columns (contiguous in faer's column-major layout).
    let mut w = Mat::<f64>::zeros(m, n);
    let mut row_sum = vec![0.0; m];
    let mut col_sum = vec![0.0; n];
    for (j, cs) in col_sum.iter_mut().enumerate() {
        let (gc, kc) = (d_kmn.col_as_slice(j), kmn_matrix.col_as_slice(j));
        let mut acc = 0.0;
        for (((wi, rs), g), k) in w
            .col_as_slice_mut(j)
            .iter_mut()
            .zip(row_sum.iter_mut())
            .zip(gc)
            .zip(kc)
        {
            let v = g * k;
            *wi = v;
            *rs += v;
            acc += v;
        }
        *cs = acc;
    }
    let mut wx = Mat::<f64>::zeros(m, d);
    matmul(wx.as_mut(), Accum::Replace, w.as_ref(), x, 1.0, Par::Seq);
    d_s += row_sum.iter().sum::<f64>();
    for k in 0..d {
        let mut acc = 0.0;
        for i in 0..m {
            let zik = z[i * d + k];
            acc += zik * zik * row_sum[i] - 2.0 * zik * wx[(i, k)];
            d_z[i * d + k] -= (zik * row_sum[i] - wx[(i, k)]) * inv_l2[k];
        }
        let xk = x.col(k);
        acc += (0..n).map(|j| col_sum[j] * xk[j] * xk[j]).sum::<f64>();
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
