//! Which dimension drifted, in the evaluation: the attribution of each run's first alarm after
//! the drift (`monitor::attribution`, as the daemon reports it), summed up per detector and GP
//! method. On a source whose drift changes one action dimension only
//! ([`super::DataSource::drifted_action`]) it also counts how often the top-attributed output
//! is the drifted one: the attribution's accuracy, measured.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::Serialize;

use super::ProtocolError;
use envdrift_core::data::Transition;
use envdrift_core::monitor::{Attribution, LoadedModel, ScoreScratch};

/// The attributions of the detected runs of one detector and GP method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AttributionSummary {
    /// Detected runs whose first alarm after the drift has an attribution (all of them, but
    /// for a gradient-free corner case: [`Attribution`]'s `None`).
    pub runs: usize,
    /// How often each output was the top one, by name (`action[0]`, `delta_obs[2]`), in the
    /// order of the outputs.
    pub top_outputs: Vec<(String, usize)>,
    /// Each output's share of the score, averaged over those runs, in the order of the
    /// outputs.
    pub mean_shares: Vec<(String, f64)>,
    /// The inputs most often top-attributed (at most [`TOP_INPUTS`]), most frequent first.
    pub top_inputs: Vec<(String, usize)>,
    /// The output the source's drift changes (GPAction on a single-dimension drift), else
    /// `None`.
    pub drifted_output: Option<String>,
    /// Runs whose top output is [`AttributionSummary::drifted_output`].
    pub top_is_drifted: Option<usize>,
    /// How often each output's error rose most against its own undrifted level
    /// ([`Attribution::rise`]), by name, in the order of the outputs (empty when the
    /// attributions have no rise).
    pub top_rises: Vec<(String, usize)>,
    /// Runs whose top rise is the drifted output.
    pub rise_is_drifted: Option<usize>,
}

/// How many top inputs a summary lists.
pub const TOP_INPUTS: usize = 3;

impl AttributionSummary {
    /// The fraction of runs whose top output is the drifted one.
    pub fn accuracy(&self) -> Option<f64> {
        let hits = self.top_is_drifted?;
        (self.runs > 0).then(|| hits as f64 / self.runs as f64)
    }

    /// The fraction of runs whose top rise is the drifted output.
    pub fn rise_accuracy(&self) -> Option<f64> {
        let hits = self.rise_is_drifted?;
        (self.runs > 0 && !self.top_rises.is_empty()).then(|| hits as f64 / self.runs as f64)
    }
}

/// The attribution a fresh monitor on `model` gives for the alarm at each of `steps` (indices
/// into `run`, in any order; one result per step, in the order given). The monitor scores the
/// run from its start up to the last step asked, in batches, as the daemon's would have when
/// the alarm came, so the attribution is the one the alarm would carry.
pub fn attributions_at(
    model: &Arc<LoadedModel>,
    run: &[Transition],
    steps: &[u64],
) -> Result<Vec<Option<Attribution>>, ProtocolError> {
    let mut order: Vec<usize> = (0..steps.len()).collect();
    order.sort_by_key(|&i| steps[i]);
    let mut out = vec![None; steps.len()];
    let mut monitor = model.monitor();
    let mut scratch = ScoreScratch::new();
    let mut scored = Vec::new();
    let mut next = 0usize;
    for i in order {
        let at = steps[i] as usize;
        if at >= run.len() {
            return Err(ProtocolError::Other(format!(
                "an alarm at step {at} of a run of {} steps",
                run.len()
            )));
        }
        if next <= at {
            let trs: Vec<_> = run[next..=at].iter().map(Transition::as_ref).collect();
            monitor.score_many(&trs, &mut scored, &mut scratch);
            for (k, r) in scored.iter().enumerate() {
                r.as_ref().map_err(|e| {
                    ProtocolError::Other(format!("production step {}: {e}", next + k))
                })?;
            }
            next = at + 1;
        }
        out[i] = monitor.attribution(&run[at].as_ref(), next - 1 - at);
    }
    Ok(out)
}

/// Sums up `attributions` (one per detected run); `drifted_output` names the output the
/// drift changes, when one does.
pub fn summarize(
    attributions: &[Attribution],
    drifted_output: Option<String>,
) -> AttributionSummary {
    // Outputs in their own order (the attribution lists them largest first).
    let mut names: Vec<String> = Vec::new();
    for a in attributions {
        for s in &a.outputs {
            if !names.contains(&s.name) {
                names.push(s.name.clone());
            }
        }
    }
    names.sort_by_key(|n| output_index(n));
    let n = attributions.len();
    let top_outputs = names
        .iter()
        .map(|name| {
            let c = attributions
                .iter()
                .filter(|a| a.top_output == *name)
                .count();
            (name.clone(), c)
        })
        .collect();
    let mean_shares = names
        .iter()
        .map(|name| {
            let sum: f64 = attributions
                .iter()
                .flat_map(|a| a.outputs.iter().filter(|s| s.name == *name))
                .map(|s| s.share)
                .sum();
            (name.clone(), if n == 0 { 0.0 } else { sum / n as f64 })
        })
        .collect();
    let mut inputs: BTreeMap<&str, usize> = BTreeMap::new();
    for a in attributions {
        if let Some(i) = &a.top_input {
            *inputs.entry(i.as_str()).or_default() += 1;
        }
    }
    let mut top_inputs: Vec<(String, usize)> = inputs
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    top_inputs.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    top_inputs.truncate(TOP_INPUTS);
    let top_is_drifted = drifted_output
        .as_ref()
        .map(|d| attributions.iter().filter(|a| a.top_output == *d).count());
    let with_rise = attributions.iter().any(|a| a.top_rise.is_some());
    let top_rises = if with_rise {
        names
            .iter()
            .map(|name| {
                let c = attributions
                    .iter()
                    .filter(|a| a.top_rise.as_deref() == Some(name.as_str()))
                    .count();
                (name.clone(), c)
            })
            .collect()
    } else {
        Vec::new()
    };
    let rise_is_drifted = drifted_output.as_ref().filter(|_| with_rise).map(|d| {
        attributions
            .iter()
            .filter(|a| a.top_rise.as_deref() == Some(d.as_str()))
            .count()
    });
    AttributionSummary {
        runs: n,
        top_outputs,
        mean_shares,
        top_inputs,
        drifted_output,
        top_is_drifted,
        top_rises,
        rise_is_drifted,
    }
}

