//! One output's objective over one flat parameter vector: the negative collapsed bound per row,
//! with its analytic gradient assembled from [`super::bound`] and [`super::kernel_grad`].
//!
//! Layout of `theta` (all positive quantities in log space):
//!
//! ```text
//! [ log l_1 .. log l_d | log s | log(noise - floor) | c | Z (m x d, row-major) ]
//! ```
//!
//! (without the `Z` block when the inducing inputs are held fixed).
//!
//! The noise is `floor + exp(theta)`: a tiny floor (relative to the target variance) keeps the
//! noise off zero when an output is an almost exact function of the inputs, as GPyTorch's
//! `GreaterThan(1e-4)` noise constraint does.

use faer::Mat;

use super::blocks::{Workspace, map_blocks};
use super::bound::{ResidualSums, RowSums, cholesky, solve};
use super::kernel_grad::{KmnSums, kmm, kmn_into, scaled_inducing, se_ard_grads_from_sums};
use envdrift_core::gp::{GpError, SeArd};

/// The model parameters of one output in natural units.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub kernel: SeArd,
    pub mean: f64,
    pub noise: f64,
    /// `m x d`, row-major, standardised input space.
    pub inducing: Vec<f64>,
}

/// The fixed data of one output's fit.
#[derive(Debug)]
pub struct OutputProblem<'a> {
    /// Standardised inputs, `n x d` row-major.
    pub x_rows: &'a [f64],
    /// The same, column-major, for the gradient's matrix product.
    pub x_mat: &'a Mat<f64>,
    pub y: &'a [f64],
    pub d: usize,
    pub m: usize,
    pub noise_floor: f64,
    /// Jitter on `Kmm`, relative to the outputscale.
    pub rel_jitter: f64,
    /// Inducing inputs held fixed (`m x d`, row-major): then `theta` ends after `c`, and only
    /// the `d + 3` kernel, noise and mean parameters are fitted.
    pub fixed_inducing: Option<&'a [f64]>,
    /// Threads one evaluation's row blocks are spread over (`super::blocks`); the result
    /// does not depend on it.
    pub threads: usize,
}

