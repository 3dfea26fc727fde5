//! The predictive mean's inner sum, `sum_j alpha_j exp(-r_j / 2)` with
//! `r_j = sum_k (x_k - z_kj)^2`, over inducing points laid out dimension-major and padded to a
//! multiple of [`LANES`]: the distances accumulate dimension by dimension over blocks of 32
//! points, four to a SIMD register, and the exponential is evaluated four at a time.
//!
//! Runtime CPU dispatch through `pulp` (faer's SIMD layer): AVX2 + FMA when the CPU has them
//! (`pulp::x86::V3`), else a scalar loop over the same layout. The vector exponential is ours
//! (pulp has none): range reduction `x = n ln 2 + r`, `|r| <= ln 2 / 2`, a degree-13 Taylor
//! polynomial for `e^r` by Estrin's scheme (truncation below 1e-17 relative), and `2^n` built
//! in the exponent bits. Its error is a few ulp, against `f64::exp`'s correctly rounded-or-so result; the
//! agreement of whole predictions with the scalar path is tested at 1e-12 relative.

/// Inducing points per vector: the cache is padded to a multiple of this.
pub const LANES: usize = 4;

/// Points padded up to whole vectors.
pub const fn padded(m: usize) -> usize {
    m.div_ceil(LANES) * LANES
}

/// `sum_j alpha[j] * exp(-0.5 * sum_k (x[k] * il[k] - z[k * mp + j])^2)` for `j < mp`,
/// where `mp = alpha.len()` is a multiple of [`LANES`] and padding has `alpha = 0`. `x` and
/// `il` (inverse lengthscales) have one entry per input dimension.
#[inline]
pub fn weighted_kernel_sum(z: &[f64], x: &[f64], il: &[f64], alpha: &[f64]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return simd.vectorize(|| v3::sum(simd, z, x, il, alpha));
    }
    scalar(z, x, il, alpha)
}

/// `sum_j alpha[j] * exp(-0.5 * max(0, xnorm + znorm[j] - 2 cross[j]))`: the same weighted
/// kernel sum from the expanded distance `|x|² + |z_j|² - 2 x·z_j`, whose cross terms a batch
/// computes in one matrix product (`batch.rs`). Lengths as for [`weighted_kernel_sum`]
/// (`alpha.len()` a multiple of [`LANES`], padding weighted 0); the clamp keeps a distance
/// that cancels to a tiny negative number at 0.
#[inline]
pub fn weighted_gaussian_sum(cross: &[f64], znorm: &[f64], xnorm: f64, alpha: &[f64]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return simd.vectorize(|| v3::gaussian_sum(simd, cross, znorm, xnorm, alpha));
    }
    alpha
        .iter()
        .zip(cross)
        .zip(znorm)
        .map(|((a, c), z)| a * (-0.5 * (xnorm + z - 2.0 * c).max(0.0)).exp())
        .sum()
}

/// `v[j] <- s * exp(-v[j] / 2)` for squared scaled distances `v[j] >= 0`: a column of a fit's
/// `k(Z, X)` (`train::kernel_grad`), whose `m x n` exponentials were the largest single cost
/// of a fit after the matrix products, glibc's scalar `exp` taking 15% of it. Four at a time
/// on AVX2 + FMA, the same exponential as the predictive mean's; scalar elsewhere and for the
/// tail. A distance whose exponential underflows gives exactly 0 on both paths.
pub fn scaled_gaussians(v: &mut [f64], s: f64) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        done = simd.vectorize(|| v3::scaled_gaussians(simd, v, s));
    }
    for r in v.iter_mut().skip(done) {
        // glibc's underflow path is ~50x slower than its normal one; the value is 0 anyway.
        *r = if *r < SCALAR_UNDERFLOW {
            s * (-0.5 * *r).exp()
        } else {
            0.0
        };
    }
}

/// Squared distances beyond this give `exp(-r/2) < 1e-304`: taken as exactly 0.
const SCALAR_UNDERFLOW: f64 = 1400.0;

