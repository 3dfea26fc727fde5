use faer::Mat;
use faer::linalg::solvers::Solve;
use serde::{Deserialize, Serialize};

use super::kernel::positive;
use super::kernel_sum::{padded, weighted_kernel_sum};
use super::{GpError, SeArd, cholesky_jittered};

/// One output dimension's sparse variational GP: kernel, constant mean, Gaussian noise,
/// inducing inputs `Z` (`m x d`, row-major, in standardised input space), `q(u) = N(m, S)`, and
/// the prediction cache derived from them.
///
/// Build with [`SparseGp::new`], which computes the cache; a deserialised one must pass
/// [`SparseGp::validate`] before use (the model loader does this).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SparseGp {
    pub kernel: SeArd,
    /// Constant prior mean `c`.
    pub mean: f64,
    /// Gaussian likelihood noise variance (used for predictive densities, not for the mean).
    pub noise: f64,
    /// Absolute jitter added to the diagonal of `k(Z, Z)`.
    pub jitter: f64,
    pub inducing: Vec<f64>,
    pub q_mean: Vec<f64>,
    /// `S`, `m x m`, row-major.
    pub q_cov: Vec<f64>,
    cache: Cache,
}

/// Model format 4 lays this out for the vectorised mean (`kernel_sum.rs`); formats 1 to 3
/// stored `z_scaled` point-major and `alpha` unpadded, and [`SparseGp::upgrade_cache`]
/// converts them at load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Cache {
    /// `Z / l`, dimension-major (`d` rows of `padded(m)`), zero-padded: a step scales `x` once
    /// per dimension, and the distances to four points accumulate in four SIMD lanes.
    z_scaled: Vec<f64>,
    /// `1 / l` per input dimension.
    inv_lengthscales: Vec<f64>,
    /// `outputscale * K^{-1} m`, zero-padded to `padded(m)`.
    alpha: Vec<f64>,
    /// `K^{-1} - K^{-1} S K^{-1}`, row-major.
    var_b: Vec<f64>,
}

impl SparseGp {
    /// Checks every part and computes the prediction cache (one Cholesky of `k(Z, Z)`).
    /// `jitter` is the absolute diagonal jitter the fit used; pass `None` to choose one.
    pub fn new(
        kernel: SeArd,
        mean: f64,
        noise: f64,
        jitter: Option<f64>,
        inducing: Vec<f64>,
        q_mean: Vec<f64>,
        q_cov: Vec<f64>,
    ) -> Result<Self, GpError> {
        kernel.validate()?;
        let d = kernel.dim();
        let m = q_mean.len();
        check_parts(d, m, mean, noise, &inducing, &q_mean, &q_cov)?;
        let mut kzz = kernel.cross(&inducing, &inducing);
        let (llt, jitter) = match jitter {
            Some(j) => {
                if !(j.is_finite() && j >= 0.0) {
                    return Err(GpError::NotPositive {
                        what: "jitter",
                        value: j,
                    });
                }
                for i in 0..m {
                    kzz[(i, i)] += j;
                }
                let llt = kzz
                    .llt(faer::Side::Lower)
                    .map_err(|_| GpError::NotPositiveDefinite { jitter: j })?;
                (llt, j)
            }
            None => cholesky_jittered(&kzz)?,
        };
        let mut alpha = Mat::from_fn(m, 1, |i, _| q_mean[i]);
        llt.solve_in_place(&mut alpha);
        // K^{-1} S K^{-1} = (K^{-1} (K^{-1} S)^T)^T; S symmetric.
        let s = Mat::from_fn(m, m, |i, j| q_cov[i * m + j]);
        let mut kinv_s = s;
        llt.solve_in_place(&mut kinv_s);
        let mut kinv_s_kinv = kinv_s.transpose().to_owned();
        llt.solve_in_place(&mut kinv_s_kinv);
        let mut kinv = Mat::<f64>::identity(m, m);
        llt.solve_in_place(&mut kinv);
        let mut var_b = vec![0.0; m * m];
        for i in 0..m {
            for j in 0..m {
                // Symmetrise: rounding makes the two triangles differ in the last bits.
                let a = kinv[(i, j)] - kinv_s_kinv[(i, j)];
                let b = kinv[(j, i)] - kinv_s_kinv[(j, i)];
                var_b[i * m + j] = 0.5 * (a + b);
            }
        }
        let inv_lengthscales: Vec<f64> = kernel.lengthscales.iter().map(|l| 1.0 / l).collect();
        let point_major: Vec<f64> = inducing
            .chunks_exact(d)
            .flat_map(|z| z.iter().zip(&inv_lengthscales).map(|(z, il)| z * il))
            .collect();
        let alpha: Vec<f64> = (0..m).map(|i| kernel.outputscale * alpha[(i, 0)]).collect();
        let cache = Cache {
            z_scaled: dimension_major(&point_major, m, d),
            inv_lengthscales,
            alpha: pad(alpha),
            var_b,
        };
        let gp = Self {
            kernel,
            mean,
            noise,
            jitter,
            inducing,
            q_mean,
            q_cov,
            cache,
        };
        gp.validate_cache()?;
        Ok(gp)
    }

