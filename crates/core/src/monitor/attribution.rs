//! Which dimension drifted: at an alarm, which of a GP monitor's outputs carry the recent score
//! (their shares of it), and which inputs the model's prediction is most sensitive to at the
//! alarm's step (the predictive mean's gradient, weighted by those shares).
//!
//! **Output shares.** A GP monitor's score is a mean over its outputs (GPAction: the action's
//! dimensions; GPState: the state change's) of a per-output error term. Each monitor keeps the
//! terms of its last [`ATTRIBUTION_WINDOW`] scored steps in a ring allocated once
//! ([`OutputWindow`]); an alarm sums each output's terms over that window and reports each
//! output's share of the total. A fixed window rather than an exponentially weighted sum:
//! the sums are recomputed at the alarm from the stored terms, so they carry no rounding
//! from millions of running updates, the window has a plain meaning for an operator ("the
//! last 100 scored steps", the default alarm holdoff's length, long enough that one noisy
//! step does not decide and short enough to be the drift's steps rather than the hours
//! before), and a batch scored ahead of the detector (`Pipeline::step_many`) is excluded
//! exactly, which a decayed sum could not undo.
//!
//! Each step's terms are the part of its score that grows with the error (all of it for
//! `mse` and `ssr`; `e^2 / 2v` for `nlpd`, whose log-variance part says nothing about the
//! error and can be negative), scaled by the step's compression factor (`compressed(s) / s`,
//! 1 when compression is off): so the window's total is the sum of the scores the detector
//! saw, and a single step the compression tamed does not decide the shares any more than it
//! moved the detector. With compression off a share is exactly the output's part of the
//! window's summed per-output terms.
//!
//! **Input sensitivity.** At the alarm's input, each output's predictive-mean gradient with
//! respect to the standardised features (the change per training standard deviation of each
//! input, so that a state and its change, or a state and an action, are comparable) is
//! normalised to a distribution over the features (`|g_k| / sum |g|`, so that outputs of
//! different scales count alike), and these are averaged with the output shares as weights:
//! the features the model leans on for the outputs that carry the score. Inputs left out of
//! the GP (constant in training) have no influence and are not listed.

use serde::{Deserialize, Serialize};

use crate::gp::BATCH_INPUTS;
use crate::model::MonitorKind;

/// Scored steps an alarm's output shares are summed over: the alarm's step and the ones
/// before it.
pub const ATTRIBUTION_WINDOW: usize = 100;

/// One dimension's part in an [`Attribution`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Share {
    /// `action[j]`, `delta_obs[i]` (`S_{t+1} - S_t`) or `obs[i]`, as [`output_name`] and
    /// [`input_name`] spell them.
    pub name: String,
    /// Its fraction, in `[0, 1]`; a list's shares sum to 1.
    pub share: f64,
}

/// Which dimension drifted, as an alarm and its incident report it (GP monitors only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attribution {
    /// Scored steps the output shares are over: [`ATTRIBUTION_WINDOW`], or fewer when the
    /// monitor has scored fewer since it started (a restart begins an empty window).
    pub window_steps: u64,
    /// The output with the largest share: the dimension whose errors carry the score.
    pub top_output: String,
    /// Every output's share of the window's summed score, largest first.
    pub outputs: Vec<Share>,
    /// The input the prediction is most sensitive to at the alarm's step; `None` when the
    /// gradient vanishes (an input far from every inducing point).
    pub top_input: Option<String>,
    /// Every input the GP reads, by its share-weighted sensitivity, largest first (empty
    /// when the gradient vanishes).
    pub inputs: Vec<Share>,
    /// Each output's error over the window relative to its own undrifted level (its mean
    /// term over the window divided by its held-out MSE at training), as shares, largest
    /// first: which output's error rose the most, whatever its usual size. `outputs` answers
    /// which carries the score; an output whose errors are always large carries it before and
    /// after a drift elsewhere, and this names the one that changed. Empty when the model has
    /// no per-output held-out MSE or scores other than `mse` (and in logs of older versions).
    #[serde(default)]
    pub rise: Vec<Share>,
    /// The output with the largest rise; `None` when `rise` is empty.
    #[serde(default)]
    pub top_rise: Option<String>,
}

/// The name of output `j` of a monitor of `kind`: `action[j]` for GPAction, `delta_obs[j]`
/// (the change of state dimension `j`) for GPState.
pub fn output_name(kind: MonitorKind, j: usize) -> String {
    match kind {
        MonitorKind::GpState => format!("delta_obs[{j}]"),
        _ => format!("action[{j}]"),
    }
}