/// The same sum, one point at a time: the fallback on CPUs without AVX2 and FMA.
pub fn scalar(z: &[f64], x: &[f64], il: &[f64], alpha: &[f64]) -> f64 {
    let mp = alpha.len();
    let mut acc = 0.0;
    for (j, a) in alpha.iter().enumerate() {
        let mut r = 0.0;
        for (k, (xk, ilk)) in x.iter().zip(il).enumerate() {
            let t = xk * ilk - z[k * mp + j];
            r += t * t;
        }
        acc += a * (-0.5 * r).exp();
    }
    acc
}

#[cfg(target_arch = "x86_64")]
mod v3 {
    use pulp::x86::V3;
    use pulp::{f64x4, u64x4};

    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split so that `n * LN2_HI` is exact for the `n` that occur (|n| < 2^11).
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    /// Below this the result is flushed to 0: `exp(-708)` is 3.3e-308, near f64's smallest
    /// normal (2.2e-308), far below any weight's ulp.
    const MIN_ARG: f64 = -708.0;
    /// `1 / k!` for k = 0 to 13: the Taylor coefficients of `e^r`.
    const INV_FACTORIAL: [f64; 14] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];

    /// Vectors (of four inducing points) per block of the dimension-major loop: eight
    /// partial-distance accumulators, which with the broadcast input and a temporary fit in
    /// AVX2's sixteen registers. Blocks of sixteen (eighteen live vectors) were 12-17% slower
    /// at d = 6 and 17-27% at d = 22, side by side (docs/performance-history.md).
    const BLOCK: usize = 8;

    #[inline(always)]
    pub fn sum(simd: V3, z: &[f64], x: &[f64], il: &[f64], alpha: &[f64]) -> f64 {
        let vectors = alpha.len() / super::LANES;
        let mut acc = simd.splat_f64x4(0.0);
        let mut v = 0;
        while v + BLOCK <= vectors {
            acc = block::<BLOCK>(simd, z, x, il, alpha, v, acc);
            v += BLOCK;
        }
        // The rest in blocks of 4, 2 and 1, each with its trip count known at compile time.
        if v + 4 <= vectors {
            acc = block::<4>(simd, z, x, il, alpha, v, acc);
            v += 4;
        }
        if v + 2 <= vectors {
            acc = block::<2>(simd, z, x, il, alpha, v, acc);
            v += 2;
        }
        if v < vectors {
            acc = block::<1>(simd, z, x, il, alpha, v, acc);
        }
        let a: [f64; 4] = pulp::cast(acc);
        (a[0] + a[1]) + (a[2] + a[3])
    }

    /// `acc` plus the weighted exponentials of the `N` vectors from vector `v` on.
    /// Dimension-major, as the floor kernel: for each dimension one broadcast of the scaled
    /// input, then each vector's partial distance in its own chain of multiply-adds, in a
    /// register (the scalar path rounds by multiply-then-add, a few ulp of the distance
    /// apart). Vectors and dimensions are summed in index order whatever the blocking.
    #[inline(always)]
    fn block<const N: usize>(
        simd: V3,
        z: &[f64],
        x: &[f64],
        il: &[f64],
        alpha: &[f64],
        v: usize,
        mut acc: f64x4,
    ) -> f64x4 {
        let (mp, j0) = (alpha.len(), v * super::LANES);
        let mut r = [simd.splat_f64x4(0.0); N];
        for (k, (&xk, &ilk)) in x.iter().zip(il).enumerate() {
            let xs = simd.splat_f64x4(xk * ilk);
            let row = &z[k * mp + j0..k * mp + j0 + N * super::LANES];
            for (b, rb) in r.iter_mut().enumerate() {
                let t = simd.sub_f64x4(xs, load(&row[b * super::LANES..]));
                *rb = simd.mul_add_f64x4(t, t, *rb);
            }
        }
        let weights = &alpha[j0..j0 + N * super::LANES];
        for (b, rb) in r.iter().enumerate() {
            let e = exp(simd, simd.mul_f64x4(simd.splat_f64x4(-0.5), *rb));
            acc = simd.mul_add_f64x4(load(&weights[b * super::LANES..]), e, acc);
        }
        acc
    }

    #[inline(always)]
    pub fn gaussian_sum(simd: V3, cross: &[f64], znorm: &[f64], xnorm: f64, alpha: &[f64]) -> f64 {
        let mp = alpha.len().min(cross.len()).min(znorm.len());
        let mut acc = simd.splat_f64x4(0.0);
        let x = simd.splat_f64x4(xnorm);
        let zero = simd.splat_f64x4(0.0);
        let mut j = 0;
        while j + super::LANES <= mp {
            let c = load(&cross[j..j + 4]);
            let r = simd.add_f64x4(x, load(&znorm[j..j + 4]));
            let r = simd.max_f64x4(simd.negate_mul_add_f64x4(simd.splat_f64x4(2.0), c, r), zero);
            let e = exp(simd, simd.mul_f64x4(simd.splat_f64x4(-0.5), r));
            acc = simd.mul_add_f64x4(load(&alpha[j..j + 4]), e, acc);
            j += super::LANES;
        }
        let a: [f64; 4] = pulp::cast(acc);
        (a[0] + a[1]) + (a[2] + a[3])
    }

    /// Whole vectors of `v` as [`super::scaled_gaussians`] says; returns how many values it did.
    #[inline(always)]
    pub fn scaled_gaussians(simd: V3, v: &mut [f64], s: f64) -> usize {
        let (half, scale) = (simd.splat_f64x4(-0.5), simd.splat_f64x4(s));
        let whole = v.len() - v.len() % super::LANES;
        for c in v.chunks_exact_mut(super::LANES) {
            let e = exp(simd, simd.mul_f64x4(half, load(c)));
            let out: [f64; 4] = pulp::cast(simd.mul_f64x4(scale, e));
            c.copy_from_slice(&out);
        }
        whole
    }

    /// Four consecutive values as one vector: one bounds check, then a 32-byte copy that
    /// compiles to one unaligned vector load (four indexed reads, each with its own check,
    /// did not combine into one).
    #[inline(always)]
    fn load(s: &[f64]) -> f64x4 {
        let a: [f64; 4] = match s.first_chunk::<4>() {
            Some(a) => *a,
            None => [0.0; 4],
        };
        pulp::cast(a)
    }

    /// `e^x` for `x <= 0` (and moderately positive `x`), four lanes.
    #[inline(always)]
    pub fn exp(simd: V3, x: f64x4) -> f64x4 {
        let tiny = simd.cmp_lt_f64x4(x, simd.splat_f64x4(MIN_ARG));
        let x = simd.max_f64x4(x, simd.splat_f64x4(MIN_ARG));
        let n = simd.round_f64x4(simd.mul_f64x4(x, simd.splat_f64x4(LOG2E)));
        let r = simd.negate_mul_add_f64x4(n, simd.splat_f64x4(LN2_HI), x);
        let r = simd.negate_mul_add_f64x4(n, simd.splat_f64x4(LN2_LO), r);
        // e^r, |r| <= ln2/2: the Taylor polynomial to degree 13, by Estrin's scheme (pairs
        // of terms, then pairs of pairs in r^2, r^4, r^8), whose dependency chain is four
        // multiply-adds deep rather than Horner's thirteen: the exponentials of neighbouring
        // lanes' chunks then overlap instead of waiting on each other.
        let c = |k: usize| simd.splat_f64x4(INV_FACTORIAL[k]);
        let r2 = simd.mul_f64x4(r, r);
        let r4 = simd.mul_f64x4(r2, r2);
        let r8 = simd.mul_f64x4(r4, r4);
        let q = |k: usize| simd.mul_add_f64x4(c(k + 1), r, c(k));
        let (q0, q1, q2, q3, q4, q5, q6) = (q(0), q(2), q(4), q(6), q(8), q(10), q(12));
        let s0 = simd.mul_add_f64x4(q1, r2, q0);
        let s1 = simd.mul_add_f64x4(q3, r2, q2);
        let s2 = simd.mul_add_f64x4(q5, r2, q4);
        let t0 = simd.mul_add_f64x4(s1, r4, s0);
        let t1 = simd.mul_add_f64x4(q6, r4, s2);
        let p = simd.mul_add_f64x4(t1, r8, t0);
        // 2^n: n + 1023 in the exponent field. n is a whole number in [-1022, 1024): adding
        // 2^52 + 1023 puts n + 1023 in the low mantissa bits exactly.
        let biased = simd.add_f64x4(n, simd.splat_f64x4(4_503_599_627_370_496.0 + 1023.0));
        let bits: u64x4 = pulp::cast(biased);
        let bits = simd.shl_const_u64x4::<52>(bits);
        let scale: f64x4 = pulp::cast(bits);
        let y = simd.mul_f64x4(p, scale);
        simd.select_f64x4(tiny, simd.splat_f64x4(0.0), y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn layout(m: usize, d: usize, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let mp = padded(m);
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut z = vec![0.0; d * mp];
        let mut alpha = vec![0.0; mp];
        for j in 0..m {
            alpha[j] = next() * 4.0;
            for k in 0..d {
                z[k * mp + j] = next() * 6.0;
            }
        }
        let xs = (0..d).map(|_| next() * 3.0).collect();
        (z, xs, alpha)
    }

    #[test]
    fn vector_and_scalar_paths_agree() {
        for (m, d) in [
            (1, 1),
            (3, 2),
            (4, 6),
            (22, 3),
            (100, 6),
            (60, 5),
            (101, 22),
            (257, 14),
        ] {
            for seed in 0..20 {
                let (z, xs, alpha) = layout(m, d, seed);
                let il: Vec<f64> = (0..d).map(|k| 0.5 + 0.1 * k as f64).collect();
                let v = weighted_kernel_sum(&z, &xs, &il, &alpha);
                let s = scalar(&z, &xs, &il, &alpha);
                let scale: f64 = alpha.iter().map(|a| a.abs()).sum::<f64>().max(1e-300);
                assert!(
                    (v - s).abs() <= 1e-13 * scale,
                    "m {m} d {d} seed {seed}: {v} vs {s}"
                );
            }
        }
    }

    #[test]
    fn scaled_gaussians_match_the_scalar_exponential() {
        for len in 0..11 {
            let mut v: Vec<f64> = (0..len).map(|i| (i * i) as f64 * 0.73).collect();
            v.extend([0.0, 1e-300, 1399.0, 1401.0, 1500.0, 5e3]);
            let want: Vec<f64> = v.iter().map(|r| 2.5 * (-0.5 * r).exp()).collect();
            scaled_gaussians(&mut v, 2.5);
            for (g, w) in v.iter().zip(&want) {
                // Below exp(-700) a path may give 0 where the exponential is subnormal.
                assert!(
                    (g - w).abs() <= 4.0 * f64::EPSILON * w || (*w < 1e-300 && *g < 1e-300),
                    "{g} vs {w}"
                );
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    proptest! {
        #[test]
        fn the_vector_exponential_is_within_a_few_ulp(x in -745.0f64..5.0) {
            if let Some(simd) = pulp::x86::V3::try_new() {
                let got: [f64; 4] = pulp::cast(simd.vectorize(
                    || v3::exp(simd, pulp::f64x4(x, x * 0.5, x * 0.25, x * 0.125)),
                ));
                for (g, x) in got.iter().zip([x, x * 0.5, x * 0.25, x * 0.125]) {
                    let want = x.exp();
                    if x < -708.0 {
                        prop_assert!(*g == 0.0 && want <= (-708.0f64).exp());
                    } else {
                        prop_assert!((g - want).abs() <= 4.0 * f64::EPSILON * want, "{x}: {g} vs {want}");
                    }
                }
            }
        }
    }
}
