//! GP inputs and targets from transitions, built exactly as the monitors build them at run time
//! (`monitor/gp_action.rs`, `monitor/gp_state.rs`), and the paper's in-order 80/20 split.

use sha2::{Digest, Sha256};

use super::TrainError;
use envdrift_core::data::Transition;
use envdrift_core::model::{LabelTransform, MonitorKind};
use envdrift_core::monitor::gp_example;

/// Row-major GP inputs (`rows x input_dim`) and targets (`rows x output_dim`).
#[derive(Debug, Clone, PartialEq)]
pub struct GpData {
    pub inputs: Vec<f64>,
    pub targets: Vec<f64>,
    pub input_dim: usize,
    pub output_dim: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
}

impl GpData {
    pub fn rows(&self) -> usize {
        self.targets.len() / self.output_dim.max(1)
    }

    /// Rows `range` as a new data set.
    pub fn slice(&self, range: std::ops::Range<usize>) -> GpData {
        GpData {
            inputs: self.inputs[range.start * self.input_dim..range.end * self.input_dim].to_vec(),
            targets: self.targets[range.start * self.output_dim..range.end * self.output_dim]
                .to_vec(),
            ..*self
        }
    }

    /// Output `j`'s targets as one column.
    pub fn target_column(&self, j: usize) -> Vec<f64> {
        self.targets
            .chunks_exact(self.output_dim)
            .map(|row| row[j])
            .collect()
    }
}

/// How many leading rows are fitted on: the first 80%, as the paper's 16,000 of 20,000.
pub fn train_rows(rows: usize) -> usize {
    rows - rows / 5
}

/// Names of the GP input columns, for error messages about a constant column.
pub fn input_names(kind: MonitorKind, obs_dim: usize, action_dim: usize) -> Vec<String> {
    let obs = (0..obs_dim).map(|i| format!("obs[{i}]"));
    match kind {
        MonitorKind::GpAction => obs
            .chain((0..obs_dim).map(|i| format!("next_obs[{i}] - obs[{i}]")))
            .collect(),
        _ => obs
            .chain((0..action_dim).map(|i| format!("action[{i}]")))
            .collect(),
    }
}

/// SHA-256 (hex) of a training file's bytes, for [`envdrift_core::model::TrainingMeta::data_sha256`].
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Builds the GP data of a monitor kind. Every transition must have the dimensions of the first
/// (or of `dims`, when given) and finite values. `label` cleans actions where they are a target
/// (GPAction) or an input (GPState), as the monitors do.
pub fn gp_data(
    kind: MonitorKind,
    transitions: &[Transition],
    label: Option<LabelTransform>,
    dims: Option<(usize, usize)>,
) -> Result<GpData, TrainError> {
    let first = transitions.first().ok_or(TrainError::EmptyData)?;
    let (o, a) = dims.unwrap_or((first.obs.len(), first.action.len()));
    let (input_dim, output_dim) = kind
        .gp_dims(o, a)
        .ok_or_else(|| TrainError::NotAGpMonitor(kind.name()))?;
    if o == 0 || a == 0 {
        return Err(TrainError::Invalid(format!(
            "observation and action dimensions must be positive, got {o} and {a}"
        )));
    }
    let n = transitions.len();
    let mut inputs = Vec::with_capacity(n * input_dim);
    let mut targets = Vec::with_capacity(n * output_dim);
    for (row, tr) in transitions.iter().enumerate() {
        for (field, got, expected) in [
            ("obs", tr.obs.len(), o),
            ("next_obs", tr.next_obs.len(), o),
            ("action", tr.action.len(), a),
        ] {
            if got != expected {
                return Err(TrainError::Dimension {
                    row,
                    field,
                    expected,
                    got,
                });
            }
        }
        if let Some((field, index)) = tr.as_ref().first_non_finite() {
            return Err(TrainError::NonFinite { row, field, index });
        }
        let (i0, t0) = (inputs.len(), targets.len());
        inputs.resize(i0 + input_dim, 0.0);
        targets.resize(t0 + output_dim, 0.0);
        gp_example(
            kind,
            &tr.as_ref(),
            label,
            &mut inputs[i0..],
            &mut targets[t0..],
        );
    }
    Ok(GpData {
        inputs,
        targets,
        input_dim,
        output_dim,
        obs_dim: o,
        action_dim: a,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(obs: Vec<f64>, action: Vec<f64>, next_obs: Vec<f64>) -> Transition {
        Transition {
            obs,
            action,
            reward: 0.0,
            next_obs,
            terminated: false,
            truncated: false,
            agent: None,
            t: None,
            episode_start: false,
        }
    }

    #[test]
    fn builds_action_and_state_data_with_label_cleaning() {
        let rows = vec![tr(vec![1.0, 2.0], vec![-0.3, 0.2], vec![1.5, 1.0])];
        let lt = Some(LabelTransform::LunarLander);
        let a = gp_data(MonitorKind::GpAction, &rows, lt, None).unwrap();
        assert_eq!(a.inputs, vec![1.0, 2.0, 0.5, -1.0]);
        assert_eq!(a.targets, vec![-1e-5, 0.0]);
        let s = gp_data(MonitorKind::GpState, &rows, lt, None).unwrap();
        assert_eq!(s.inputs, vec![1.0, 2.0, -1e-5, 0.0]);
        assert_eq!(s.targets, vec![0.5, -1.0]);
        assert_eq!((s.input_dim, s.output_dim, s.rows()), (4, 2, 1));
        assert_eq!(
            input_names(MonitorKind::GpAction, 1, 1),
            ["obs[0]", "next_obs[0] - obs[0]"]
        );
    }

    #[test]
    fn rejects_mixed_dimensions_and_non_finite_values() {
        let rows = vec![
            tr(vec![1.0], vec![0.0], vec![1.0]),
            tr(vec![1.0, 2.0], vec![0.0], vec![1.0, 2.0]),
        ];
        let err = gp_data(MonitorKind::GpAction, &rows, None, None).unwrap_err();
        assert!(err.to_string().contains("row 1"), "{err}");
        let rows = vec![tr(vec![f64::NAN], vec![0.0], vec![1.0])];
        assert!(matches!(
            gp_data(MonitorKind::GpState, &rows, None, None),
            Err(TrainError::NonFinite { row: 0, .. })
        ));
        assert!(matches!(
            gp_data(MonitorKind::GpState, &[], None, None),
            Err(TrainError::EmptyData)
        ));
        assert_eq!(train_rows(20_000), 16_000);
        assert_eq!(train_rows(7), 6);
    }
}
