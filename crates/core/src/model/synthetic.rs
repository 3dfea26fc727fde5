//! Random but valid GP snapshots, for benchmarks, tests and load generation where the
//! numbers a model predicts do not matter, only its shape and cost.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use super::{ModelSnapshot, MonitorKind, ReferenceStats, SnapshotError, TrainingMeta};
use crate::gp::{GpModel, SeArd, SparseGp, Standardizer};

/// A GPAction or GPState snapshot with `inducing` random inducing points per output, unit
/// standardiser, lengthscales around 1, a small random `q(u)` and reference statistics
/// `mu = 1, sigma = 0.5` with a 400-value reference sample. Deterministic in `seed`.
pub fn synthetic_snapshot(
    kind: MonitorKind,
    obs_dim: usize,
    action_dim: usize,
    inducing: usize,
    seed: u64,
) -> Result<ModelSnapshot, SnapshotError> {
    let (din, dout) = kind
        .gp_dims(obs_dim, action_dim)
        .ok_or_else(|| SnapshotError::Invalid(format!("{} has no GP", kind.name())))?;
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut outputs = Vec::with_capacity(dout);
    for _ in 0..dout {
        let lengthscales = (0..din).map(|_| rng.random_range(0.5..2.0)).collect();
        let kernel = SeArd::new(rng.random_range(0.5..1.5), lengthscales)?;
        let z: Vec<f64> = (0..inducing * din)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let q_mean: Vec<f64> = (0..inducing).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut q_cov = vec![0.0; inducing * inducing];
        for i in 0..inducing {
            q_cov[i * inducing + i] = 1e-3;
        }
        outputs.push(SparseGp::new(kernel, 0.0, 0.01, None, z, q_mean, q_cov)?);
    }
    let standardizer = Standardizer::all_columns(vec![0.0; din], vec![1.0; din])?;
    let sample: Vec<f64> = (0..400).map(|_| rng.random_range(0.0..2.0)).collect();
    let mut reference = ReferenceStats::from_scores(&sample).map_err(SnapshotError::Invalid)?;
    reference.mu = 1.0;
    reference.sigma = 0.5;
    Ok(ModelSnapshot {
        calibration: None,
        kind,
        obs_dim,
        action_dim,
        gp: Some(GpModel::new(standardizer, outputs)?),
        label_transform: None,
        score: crate::model::ScoreSettings::PAPER,
        reference,
        meta: TrainingMeta {
            created_by: "envdrift synthetic".into(),
            seed,
            ..Default::default()
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_valid_deterministic_and_round_trips() {
        let a = synthetic_snapshot(MonitorKind::GpState, 3, 1, 10, 4).unwrap();
        let b = synthetic_snapshot(MonitorKind::GpState, 3, 1, 10, 4).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.gp.as_ref().unwrap().input_dim(), 4);
        assert_eq!(a.gp.as_ref().unwrap().output_dim(), 3);
        assert_eq!(
            ModelSnapshot::from_bytes(&a.to_bytes().unwrap()).unwrap(),
            a
        );
        assert!(synthetic_snapshot(MonitorKind::AvgReward { window: 5 }, 3, 1, 10, 4).is_err());
    }
}
