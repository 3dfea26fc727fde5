//! The offline fit of the sparse GP monitors: the collapsed variational bound with analytic
//! gradients ([`bound`], [`kernel_grad`]), k-means++ initialisation of the inducing inputs and
//! L-BFGS over all hyperparameters and inducing inputs. See `docs/training.md`.

pub mod bound;
pub mod kernel_grad;