    /// Checks a deserialised GP: dimensions, finiteness, positivity, and a cache consistent
    /// with the shapes. (The snapshot checksum guards the values themselves.)
    pub fn validate(&self) -> Result<(), GpError> {
        self.kernel.validate()?;
        check_parts(
            self.input_dim(),
            self.num_inducing(),
            self.mean,
            self.noise,
            &self.inducing,
            &self.q_mean,
            &self.q_cov,
        )?;
        self.validate_cache()
    }

    /// A GP read from a model file of format 1 to 3: its cache was point-major and unpadded.
    /// Re-lays it out (the same numbers, moved), so old files serve exactly what they served.
    pub(crate) fn upgrade_cache(&mut self) -> Result<(), GpError> {
        // The layout divides by the input width: a file's kernel must have one first (the
        // model fuzz target found a format-3 file with none, which panicked here).
        self.kernel.validate()?;
        let (m, d) = (self.num_inducing(), self.input_dim());
        let c = &mut self.cache;
        for (what, v, expected) in [
            ("cache z_scaled", &c.z_scaled, m * d),
            ("cache alpha", &c.alpha, m),
        ] {
            if v.len() != expected {
                return Err(GpError::Dimension {
                    what,
                    expected,
                    got: v.len(),
                });
            }
        }
        c.z_scaled = dimension_major(&c.z_scaled, m, d);
        c.alpha = pad(std::mem::take(&mut c.alpha));
        Ok(())
    }

    /// The cache as formats 1 to 3 stored it (point-major, unpadded): for the tests that write
    /// old files.
    #[cfg(test)]
    pub(crate) fn downgrade_cache(&mut self) {
        let (m, d) = (self.num_inducing(), self.input_dim());
        let mp = padded(m);
        let c = &mut self.cache;
        let mut pm = vec![0.0; m * d];
        for j in 0..m {
            for k in 0..d {
                pm[j * d + k] = c.z_scaled[k * mp + j];
            }
        }
        c.z_scaled = pm;
        c.alpha.truncate(m);
    }

    fn validate_cache(&self) -> Result<(), GpError> {
        let (m, d) = (self.num_inducing(), self.input_dim());
        let mp = padded(m);
        let c = &self.cache;
        for (what, v, expected) in [
            ("cache z_scaled", &c.z_scaled, mp * d),
            ("cache inv_lengthscales", &c.inv_lengthscales, d),
            ("cache alpha", &c.alpha, mp),
            ("cache var_b", &c.var_b, m * m),
        ] {
            if v.len() != expected {
                return Err(GpError::Dimension {
                    what,
                    expected,
                    got: v.len(),
                });
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(GpError::NonFinite { what });
            }
        }
        // Padding must weigh nothing.
        if c.alpha[m..].iter().any(|a| *a != 0.0) {
            return Err(GpError::Invalid("cache alpha: padding is not zero".into()));
        }
        Ok(())
    }

    pub fn input_dim(&self) -> usize {
        self.kernel.dim()
    }

    /// The mean's cache: `Z / l` dimension-major and padded, `1 / l`, and the padded weights.
    pub(super) fn mean_cache(&self) -> (&[f64], &[f64], &[f64]) {
        let c = &self.cache;
        (&c.z_scaled, &c.inv_lengthscales, &c.alpha)
    }

    pub fn num_inducing(&self) -> usize {
        self.q_mean.len()
    }

