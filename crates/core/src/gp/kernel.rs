use faer::Mat;
use serde::{Deserialize, Serialize};

use super::GpError;

/// The squared-exponential kernel with automatic relevance determination:
/// `k(a, b) = outputscale * exp(-0.5 * sum_k ((a_k - b_k) / l_k)^2)`.
///
/// One lengthscale per input dimension lets the fit switch off inputs that do not matter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeArd {
    pub outputscale: f64,
    pub lengthscales: Vec<f64>,
}

impl SeArd {
    pub fn new(outputscale: f64, lengthscales: Vec<f64>) -> Result<Self, GpError> {
        let k = Self {
            outputscale,
            lengthscales,
        };
        k.validate()?;
        Ok(k)
    }

    pub fn validate(&self) -> Result<(), GpError> {
        positive("outputscale", self.outputscale)?;
        if self.lengthscales.is_empty() {
            return Err(GpError::Invalid("kernel has no lengthscales".into()));
        }
        for &l in &self.lengthscales {
            positive("lengthscale", l)?;
        }
        Ok(())
    }

    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// Squared scaled distance `sum_k ((a_k - b_k) / l_k)^2`.
    #[inline]
    pub fn scaled_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .zip(&self.lengthscales)
            .map(|((x, y), l)| {
                let t = (x - y) / l;
                t * t
            })
            .sum()
    }

    #[inline]
    pub fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.outputscale * (-0.5 * self.scaled_sq_dist(a, b)).exp()
    }

    /// `k(A, B)` for row-major point sets `a` (`na x d`) and `b` (`nb x d`).
    pub fn cross(&self, a: &[f64], b: &[f64]) -> Mat<f64> {
        let d = self.dim();
        let (na, nb) = (a.len() / d, b.len() / d);
        Mat::from_fn(na, nb, |i, j| {
            self.eval(&a[i * d..(i + 1) * d], &b[j * d..(j + 1) * d])
        })
    }
}

pub(super) fn positive(what: &'static str, value: f64) -> Result<(), GpError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GpError::NotPositive { what, value })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluates_the_se_ard_formula() {
        let k = SeArd::new(2.0, vec![1.0, 0.5]).unwrap();
        let v = k.eval(&[0.0, 0.0], &[1.0, 0.5]);
        assert!((v - 2.0 * (-0.5f64 * (1.0 + 1.0)).exp()).abs() < 1e-15);
        assert_eq!(k.eval(&[0.3, 0.1], &[0.3, 0.1]), 2.0);
        let g = k.cross(&[0.0, 0.0, 1.0, 0.5], &[0.0, 0.0]);
        assert_eq!((g.nrows(), g.ncols()), (2, 1));
        assert!((g[(1, 0)] - v).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_hyperparameters() {
        assert!(SeArd::new(0.0, vec![1.0]).is_err());
        assert!(SeArd::new(1.0, vec![f64::NAN]).is_err());
        assert!(SeArd::new(1.0, vec![]).is_err());
    }
}
