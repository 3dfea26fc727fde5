//! envdrift's numeric core: everything a monitor is and does, with no tokio, Zenoh, HTTP or
//! CLI in its dependency tree, so the daemon, the offline tools and any embedding (a Python
//! binding, a monitor inside an agent) share one implementation of the score.
//!
//! GPAction: a sparse variational Gaussian process trained offline predicts the action `A_t`
//! from `(S_t, S_{t+1} - S_t)`; online, the squared error between predicted and actual action
//! is normalised with reference statistics and fed to a drift detector.
//!
//! - [`data`]: the transition (one step of an agent) and the JSON Lines transition file used
//!   for training data, replays and recordings.
//! - [`gp`]: the SE-ARD kernel, the input standardiser and sparse-GP prediction from a cache
//!   precomputed at load.
//! - [`detect`]: the drift detectors (Page-Hinkley, ADWIN, KSWIN, Prob CUSUM) behind one trait.
//! - [`model`]: the model snapshot: what a trained monitor is, and its versioned file format.
//! - [`monitor`]: monitors turn a transition into a score (GPAction, GPState, AveStepRew); the
//!   normaliser and the per-agent [`monitor::Pipeline`] that joins monitor and detector.
//! - [`calibrate`]: false alarms at the rate the operator chooses: each detector's threshold
//!   set by an episode bootstrap of undrifted reference data through the real pipeline, and
//!   the rule that picks a monitor's detector parameters (explicit, calibrated or default).
//! - [`spec`]: one monitor as configured (model source, detector request, rules, false-alarm
//!   budget), which `serve` and `replay` both build their monitor from.
//! - [`wire`]: the wire protocol: keys, the JSON messages, the binary step batch, the step
//!   check and the rejection reasons. One module for the daemon and every publisher.

pub mod calibrate;
pub mod data;
pub mod detect;
pub mod gp;
pub mod model;
pub mod monitor;
pub mod spec;
pub mod wire;
