//! Sparse Gaussian-process prediction: the SE-ARD kernel, the input standardiser, and one
//! sparse GP per output dimension whose predictive mean comes from a cache computed once.
//!
//! The variational posterior is stored over the inducing values `u = f(Z)` (not whitened):
//! `q(u) = N(m, S)`. Then, with `K = k(Z, Z) + jitter I`,
//!
//! ```text
//! mean(x) = c + k(x, Z) K^{-1} m
//! var(x)  = k(x, x) - k(x, Z) (K^{-1} - K^{-1} S K^{-1}) k(Z, x)
//! ```
//!
//! so the cache is `alpha = K^{-1} m` for the mean and `B = K^{-1} - K^{-1} S K^{-1}` for the
//! variance. A mean prediction is then `m` kernel evaluations and no allocation.

mod batch;
mod cholesky;
mod kernel;
pub mod kernel_sum;
mod model;
mod sparse_gp;
mod standardize;

pub use batch::{BATCH_INPUTS, BATCH_MIN_FEATURES, BATCH_MIN_INPUTS, MeanBatch};
pub use cholesky::{JITTER_START, cholesky_jittered};
pub use kernel::SeArd;
pub use model::GpModel;
pub use sparse_gp::SparseGp;
pub use standardize::Standardizer;

/// Why a GP could not be built or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    #[error("{what}: expected {expected} values, got {got}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{what} must be finite and positive, got {value}")]
    NotPositive { what: &'static str, value: f64 },
    #[error("{what} contains a non-finite value")]
    NonFinite { what: &'static str },
    #[error("input column {column} is constant (std {std}); it cannot be standardised")]
    ConstantColumn { column: usize, std: f64 },
    #[error("the kernel matrix is not positive definite even with jitter {jitter}")]
    NotPositiveDefinite { jitter: f64 },
    #[error("{0}")]
    Invalid(String),
}