/// The name of raw input column `c` of a monitor of `kind` (`crate::monitor::gp_example`'s
/// layout): `obs[i]` then `delta_obs[i]` for GPAction, `obs[i]` then `action[j]` for GPState.
pub fn input_name(kind: MonitorKind, obs_dim: usize, c: usize) -> String {
    if c < obs_dim {
        return format!("obs[{c}]");
    }
    match kind {
        MonitorKind::GpState => format!("action[{}]", c - obs_dim),
        _ => format!("delta_obs[{}]", c - obs_dim),
    }
}

/// Each value's fraction of their sum. A total that is zero or not finite (a window of
/// perfect predictions) gives every dimension the same share, so the shares still sum to 1.
pub fn shares(sums: &[f64]) -> Vec<f64> {
    let total: f64 = sums.iter().map(|s| s.max(0.0)).sum();
    if total > 0.0 && total.is_finite() {
        sums.iter().map(|s| s.max(0.0) / total).collect()
    } else {
        let n = sums.len().max(1) as f64;
        vec![1.0 / n; sums.len()]
    }
}

/// The share-weighted sensitivity of `features` inputs: `grads` holds one gradient per
/// output (row-major, `weights.len()` rows of `features`), each normalised to `|g| / sum |g|`
/// and averaged with `weights`. Outputs whose gradient vanishes drop out and the rest are
/// re-weighted; if every one vanishes the result is empty.
pub fn sensitivity(grads: &[f64], features: usize, weights: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; features];
    let mut used = 0.0;
    for (g, w) in grads.chunks_exact(features.max(1)).zip(weights) {
        let norm: f64 = g.iter().map(|x| x.abs()).sum();
        if !(norm > 0.0 && norm.is_finite()) || *w <= 0.0 {
            continue;
        }
        for (o, x) in out.iter_mut().zip(g) {
            *o += w * x.abs() / norm;
        }
        used += w;
    }
    if used > 0.0 {
        out.iter_mut().for_each(|o| *o /= used);
        out
    } else {
        Vec::new()
    }
}

/// `values` named and sorted, largest first (ties keep their order).
fn ranked(values: &[f64], name: impl Fn(usize) -> String) -> Vec<Share> {
    let mut v: Vec<Share> = values
        .iter()
        .enumerate()
        .map(|(i, &share)| Share {
            name: name(i),
            share,
        })
        .collect();
    v.sort_by(|a, b| b.share.total_cmp(&a.share));
    v
}

impl Attribution {
    /// The attribution of a monitor of `kind` on `obs_dim` observations: `sums` is each
    /// output's summed terms over the `window_steps` of the window; `grads` each output's
    /// gradient over the GP's features (row-major), `columns` the raw input column each
    /// feature reads.
    ///
    /// `levels` is each output's undrifted mean term (the held-out MSE), for
    /// [`Attribution::rise`]; `None`, or a level that is not positive and finite, leaves it
    /// empty.
    pub fn new(
        kind: MonitorKind,
        obs_dim: usize,
        sums: &[f64],
        window_steps: u64,
        grads: &[f64],
        columns: &[usize],
        levels: Option<&[f64]>,
    ) -> Self {
        let out_shares = shares(sums);
        let outputs = ranked(&out_shares, |j| output_name(kind, j));
        let rise = match levels {
            Some(l)
                if l.len() == sums.len()
                    && l.iter().all(|v| v.is_finite() && *v > 0.0)
                    && window_steps > 0 =>
            {
                let ratios: Vec<f64> = sums
                    .iter()
                    .zip(l)
                    .map(|(s, v)| s / window_steps as f64 / v)
                    .collect();
                ranked(&shares(&ratios), |j| output_name(kind, j))
            }
            _ => Vec::new(),
        };
        let sens = sensitivity(grads, columns.len(), &out_shares);
        let inputs = ranked(&sens, |k| {
            input_name(kind, obs_dim, columns.get(k).copied().unwrap_or(k))
        });
        Self {
            window_steps,
            top_output: outputs.first().map(|s| s.name.clone()).unwrap_or_default(),
            top_input: inputs.first().map(|s| s.name.clone()),
            outputs,
            inputs,
            top_rise: rise.first().map(|s| s.name.clone()),
            rise,
        }
    }