impl OutputProblem<'_> {
    pub fn n(&self) -> usize {
        self.y.len()
    }

    pub fn num_params(&self) -> usize {
        match self.fixed_inducing {
            Some(_) => self.d + 3,
            None => self.d + 3 + self.m * self.d,
        }
    }

    pub fn pack(&self, p: &Params) -> Vec<f64> {
        let mut theta = Vec::with_capacity(self.num_params());
        theta.extend(p.kernel.lengthscales.iter().map(|l| l.ln()));
        theta.push(p.kernel.outputscale.ln());
        theta.push((p.noise - self.noise_floor).max(f64::MIN_POSITIVE).ln());
        theta.push(p.mean);
        if self.fixed_inducing.is_none() {
            theta.extend_from_slice(&p.inducing);
        }
        theta
    }

    pub fn unpack(&self, theta: &[f64]) -> Result<Params, GpError> {
        if theta.len() != self.num_params() {
            return Err(GpError::Dimension {
                what: "parameter vector",
                expected: self.num_params(),
                got: theta.len(),
            });
        }
        let d = self.d;
        let kernel = SeArd::new(theta[d].exp(), theta[..d].iter().map(|t| t.exp()).collect())?;
        let noise = self.noise_floor + theta[d + 1].exp();
        if !(noise.is_finite() && noise > 0.0) {
            return Err(GpError::NotPositive {
                what: "noise",
                value: noise,
            });
        }
        let mean = theta[d + 2];
        let inducing = match self.fixed_inducing {
            Some(z) => z.to_vec(),
            None => theta[d + 3..].to_vec(),
        };
        if !mean.is_finite() || inducing.iter().any(|v| !v.is_finite()) {
            return Err(GpError::NonFinite { what: "parameters" });
        }
        Ok(Params {
            kernel,
            mean,
            noise,
            inducing,
        })
    }

    /// `-L(theta) / n` and its gradient (written into `grad`). Dividing by `n` keeps the
    /// optimiser's tolerances independent of the data size. Allocates its matrices; a fit
    /// reuses one [`Workspace`] through [`Self::eval_with`].
    pub fn eval(&self, theta: &[f64], grad: &mut [f64]) -> Result<f64, GpError> {
        let mut ws = Workspace::new(self.m, self.n());
        self.eval_with(&mut ws, theta, grad)
    }

    /// [`Self::eval`] in `ws` (resized if it does not fit the problem).
    pub fn eval_with(
        &self,
        ws: &mut Workspace,
        theta: &[f64],
        grad: &mut [f64],
    ) -> Result<f64, GpError> {
        if grad.len() != theta.len() {
            return Err(GpError::Dimension {
                what: "gradient buffer",
                expected: theta.len(),
                got: grad.len(),
            });
        }
        let p = self.unpack(theta)?;
        let (d, n) = (self.d, self.n());
        let m = p.inducing.len() / d.max(1);
        if !ws.fits(m, n) {
            *ws = Workspace::new(m, n);
        }
        if self.x_rows.len() != n * d || self.x_mat.shape() != (n, d) {
            return Err(GpError::Dimension {
                what: "input rows",
                expected: n * d,
                got: self.x_rows.len(),
            });
        }
        let kmm_m = kmm(&p.kernel, &p.inducing, self.rel_jitter);
        let l = cholesky(kmm_m.as_ref())?;
        if !(p.noise.is_finite() && p.noise > 0.0) {
            return Err(GpError::NotPositive {
                what: "noise",
                value: p.noise,
            });
        }
        let inv_s = 1.0 / p.noise.sqrt();
        let zs = scaled_inducing(&p.kernel, &p.inducing);
        let (x_rows, y) = (self.x_rows, self.y);

        // First pass: Kmn, then the bound's row sums, block by block.
        let first = map_blocks(ws, self.threads, |b| {
            let (x, yb) = (
                &x_rows[b.rows.start * d..b.rows.end * d],
                &y[b.rows.clone()],
            );
            let mut kmn_b = b.kmn;
            kmn_into(&p.kernel, &zs, x, kmn_b.as_mut());
            RowSums::of_block(l.as_ref(), kmn_b.as_ref(), yb, p.mean, inv_s, b.scratch)
        });
        let mut blocks = first.iter();
        let Some(mut sums) = blocks.next().cloned() else {
            return Err(GpError::Dimension {
                what: "rows",
                expected: 1,
                got: 0,
            });
        };
        for b in blocks {
            sums.add(b);
        }
        let solved = solve(
            l.as_ref(),
            &sums,
            p.kernel.outputscale * n as f64,
            n,
            p.noise,
        )?;

        // Second pass: dL/dKmn, then the kernel's sums, block by block.
        let x_mat = self.x_mat.as_ref();
        let second = map_blocks(ws, self.threads, |b| {
            let yb = &y[b.rows.clone()];
            let mut scratch = b.scratch;
            let res = solved.d_kmn_block(b.kmn.as_ref(), yb, p.mean, scratch.as_mut());
            let x = x_mat.subrows(b.rows.start, b.rows.len());
            (res, KmnSums::of_block(x, b.kmn.as_ref(), scratch))
        });
        let mut res = ResidualSums::default();
        let mut kmn_sums: Option<KmnSums> = None;
        for (r, k) in &second {
            res.add(r);
            match kmn_sums.as_mut() {
                Some(acc) => acc.add(k),
                None => kmn_sums = Some(k.clone()),
            }
        }
        let Some(kmn_sums) = kmn_sums else {
            return Err(GpError::Dimension {
                what: "rows",
                expected: 1,
                got: 0,
            });
        };
        let (d_noise, d_mean) = solved.d_noise_and_mean(&res);
        let k = se_ard_grads_from_sums(
            &p.kernel,
            &p.inducing,
            n,
            &kmn_sums,
            kmm_m.as_ref(),
            solved.d_kmm.as_ref(),
            solved.d_knn_diag(),
        );
        let scale = -1.0 / n as f64;
        for (g, v) in grad[..d].iter_mut().zip(&k.d_log_lengthscales) {
            *g = scale * v;
        }
        grad[d] = scale * k.d_log_outputscale;
        grad[d + 1] = scale * d_noise * (p.noise - self.noise_floor);
        grad[d + 2] = scale * d_mean;
        // Empty when Z is held fixed.
        for (g, v) in grad[d + 3..].iter_mut().zip(&k.d_inducing) {
            *g = scale * v;
        }
        Ok(scale * solved.value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One output's problem over row-major `x_rows` (and the same rows as `x_mat`): noise
    /// and jitter floors of 1e-4, Z free, one thread.
    fn problem<'a>(
        x_rows: &'a [f64],
        x_mat: &'a Mat<f64>,
        y: &'a [f64],
        d: usize,
        m: usize,
    ) -> OutputProblem<'a> {
        OutputProblem {
            x_rows,
            x_mat,
            y,
            d,
            m,
            noise_floor: 1e-4,
            rel_jitter: 1e-4,
            fixed_inducing: None,
            threads: 1,
        }
    }

    #[test]
    fn end_to_end_gradient_matches_central_differences() {
        let (n, d, m) = (9, 2, 4);
        let x_rows: Vec<f64> = (0..n * d)
            .map(|i| ((i * 31 % 17) as f64 / 8.0) - 1.0)
            .collect();
        let x_mat = Mat::from_fn(n, d, |i, k| x_rows[i * d + k]);
        let y: Vec<f64> = (0..n)
            .map(|i| (x_rows[i * d] * 2.0).sin() + 0.2 * x_rows[i * d + 1])
            .collect();
        let prob = problem(&x_rows, &x_mat, &y, d, m);
        let p = Params {
            kernel: SeArd::new(0.9, vec![0.7, 1.6]).unwrap(),
            mean: 0.1,
            noise: 0.05,
            inducing: vec![-0.8, 0.1, 0.3, -0.6, 0.9, 0.7, -0.2, 0.4],
        };
        check_gradient(&prob, &p);
        // The same with Z held fixed: d + 3 parameters, the same gradient in those.
        let fixed = OutputProblem {
            fixed_inducing: Some(&p.inducing),
            ..prob
        };
        check_gradient(&fixed, &p);
        let (mut g_all, mut g_fixed) = (vec![0.0; prob.num_params()], vec![0.0; d + 3]);
        let f_all = prob.eval(&prob.pack(&p), &mut g_all).unwrap();
        let f_fixed = fixed.eval(&fixed.pack(&p), &mut g_fixed).unwrap();
        assert_eq!(f_all, f_fixed);
        assert_eq!(g_all[..d + 3], g_fixed[..]);
    }

    /// More rows than one block: the blocked evaluation on 1, 2 and 3 threads gives the same
    /// value and gradient bit for bit, in a reused workspace as in a fresh one, and agrees
    /// with the bound and kernel map composed over all rows at once; its gradient matches
    /// central differences.
    #[test]
    fn blocks_and_threads_leave_the_result_unchanged() {
        use super::super::blocks::BLOCK;
        use super::super::bound::collapsed_bound;
        use super::super::kernel_grad::{kmn, se_ard_grads};

        let (n, d, m) = (2 * BLOCK + 131, 2, 5);
        let x_rows: Vec<f64> = (0..n * d)
            .map(|i| ((i * 7919 % 1013) as f64 / 400.0) - 1.2)
            .collect();
        let x_mat = Mat::from_fn(n, d, |i, k| x_rows[i * d + k]);
        let y: Vec<f64> = (0..n)
            .map(|i| (x_rows[i * d] * 1.7).sin() - 0.4 * x_rows[i * d + 1])
            .collect();
        let base = problem(&x_rows, &x_mat, &y, d, m);
        let p = Params {
            kernel: SeArd::new(1.1, vec![0.6, 1.3]).unwrap(),
            mean: -0.1,
            noise: 0.03,
            inducing: vec![-0.9, 0.2, 0.1, -0.5, 0.8, 0.6, -0.3, 0.9, 0.5, -1.0],
        };
        let theta = base.pack(&p);
        let mut g1 = vec![0.0; theta.len()];
        let f1 = base.eval(&theta, &mut g1).unwrap();
        let mut ws = Workspace::new(m, n);
        for threads in [1, 2, 3] {
            let prob = OutputProblem { threads, ..base };
            for _ in 0..2 {
                let mut g = vec![0.0; theta.len()];
                let f = prob.eval_with(&mut ws, &theta, &mut g).unwrap();
                assert_eq!(f.to_bits(), f1.to_bits(), "{threads} threads");
                assert!(g.iter().zip(&g1).all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        }

        // All rows at once, through the one-block functions.
        let kmm_m = kmm(&p.kernel, &p.inducing, base.rel_jitter);
        let kmn_m = kmn(&p.kernel, &p.inducing, &x_rows);
        let b = collapsed_bound(
            kmm_m.as_ref(),
            kmn_m.as_ref(),
            &vec![p.kernel.outputscale; n],
            &y,
            p.mean,
            p.noise,
        )
        .unwrap();
        let k = se_ard_grads(
            &p.kernel,
            &p.inducing,
            x_mat.as_ref(),
            kmm_m.as_ref(),
            &kmn_m,
            b.d_kmm.as_ref(),
            &b.d_kmn,
            b.d_knn_diag,
        );
        let scale = -1.0 / n as f64;
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-10 * (1.0 + a.abs().max(b.abs()));
        assert!(close(f1, scale * b.value), "{f1} vs {}", scale * b.value);
        for (i, v) in k.d_log_lengthscales.iter().enumerate() {
            assert!(close(g1[i], scale * v), "lengthscale {i}");
        }
        assert!(close(g1[d], scale * k.d_log_outputscale));
        assert!(close(
            g1[d + 1],
            scale * b.d_noise * (p.noise - base.noise_floor)
        ));
        assert!(close(g1[d + 2], scale * b.d_mean));
        for (i, v) in k.d_inducing.iter().enumerate() {
            assert!(close(g1[d + 3 + i], scale * v), "inducing {i}");
        }
        check_gradient(&OutputProblem { threads: 2, ..base }, &p);
    }

    fn check_gradient(prob: &OutputProblem<'_>, p: &Params) {
        let theta = prob.pack(p);
        assert_eq!(theta.len(), prob.num_params());
        assert_eq!(prob.unpack(&theta).unwrap().inducing, p.inducing);
        let mut g = vec![0.0; theta.len()];
        prob.eval(&theta, &mut g).unwrap();
        let mut scratch = vec![0.0; theta.len()];
        let h = 1e-6;
        for i in 0..theta.len() {
            let mut t = theta.clone();
            t[i] += h;
            let fp = prob.eval(&t, &mut scratch).unwrap();
            t[i] -= 2.0 * h;
            let fm = prob.eval(&t, &mut scratch).unwrap();
            let fd = (fp - fm) / (2.0 * h);
            assert!(
                (g[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                "parameter {i}: analytic {} vs central difference {fd}",
                g[i]
            );
        }
    }
}