    /// Latent predictive mean at a standardised input: `m` exponentials, four at a time
    /// where the CPU allows (`kernel_sum.rs`), no allocation.
    #[inline]
    pub fn predict_mean(&self, x: &[f64]) -> f64 {
        let c = &self.cache;
        self.mean + weighted_kernel_sum(&c.z_scaled, x, &c.inv_lengthscales, &c.alpha)
    }

    /// The predictive mean as envdrift computed it up to model format 3: point by point from
    /// the inducing inputs, with scalar `exp`. The reference the vectorised path is measured
    /// and checked against (benches, tests); not for serving.
    pub fn predict_mean_reference(&self, x: &[f64]) -> f64 {
        // Summed in the same order as format 3 did, one term after the other.
        let mut acc = 0.0;
        for t in self.mean_terms(x) {
            acc += t;
        }
        self.mean + acc
    }

    /// `sum_j |alpha_j k_j(x)|`: the scale of the mean's terms. Against `|mean - c|` it is the
    /// prediction's condition number (a fit that cancels large terms has one of thousands),
    /// and floating-point sums of those terms in any order agree to a few ulp of it, not of
    /// the mean. Diagnostics and tests; not for serving.
    pub fn mean_term_scale(&self, x: &[f64]) -> f64 {
        let mut acc = 0.0;
        for t in self.mean_terms(x) {
            acc += t.abs();
        }
        acc
    }

    /// The mean's terms `alpha_j k_j(x)`, point by point from the inducing inputs with scalar
    /// `exp` (format 3's way), for the two diagnostics above.
    fn mean_terms<'a>(&'a self, x: &'a [f64]) -> impl Iterator<Item = f64> + 'a {
        let c = &self.cache;
        let d = c.inv_lengthscales.len().max(1);
        self.inducing
            .chunks_exact(d)
            .zip(&c.alpha)
            .map(move |(z, a)| {
                let mut r = 0.0;
                for ((xk, zk), il) in x.iter().zip(z).zip(&c.inv_lengthscales) {
                    let t = xk * il - zk * il;
                    r += t * t;
                }
                a * (-0.5 * r).exp()
            })
    }

    /// Latent predictive mean and variance at a standardised input, allocation-free: `kbuf`
    /// (at least `m` long) receives the unit-scale kernel column `exp(-r_i / 2)`. The
    /// variance is `s - s^2 kᵀ B k` with `s` the outputscale, clamped at zero.
    #[inline]
    pub fn predict_mean_var(&self, x: &[f64], kbuf: &mut [f64]) -> (f64, f64) {
        let c = &self.cache;
        let m = self.q_mean.len();
        let mp = c.alpha.len();
        let k = &mut kbuf[..m];
        k.fill(0.0);
        // Dimension-major, as the cache is laid out: the inner loop runs over points.
        for (row, (xk, il)) in c
            .z_scaled
            .chunks_exact(mp)
            .zip(x.iter().zip(&c.inv_lengthscales))
        {
            let xs = xk * il;
            for (r, z) in k.iter_mut().zip(row) {
                let t = xs - z;
                *r += t * t;
            }
        }
        let mut acc = 0.0;
        for (kz, a) in k.iter_mut().zip(&c.alpha) {
            *kz = (-0.5 * *kz).exp();
            acc += a * *kz;
        }
        let mut quad = 0.0;
        for (row, ki) in c.var_b.chunks_exact(m).zip(k.iter()) {
            quad += ki * row.iter().zip(k.iter()).map(|(b, kj)| b * kj).sum::<f64>();
        }
        let s = self.kernel.outputscale;
        (self.mean + acc, (s - s * s * quad).max(0.0))
    }

    /// Latent predictive mean at a standardised input and its gradient with respect to that
    /// input, written into `grad` (length [`SparseGp::input_dim`]). From the cache: with
    /// `w_j = alpha_j exp(-r_j / 2)` (`alpha` holds the outputscale) and `Z / l` stored, `d mu
    /// / d x_k = -sum_j w_j (x_k / l_k - z_jk / l_k) / l_k`. Attribution calls it at an alarm
    /// (`monitor::attribution`), never per step, so it runs point by point in scalar code.
    pub fn predict_mean_grad(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        let c = &self.cache;
        let (m, mp) = (self.num_inducing(), c.alpha.len());
        grad.fill(0.0);
        let mut acc = 0.0;
        for (j, a) in c.alpha.iter().enumerate().take(m) {
            let mut r = 0.0;
            for ((xk, il), row) in x
                .iter()
                .zip(&c.inv_lengthscales)
                .zip(c.z_scaled.chunks_exact(mp))
            {
                let t = xk * il - row[j];
                r += t * t;
            }
            let w = a * (-0.5 * r).exp();
            acc += w;
            for (((g, xk), il), row) in grad
                .iter_mut()
                .zip(x)
                .zip(&c.inv_lengthscales)
                .zip(c.z_scaled.chunks_exact(mp))
            {
                *g -= w * (xk * il - row[j]) * il;
            }
        }
        self.mean + acc
    }