    /// One line for logs and `replay`: the top output and input with their shares, and the
    /// output whose error rose most when that is another.
    pub fn summary(&self) -> String {
        let share = |v: &[Share]| v.first().map_or(0.0, |s| s.share * 100.0);
        let rise = match &self.top_rise {
            Some(r) if *r != self.top_output => format!(
                "; rose most against its usual error: {r} ({:.0}% of the rise)",
                share(&self.rise)
            ),
            _ => String::new(),
        };
        let main = match &self.top_input {
            Some(input) => format!(
                "{} ({:.0}% of the last {} steps' score), most sensitive to {input} ({:.0}%)",
                self.top_output,
                share(&self.outputs),
                self.window_steps,
                share(&self.inputs)
            ),
            None => format!(
                "{} ({:.0}% of the last {} steps' score)",
                self.top_output,
                share(&self.outputs),
                self.window_steps
            ),
        };
        main + &rise
    }
}

/// The per-output terms of a monitor's recent scored steps: a ring of
/// [`ATTRIBUTION_WINDOW`] + [`BATCH_INPUTS`] rows, allocated once with the monitor, written
/// in place as steps are scored (no allocation per step). The extra rows hold the steps a
/// batch scores before the detector reaches them, so the window that ends at an alarm's
/// step is always whole.
#[derive(Debug, Clone)]
pub(super) struct OutputWindow {
    outputs: usize,
    values: Vec<f64>,
    /// The row the next step goes to.
    head: usize,
    /// Rows written, at most the capacity.
    len: usize,
}

impl OutputWindow {
    pub(super) fn new(outputs: usize) -> Self {
        Self {
            outputs,
            values: vec![0.0; (ATTRIBUTION_WINDOW + BATCH_INPUTS) * outputs],
            head: 0,
            len: 0,
        }
    }

    fn rows(&self) -> usize {
        ATTRIBUTION_WINDOW + BATCH_INPUTS
    }

    /// The row for the next scored step, to be filled by the caller (every value written).
    pub(super) fn next_row(&mut self) -> &mut [f64] {
        let (at, d) = (self.head, self.outputs);
        self.head = (self.head + 1) % self.rows();
        self.len = (self.len + 1).min(self.rows());
        &mut self.values[at * d..(at + 1) * d]
    }

    /// Each output's terms summed over the last [`ATTRIBUTION_WINDOW`] rows that end `ahead`
    /// rows before the newest, into `sums`; returns how many rows were summed.
    pub(super) fn sums(&self, ahead: usize, sums: &mut [f64]) -> usize {
        sums.fill(0.0);
        let available = self.len.saturating_sub(ahead);
        let n = available.min(ATTRIBUTION_WINDOW);
        let (rows, d) = (self.rows(), self.outputs);
        for back in ahead..ahead + n {
            // The newest row is at head - 1.
            let r = (self.head + rows - 1 - back) % rows;
            for (s, v) in sums.iter_mut().zip(&self.values[r * d..(r + 1) * d]) {
                *s += v;
            }
        }
        n
    }

