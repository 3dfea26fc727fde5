use faer::Mat;
use faer::linalg::solvers::Llt;

use super::GpError;

/// The first jitter tried, relative to the mean of the diagonal.
pub const JITTER_START: f64 = 1e-8;
const JITTER_MAX: f64 = 1e-2;

/// Cholesky factor of `a + jitter * mean(diag a) * I`, trying jitters from [`JITTER_START`]
/// upward by factors of 10 until the matrix factors. Returns the factor and the absolute
/// jitter that was added, so prediction can use exactly the matrix training used.
pub fn cholesky_jittered(a: &Mat<f64>) -> Result<(Llt<f64>, f64), GpError> {
    let n = a.nrows();
    let scale = (0..n).map(|i| a[(i, i)]).sum::<f64>() / n.max(1) as f64;
    let scale = if scale.is_finite() && scale > 0.0 {
        scale
    } else {
        1.0
    };
    let mut rel = JITTER_START;
    loop {
        let jitter = rel * scale;
        let mut b = a.clone();
        for i in 0..n {
            b[(i, i)] += jitter;
        }
        if let Ok(llt) = b.llt(faer::Side::Lower) {
            return Ok((llt, jitter));
        }
        rel *= 10.0;
        if rel > JITTER_MAX {
            return Err(GpError::NotPositiveDefinite { jitter });
        }
    }
}