    /// Latent predictive variance at a standardised input: [`SparseGp::predict_mean_var`]'s,
    /// with its scratch allocated here (one `m`-vector; meant for
    /// diagnostics and densities, not the per-step path). Clamped at zero against rounding.
    pub fn predict_var(&self, x: &[f64]) -> f64 {
        let mut kbuf = vec![0.0; self.num_inducing()];
        self.predict_mean_var(x, &mut kbuf).1
    }
}

/// `m x d` row-major into `d` rows of `padded(m)`, zero-padded.
fn dimension_major(point_major: &[f64], m: usize, d: usize) -> Vec<f64> {
    let mp = padded(m);
    let mut out = vec![0.0; d * mp];
    for (j, z) in point_major.chunks_exact(d).enumerate() {
        for (k, zk) in z.iter().enumerate() {
            out[k * mp + j] = *zk;
        }
    }
    out
}

fn pad(mut v: Vec<f64>) -> Vec<f64> {
    v.resize(padded(v.len()), 0.0);
    v
}

fn check_parts(
    d: usize,
    m: usize,
    mean: f64,
    noise: f64,
    inducing: &[f64],
    q_mean: &[f64],
    q_cov: &[f64],
) -> Result<(), GpError> {
    if m == 0 {
        return Err(GpError::Invalid(
            "a sparse GP needs at least one inducing point".into(),
        ));
    }
    if !mean.is_finite() {
        return Err(GpError::NonFinite { what: "mean" });
    }
    positive("noise", noise)?;
    for (what, v, expected) in [
        ("inducing inputs", inducing, m * d),
        ("q(u) mean", q_mean, m),
        ("q(u) covariance", q_cov, m * m),
    ] {
        if v.len() != expected {
            return Err(GpError::Dimension {
                what,
                expected,
                got: v.len(),
            });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(GpError::NonFinite { what });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exact GP on a few points, written as a sparse GP whose inducing points are the data
    /// and whose q(u) is the exact posterior over f(Z): predictions must match the textbook
    /// formulas computed independently here.
    fn exact_case() -> (SparseGp, Vec<f64>, Vec<f64>, SeArd, f64) {
        let kernel = SeArd::new(1.5, vec![0.7, 1.3]).unwrap();
        let z = vec![0.0, 0.0, 1.0, 0.5, -0.5, 1.0, 0.3, -1.2];
        let y = vec![0.2, -0.4, 1.0, 0.1];
        let noise = 0.05;
        let m = 4;
        let kzz = kernel.cross(&z, &z);
        // Posterior over f(Z) given y: mean K (K + s2 I)^{-1} y, cov K - K (K + s2 I)^{-1} K.
        let mut ks = kzz.clone();
        for i in 0..m {
            ks[(i, i)] += noise;
        }
        let llt = ks.llt(faer::Side::Lower).unwrap();
        let mut w = Mat::from_fn(m, 1, |i, _| y[i]);
        llt.solve_in_place(&mut w);
        let qm: Vec<f64> = (0..m)
            .map(|i| (0..m).map(|j| kzz[(i, j)] * w[(j, 0)]).sum())
            .collect();
        let mut kinv_k = kzz.clone();
        llt.solve_in_place(&mut kinv_k);
        let qc: Vec<f64> = (0..m * m)
            .map(|ij| {
                let (i, j) = (ij / m, ij % m);
                kzz[(i, j)] - (0..m).map(|l| kzz[(i, l)] * kinv_k[(l, j)]).sum::<f64>()
            })
            .collect();
        let gp = SparseGp::new(kernel.clone(), 0.0, noise, Some(0.0), z.clone(), qm, qc).unwrap();
        (gp, z, y, kernel, noise)
    }

    #[test]
    fn matches_exact_gp_posterior() {
        let (gp, z, y, kernel, noise) = exact_case();
        let m = 4;
        let x = [0.4, 0.2];
        let kx: Vec<f64> = z.chunks(2).map(|zi| kernel.eval(&x, zi)).collect();
        let mut ks = kernel.cross(&z, &z);
        for i in 0..m {
            ks[(i, i)] += noise;
        }
        let llt = ks.llt(faer::Side::Lower).unwrap();
        let mut w = Mat::from_fn(m, 1, |i, _| y[i]);
        llt.solve_in_place(&mut w);
        let mean: f64 = (0..m).map(|i| kx[i] * w[(i, 0)]).sum();
        let mut v = Mat::from_fn(m, 1, |i, _| kx[i]);
        llt.solve_in_place(&mut v);
        let var = kernel.outputscale - (0..m).map(|i| kx[i] * v[(i, 0)]).sum::<f64>();
        assert!(
            (gp.predict_mean(&x) - mean).abs() < 1e-10,
            "{} vs {mean}",
            gp.predict_mean(&x)
        );
        assert!(
            (gp.predict_var(&x) - var).abs() < 1e-8,
            "{} vs {var}",
            gp.predict_var(&x)
        );
    }

    #[test]
    fn an_old_file_whose_kernel_has_no_inputs_is_refused_not_a_panic() {
        // What the model fuzz target found (fuzz/artifacts, 2026-12-18): a format-3 file whose
        // GP has no lengthscales made the cache's re-layout divide the inducing points into
        // chunks of 0, which panics.
        let (mut gp, ..) = exact_case();
        gp.downgrade_cache();
        gp.kernel.lengthscales.clear();
        // Its cache as such a file holds it: m points of no coordinates.
        gp.cache.z_scaled.clear();
        assert!(matches!(gp.upgrade_cache(), Err(GpError::Invalid(_))));
    }

    #[test]
    fn the_joint_mean_matches_the_mean_alone() {
        // predict_var is predict_mean_var's variance; matches_exact_gp_posterior checks it
        // against the textbook formula.
        let (gp, ..) = exact_case();
        let mut kbuf = [0.0; 4];
        for x in [[0.4, 0.2], [-1.0, 2.0], [3.0, 0.0]] {
            let (m, _) = gp.predict_mean_var(&x, &mut kbuf);
            assert!((m - gp.predict_mean(&x)).abs() < 1e-14);
        }
    }

    #[test]
    fn the_mean_gradient_matches_finite_differences() {
        let (gp, ..) = exact_case();
        let mut grad = [0.0; 2];
        for x in [[0.4, 0.2], [-1.0, 2.0], [0.9, -0.7]] {
            let mean = gp.predict_mean_grad(&x, &mut grad);
            assert!((mean - gp.predict_mean(&x)).abs() < 1e-12);
            for (k, g) in grad.iter().enumerate() {
                let h = 1e-6;
                let (mut up, mut down) = (x, x);
                up[k] += h;
                down[k] -= h;
                let fd = (gp.predict_mean(&up) - gp.predict_mean(&down)) / (2.0 * h);
                assert!(
                    (g - fd).abs() < 1e-7 * fd.abs().max(1.0),
                    "x {x:?} k {k}: {g} vs {fd}"
                );
            }
        }
    }

    #[test]
    fn far_from_data_reverts_to_the_prior() {
        let (gp, ..) = exact_case();
        let far = [50.0, -50.0];
        assert!(gp.predict_mean(&far).abs() < 1e-12);
        assert!((gp.predict_var(&far) - 1.5).abs() < 1e-9);
    }

    #[test]
    fn rejects_inconsistent_parts() {
        let k = SeArd::new(1.0, vec![1.0]).unwrap();
        let err = SparseGp::new(
            k.clone(),
            0.0,
            0.1,
            None,
            vec![0.0, 1.0],
            vec![0.0],
            vec![1.0],
        );
        assert!(matches!(
            err,
            Err(GpError::Dimension {
                what: "inducing inputs",
                ..
            })
        ));
        let err = SparseGp::new(
            k.clone(),
            f64::NAN,
            0.1,
            None,
            vec![0.0],
            vec![0.0],
            vec![1.0],
        );
        assert!(matches!(err, Err(GpError::NonFinite { .. })));
        let err = SparseGp::new(k, 0.0, -1.0, None, vec![0.0], vec![0.0], vec![1.0]);
        assert!(matches!(
            err,
            Err(GpError::NotPositive { what: "noise", .. })
        ));
    }
}