    pub(super) fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    /// Where its buffer lives, for the test that steps reuse it.
    #[cfg(test)]
    pub(super) fn buffer(&self) -> (*const f64, usize) {
        (self.values.as_ptr(), self.values.capacity())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_sum_to_one_and_rank_the_largest_first() {
        let a = Attribution::new(
            MonitorKind::GpAction,
            2,
            &[1.0, 3.0, 0.0],
            40,
            &[0.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            &[0, 1, 2, 3],
            None,
        );
        let total: f64 = a.outputs.iter().map(|s| s.share).sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert_eq!(a.top_output, "action[1]");
        assert_eq!(
            a.outputs
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>(),
            ["action[1]", "action[0]", "action[2]"]
        );
        assert_eq!(a.outputs[0].share, 0.75);
        // Only output 1 has a gradient (on inputs 0 and 1, equally): it carries all the
        // sensitivity.
        assert_eq!(a.inputs.len(), 4);
        assert_eq!(a.top_input.as_deref(), Some("obs[0]"));
        assert_eq!((a.inputs[0].share, a.inputs[1].share), (0.5, 0.5));
        let total: f64 = a.inputs.iter().map(|s| s.share).sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert!(
            a.summary()
                .starts_with("action[1] (75% of the last 40 steps' score)")
        );
        // Perfect predictions: equal shares, still summing to 1; no gradient: no inputs.
        let flat = Attribution::new(
            MonitorKind::GpState,
            2,
            &[0.0, 0.0],
            1,
            &[0.0; 6],
            &[0, 1, 3],
            None,
        );
        assert_eq!(flat.outputs[0].share, 0.5);
        assert_eq!(flat.top_output, "delta_obs[0]");
        assert!(flat.inputs.is_empty() && flat.top_input.is_none());
        assert!(a.rise.is_empty() && a.top_rise.is_none());
    }

    #[test]
    fn the_rise_names_the_output_whose_error_grew_against_its_own_level() {
        // Output 1's errors are always 100x output 0's: it carries the score (78%) though
        // output 0's error is 8x its usual level and output 1's only 2x.
        let levels = [0.01, 1.0, 0.5];
        let a = Attribution::new(
            MonitorKind::GpAction,
            1,
            &[0.08 * 10.0, 2.0 * 10.0, 0.5 * 10.0],
            10,
            &[],
            &[],
            Some(&levels),
        );
        assert_eq!(a.top_output, "action[1]");
        assert_eq!(a.top_rise.as_deref(), Some("action[0]"));
        let r: Vec<(&str, f64)> = a.rise.iter().map(|s| (s.name.as_str(), s.share)).collect();
        assert_eq!(r[0].0, "action[0]");
        assert!((r[0].1 - 8.0 / 11.0).abs() < 1e-12, "{r:?}");
        assert!((r[1].1 - 2.0 / 11.0).abs() < 1e-12, "{r:?}");
        assert!(
            a.summary()
                .contains("rose most against its usual error: action[0] (73%")
        );
        // Levels that cannot divide: no rise, rather than a made-up one.
        for bad in [
            vec![0.0, 1.0, 1.0],
            vec![1.0, 1.0],
            vec![f64::NAN, 1.0, 1.0],
        ] {
            let a = Attribution::new(
                MonitorKind::GpAction,
                1,
                &[1.0; 3],
                10,
                &[],
                &[],
                Some(&bad),
            );
            assert!(a.rise.is_empty() && a.top_rise.is_none(), "{bad:?}");
        }
    }

    #[test]
    fn sensitivity_weighs_each_outputs_normalised_gradient_by_its_share() {
        // Output 0 (share 0.25) leans on feature 0, output 1 (share 0.75) on feature 1; the
        // scale of a gradient does not matter, only its direction.
        let s = sensitivity(&[2.0, 0.0, 0.0, -1e-3], 2, &[0.25, 0.75]);
        assert_eq!(s, [0.25, 0.75]);
        // An output with no gradient drops out and the others are re-weighted.
        let s = sensitivity(&[0.0, 0.0, 0.0, 5.0], 2, &[0.9, 0.1]);
        assert_eq!(s, [0.0, 1.0]);
        assert!(sensitivity(&[0.0; 4], 2, &[0.5, 0.5]).is_empty());
    }

    #[test]
    fn names_follow_the_gp_examples_layout() {
        assert_eq!(input_name(MonitorKind::GpAction, 3, 1), "obs[1]");
        assert_eq!(input_name(MonitorKind::GpAction, 3, 4), "delta_obs[1]");
        assert_eq!(input_name(MonitorKind::GpState, 3, 4), "action[1]");
        assert_eq!(output_name(MonitorKind::GpAction, 2), "action[2]");
        assert_eq!(output_name(MonitorKind::GpState, 2), "delta_obs[2]");
    }

    #[test]
    fn the_window_sums_the_last_rows_before_those_ahead() {
        let mut w = OutputWindow::new(2);
        let buffer = w.buffer();
        let mut sums = [0.0; 2];
        assert_eq!(w.sums(0, &mut sums), 0);
        // Row i holds (i, 1).
        for i in 0..500 {
            w.next_row().copy_from_slice(&[i as f64, 1.0]);
        }
        // The last 100 rows: 400..=499.
        assert_eq!(w.sums(0, &mut sums), ATTRIBUTION_WINDOW);
        assert_eq!(sums, [(400..500).sum::<i32>() as f64, 100.0]);
        // Ending 30 rows before the newest: 370..=469.
        assert_eq!(w.sums(30, &mut sums), ATTRIBUTION_WINDOW);
        assert_eq!(sums, [(370..470).sum::<i32>() as f64, 100.0]);
        // A young window: what there is.
        let mut young = OutputWindow::new(2);
        for i in 0..10 {
            young.next_row().copy_from_slice(&[i as f64, 0.0]);
        }
        assert_eq!(young.sums(4, &mut sums), 6);
        assert_eq!(sums, [15.0, 0.0]);
        young.clear();
        assert_eq!(young.sums(0, &mut sums), 0);
        // Five hundred steps wrote into the buffer made at the start.
        assert_eq!(w.buffer(), buffer);
    }
}