/// `action[3]` -> 3, for ordering outputs by index rather than as text.
fn output_index(name: &str) -> (usize, String) {
    let index = name
        .rsplit_once('[')
        .and_then(|(_, rest)| rest.strip_suffix(']'))
        .and_then(|i| i.parse().ok())
        .unwrap_or(usize::MAX);
    (index, name.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use envdrift_core::monitor::Share;

    fn attribution(top: &str, shares: &[(&str, f64)], input: Option<&str>) -> Attribution {
        Attribution {
            window_steps: 100,
            top_output: top.into(),
            outputs: shares
                .iter()
                .map(|(n, s)| Share {
                    name: n.to_string(),
                    share: *s,
                })
                .collect(),
            top_input: input.map(str::to_string),
            inputs: Vec::new(),
            rise: Vec::new(),
            top_rise: Some(top.to_string()),
        }
    }

    /// `n` steps of 2 observations and 2 actions, deterministic, varied.
    fn run(n: usize) -> Vec<Transition> {
        (0..n)
            .map(|t| {
                let x = |k: usize| (((t * 7919 + k * 104_729) % 997) as f64 / 997.0) - 0.5;
                Transition {
                    obs: vec![x(0), x(1)],
                    action: vec![x(2), 0.5 * x(3)],
                    reward: 0.0,
                    next_obs: vec![x(0) + 0.1 * x(4), x(1) - 0.1 * x(5)],
                    terminated: t % 200 == 199,
                    truncated: false,
                    agent: None,
                    t: Some(t as u64),
                    episode_start: t % 200 == 0,
                }
            })
            .collect()
    }

    #[test]
    fn the_attribution_at_a_step_is_the_one_a_monitor_stepping_the_run_gives() {
        let snapshot = envdrift_core::model::synthetic_snapshot(
            envdrift_core::model::MonitorKind::GpAction,
            2,
            2,
            8,
            5,
        )
        .unwrap();
        let model = LoadedModel::new(snapshot).unwrap();
        let steps = run(700);
        // Steps out of order, one twice, one at the start (a window of one step).
        let asked = [650, 37, 0, 333, 333];
        let got = attributions_at(&model, &steps, &asked).unwrap();
        for (&at, a) in asked.iter().zip(&got) {
            let mut m = model.monitor();
            for tr in &steps[..=at as usize] {
                m.score(&tr.as_ref()).unwrap();
            }
            let want = m.attribution(&steps[at as usize].as_ref(), 0);
            assert!(want.is_some());
            assert_eq!(*a, want, "step {at}");
        }
        assert_eq!(got[0].as_ref().unwrap().window_steps, 100);
        assert_eq!(got[2].as_ref().unwrap().window_steps, 1);
        // A step beyond the run is an error, not a panic.
        assert!(attributions_at(&model, &steps, &[700]).is_err());
    }

    #[test]
    fn a_summary_counts_tops_and_averages_shares() {
        let a = [
            attribution(
                "action[1]",
                &[("action[1]", 0.7), ("action[0]", 0.3)],
                Some("obs[2]"),
            ),
            attribution(
                "action[0]",
                &[("action[0]", 0.6), ("action[1]", 0.4)],
                Some("obs[2]"),
            ),
            attribution(
                "action[1]",
                &[("action[1]", 0.9), ("action[0]", 0.1)],
                Some("delta_obs[0]"),
            ),
        ];
        let s = summarize(&a, Some("action[1]".into()));
        assert_eq!(s.runs, 3);
        assert_eq!(
            s.top_outputs,
            vec![("action[0]".to_string(), 1), ("action[1]".to_string(), 2)]
        );
        let shares: Vec<f64> = s.mean_shares.iter().map(|(_, v)| *v).collect();
        assert!((shares[0] - (0.3 + 0.6 + 0.1) / 3.0).abs() < 1e-12);
        assert!((shares[1] - (0.7 + 0.4 + 0.9) / 3.0).abs() < 1e-12);
        assert_eq!(
            s.top_inputs,
            vec![("obs[2]".to_string(), 2), ("delta_obs[0]".to_string(), 1)]
        );
        assert_eq!(s.top_is_drifted, Some(2));
        assert!((s.accuracy().unwrap() - 2.0 / 3.0).abs() < 1e-12);
        // Here each attribution's top rise is its top output.
        assert_eq!(s.top_rises, s.top_outputs);
        assert_eq!(s.rise_is_drifted, Some(2));
        assert_eq!(s.rise_accuracy(), s.accuracy());

        // No ground truth, no accuracy; no runs, no shares.
        assert_eq!(summarize(&a, None).accuracy(), None);
        let empty = summarize(&[], Some("action[0]".into()));
        assert_eq!((empty.runs, empty.accuracy()), (0, None));
        // Outputs order by index, not as text: action[10] after action[2].
        assert!(output_index("action[2]") < output_index("action[10]"));
    }
}
