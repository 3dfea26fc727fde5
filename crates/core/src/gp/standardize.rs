use serde::{Deserialize, Serialize};

use super::GpError;

/// A column whose sample standard deviation is at most this fraction of `max(|mean|, 1)` is
/// constant for the GP: it carries no information in the training rows (Reacher's target
/// coordinates never change within an episode, so their changes are exactly 0) and it cannot
/// be standardised. Such columns are left out of the GP rather than stopping the fit.
pub const CONSTANT_RELATIVE_STD: f64 = 1e-9;

/// Per-input-column standardisation `(x - mean) / std`, fitted on the training split and
/// shipped inside the model, so production inputs are scaled exactly as training inputs were.
///
/// It also selects the columns the GP reads: a monitor's input vector has `input_dim` values,
/// and the GP sees only `columns` (ascending), those that varied in the training rows. The
/// features are `(x[columns[k]] - mean[k]) / std[k]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    /// Width of the raw input vector.
    pub input_dim: usize,
    /// The raw columns the GP reads, strictly ascending; the others were constant in training.
    pub columns: Vec<usize>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// Whether a column of this spread is constant for the GP (see [`CONSTANT_RELATIVE_STD`]).
fn is_constant(mean: f64, std: f64) -> bool {
    !std.is_finite() || std <= CONSTANT_RELATIVE_STD * mean.abs().max(1.0)
}

impl Standardizer {
    /// A standardiser over every column (no column left out).
    pub fn all_columns(mean: Vec<f64>, std: Vec<f64>) -> Result<Self, GpError> {
        let s = Self {
            input_dim: mean.len(),
            columns: (0..mean.len()).collect(),
            mean,
            std,
        };
        s.validate()?;
        Ok(s)
    }

    /// Fits on row-major `rows` of width `d`, with the sample standard deviation (ddof=1, as
    /// torch's `std` that the paper's code used). Constant columns are left out (see
    /// [`Standardizer::dropped`]); only a data set whose every column is constant is an error.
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
        let columns: Vec<usize> = (0..d).filter(|&c| !is_constant(mean[c], std[c])).collect();
        if columns.is_empty() {
            return Err(GpError::ConstantColumn {
                column: 0,
                std: std[0],
            });
        }
        let s = Self {
            input_dim: d,
            mean: columns.iter().map(|&c| mean[c]).collect(),
            std: columns.iter().map(|&c| std[c]).collect(),
            columns,
        };
        s.validate()?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<(), GpError> {
        let k = self.columns.len();
        if k == 0 {
            return Err(GpError::Invalid(
                "the standardiser reads no input column".into(),
            ));
        }
        for (what, got) in [
            ("standardiser mean", self.mean.len()),
            ("standardiser std", self.std.len()),
        ] {
            if got != k {
                return Err(GpError::Dimension {
                    what,
                    expected: k,
                    got,
                });
            }
        }
        if self.columns.windows(2).any(|w| w[0] >= w[1])
            || self.columns.last().is_some_and(|&c| c >= self.input_dim)
        {
            return Err(GpError::Invalid(format!(
                "standardiser columns {:?} are not strictly ascending below the input width {}",
                self.columns, self.input_dim
            )));
        }
        if self.mean.iter().any(|m| !m.is_finite()) {
            return Err(GpError::NonFinite {
                what: "standardiser mean",
            });
        }
        for ((&column, &mean), &std) in self.columns.iter().zip(&self.mean).zip(&self.std) {
            if is_constant(mean, std) {
                return Err(GpError::ConstantColumn { column, std });
            }
        }
        Ok(())
    }

    /// Width of the raw input vector.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// How many features the GP sees (the columns kept).
    pub fn feature_dim(&self) -> usize {
        self.columns.len()
    }

    /// The raw columns left out because they were constant in training.
    pub fn dropped(&self) -> Vec<usize> {
        (0..self.input_dim)
            .filter(|c| self.columns.binary_search(c).is_err())
            .collect()
    }

    /// Writes the standardised features of raw `x` (length `input_dim`) into `out` (length
    /// `feature_dim`), allocating nothing.
    #[inline]
    pub fn apply_into(&self, x: &[f64], out: &mut [f64]) {
        for (((o, &c), m), s) in out
            .iter_mut()
            .zip(&self.columns)
            .zip(&self.mean)
            .zip(&self.std)
        {
            *o = (x.get(c).copied().unwrap_or(f64::NAN) - m) / s;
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
        assert_eq!((s.input_dim(), s.feature_dim()), (2, 2));
        let mut out = [0.0; 2];
        s.apply_into(&[3.0, 10.0], &mut out);
        assert_eq!(out, [1.0, -1.0]);
    }

    #[test]
    fn leaves_constant_and_near_constant_columns_out() {
        // Column 1 is constant, column 2 varies by 1e-12 around 5: both are dropped.
        let rows = [
            1.0,
            5.0,
            5.0,
            7.0,
            2.0,
            5.0,
            5.0 + 1e-12,
            8.0,
            3.0,
            5.0,
            5.0,
            9.0,
        ];
        let s = Standardizer::fit(&rows, 4).unwrap();
        assert_eq!(s.columns, vec![0, 3]);
        assert_eq!(s.dropped(), vec![1, 2]);
        assert_eq!((s.input_dim(), s.feature_dim()), (4, 2));
        let mut out = [0.0; 2];
        s.apply_into(&[3.0, 123.0, -4.0, 7.0], &mut out);
        assert_eq!(out, [1.0, -1.0]);
        let err = Standardizer::fit(&[1.0, 5.0, 1.0, 5.0, 1.0, 5.0], 2).unwrap_err();
        assert_eq!(
            err,
            GpError::ConstantColumn {
                column: 0,
                std: 0.0
            }
        );
        assert!(Standardizer::fit(&[1.0, 2.0], 2).is_err());
    }

    #[test]
    fn rejects_inconsistent_column_sets() {
        let mut s = Standardizer::all_columns(vec![0.0, 1.0], vec![1.0, 2.0]).unwrap();
        s.columns = vec![1, 0];
        assert!(s.validate().is_err());
        s.columns = vec![0, 2];
        assert!(s.validate().is_err());
        s.columns = vec![0];
        assert!(matches!(s.validate(), Err(GpError::Dimension { .. })));
        assert!(Standardizer::all_columns(vec![0.0], vec![0.0]).is_err());
    }
}
