use serde::{Deserialize, Serialize};

use super::GpError;

/// Per-input-dimension standardisation `(x - mean) / std`, fitted on the training split and
/// shipped inside the model, so production inputs are scaled exactly as training inputs were.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Standardizer {
    /// Fits on row-major `rows` of width `d`, with the sample standard deviation (ddof=1, as
    /// torch's `std` that the paper's code used). A constant column is an error: the GP could
    /// not use it and it would divide by zero.
    pub fn fit(rows: &[f64], d: usize) -> Result<Self, GpError> {
        if d == 0 || !rows.len().is_multiple_of(d) {
            return Err(GpError::Invalid(format!(
                "{} values do not form rows of width {d}",
                rows.len()
            )));
        }
        let n = rows.len() / d;
        if n < 2 {
            return Err(GpError::Invalid(format!(
                "need at least 2 rows to standardise, got {n}"
            )));
        }
        let mut mean = vec![0.0; d];
        for row in rows.chunks_exact(d) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0; d];
        for row in rows.chunks_exact(d) {
            for ((v, x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (x - m) * (x - m);
            }
        }
        let std: Vec<f64> = var.iter().map(|v| (v / (n - 1) as f64).sqrt()).collect();
        let s = Self { mean, std };
        s.validate()?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<(), GpError> {
        if self.mean.len() != self.std.len() {
            return Err(GpError::Dimension {
                what: "standardiser std",
                expected: self.mean.len(),
                got: self.std.len(),
            });
        }
        if self.mean.iter().any(|m| !m.is_finite()) {
            return Err(GpError::NonFinite {
                what: "standardiser mean",
            });
        }
        for (column, &std) in self.std.iter().enumerate() {
            // A column whose spread is lost in rounding of its own mean is constant for us.
            let floor = 1e-12 * self.mean[column].abs().max(1.0);
            if !std.is_finite() || std <= floor {
                return Err(GpError::ConstantColumn { column, std });
            }
        }
        Ok(())
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Writes the standardised `x` into `out` (both of length `dim`), allocating nothing.
    #[inline]
    pub fn apply_into(&self, x: &[f64], out: &mut [f64]) {
        for (((o, x), m), s) in out.iter_mut().zip(x).zip(&self.mean).zip(&self.std) {
            *o = (x - m) / s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardises_with_sample_std() {
        let s = Standardizer::fit(&[1.0, 10.0, 2.0, 20.0, 3.0, 30.0], 2).unwrap();
        assert_eq!(s.mean, vec![2.0, 20.0]);
        assert_eq!(s.std, vec![1.0, 10.0]);
        let mut out = [0.0; 2];
        s.apply_into(&[3.0, 10.0], &mut out);
        assert_eq!(out, [1.0, -1.0]);
    }

    #[test]
    fn rejects_constant_columns() {
        let err = Standardizer::fit(&[1.0, 5.0, 2.0, 5.0, 3.0, 5.0], 2).unwrap_err();
        assert_eq!(
            err,
            GpError::ConstantColumn {
                column: 1,
                std: 0.0
            }
        );
        assert!(Standardizer::fit(&[1.0, 2.0], 2).is_err());
    }
}
