use std::sync::Arc;

use super::attribution::{Attribution, OutputWindow};
use super::scratch::GpBatch;
use super::{
    LoadedModel, Monitor, MonitorError, MonitorState, ScoreScratch, check_transition, mse,
};
use crate::data::TransitionRef;
use crate::detect::{DriftDirection, StateError};
use crate::gp::{BATCH_INPUTS, BATCH_MIN_FEATURES, BATCH_MIN_INPUTS};
use crate::model::{LabelTransform, MonitorKind, ScoreSettings};

/// The one definition of the GP monitors' regression problems, shared by the monitors and the
/// trainer so that a model is always scored on exactly the inputs it was fitted on:
///
/// - GPAction: input `concat(S_t, S_{t+1} - S_t)`, target `A_t` (label-cleaned);
/// - GPState: input `concat(S_t, A_t)` (action label-cleaned), target `S_{t+1} - S_t`.
///
/// `input` and `target` must have the kind's GP dimensions for the transition's sizes (callers
/// check the transition first); AveStepRew has no GP and writes nothing.
pub fn gp_example(
    kind: MonitorKind,
    tr: &TransitionRef<'_>,
    label: Option<LabelTransform>,
    input: &mut [f64],
    target: &mut [f64],
) {
    let o = tr.obs.len();
    let (head, tail) = input.split_at_mut(o.min(input.len()));
    for (i, x) in head.iter_mut().zip(tr.obs) {
        *i = *x;
    }
    let (action, change) = match kind {
        MonitorKind::GpAction => (target, tail),
        MonitorKind::GpState => (tail, target),
        MonitorKind::AvgReward { .. } => return,
    };
    for (a, x) in action.iter_mut().zip(tr.action) {
        *a = *x;
    }
    if let Some(t) = label {
        t.apply(action);
    }
    for ((d, n), x) in change.iter_mut().zip(tr.next_obs).zip(tr.obs) {
        *d = n - x;
    }
}

/// GPAction (the paper's method) or GPState (its baseline): a mean over the GP's outputs of
/// the error between prediction and truth, as the model's [`ScoreSettings`] say (the paper's
/// squared error, or one weighed by the predictive variance). GPAction asks how well the
/// training environment's dynamics explain the action the agent took; if the world changes,
/// `(S_t, S_{t+1} - S_t)` no longer implies `A_t` and the error grows. GPState is a forward
/// model of the state change.
#[derive(Debug, Clone)]
pub struct GpMonitor {
    kind: MonitorKind,
    settings: ScoreSettings,
    model: Arc<LoadedModel>,
    input: Vec<f64>,
    scratch: Vec<f64>,
    kbuf: Vec<f64>,
    predicted: Vec<f64>,
    variance: Vec<f64>,
    target: Vec<f64>,
    /// Where the score's compression starts, in the score's units (0: off); from the model's
    /// settings and scale, once.
    compress_at: f64,
    /// Transitions seen since the episode began (saturating).
    episode_step: u32,
    /// Each output's error term over the recent scored steps, for an alarm's attribution
    /// (`attribution.rs`). Not part of the checkpoint: it describes the last hundred steps,
    /// which a restarted daemon sees again within a hundred steps.
    window: OutputWindow,
}

/// How much a step's compression shrank its score: `compressed(raw) / raw`, 1 when off. Its
/// per-output terms are scaled by it, so the attribution window's total is the sum of the
/// scores the detector saw.
#[inline]
fn compression_factor(raw: f64, at: f64) -> f64 {
    if at > 0.0 && raw > 0.0 {
        ScoreSettings::compressed(raw, at) / raw
    } else {
        1.0
    }
}

/// One scored step's squared errors, scaled by `factor`, into the window's next row.
#[inline]
fn record_squared_errors(
    window: &mut OutputWindow,
    target: &[f64],
    predicted: &[f64],
    factor: f64,
) {
    for ((w, y), mu) in window.next_row().iter_mut().zip(target).zip(predicted) {
        *w = (y - mu) * (y - mu) * factor;
    }
}

impl GpMonitor {
    /// The model must be a GP snapshot (as [`LoadedModel::monitor`] guarantees); buffers are
    /// sized here so a step allocates nothing.
    pub(super) fn new(model: Arc<LoadedModel>) -> Self {
        let s = &model.snapshot;
        let kind = s.kind;
        let (din, dout) = kind.gp_dims(s.obs_dim, s.action_dim).unwrap_or((0, 0));
        let m = s.gp.as_ref().map_or(0, |g| g.max_inducing());
        let scale = s.gp.as_ref().map_or(1.0, |g| s.score.kind.natural_scale(g));
        let compress_at = s.score.compress_at(scale);
        Self {
            kind,
            settings: s.score,
            model,
            input: vec![0.0; din],
            scratch: vec![0.0; din],
            kbuf: vec![0.0; m],
            predicted: vec![0.0; dout],
            variance: vec![0.0; dout],
            target: vec![0.0; dout],
            compress_at,
            episode_step: 0,
            window: OutputWindow::new(dout),
        }
    }
}

impl GpMonitor {
    /// [`Monitor::score_many`] for at most [`BATCH_INPUTS`] transitions: the checks and the
    /// episode counting row by row as [`Monitor::score`] does them, then one batched
    /// prediction (or, under [`BATCH_MIN_INPUTS`] rows or [`BATCH_MIN_FEATURES`] features, one
    /// at a time), then the scores. If any score is not finite, the chunk is scored again one
    /// transition at a time from the state before it, so the results and the episode count
    /// are exactly `score`'s.
    fn score_chunk(
        &mut self,
        chunk: &[TransitionRef<'_>],
        out: &mut Vec<Result<Option<f64>, MonitorError>>,
        scratch: &mut ScoreScratch,
    ) {
        let model = Arc::clone(&self.model);
        let s = &model.snapshot;
        let Some(gp) = s.gp.as_ref() else {
            out.extend(chunk.iter().map(|tr| self.score(tr)));
            return;
        };
        let (din, dout) = (self.input.len(), self.target.len());
        let b = scratch.gp_batch(gp, din, dout);
        let base = out.len();
        let before = self.episode_step;
        b.rows.clear();
        for (i, tr) in chunk.iter().enumerate() {
            if let Err(e) = check_transition(tr, s.obs_dim, s.action_dim) {
                out.push(Err(e));
                continue;
            }
            let in_episode = self.episode_step;
            self.episode_step = if tr.terminated || tr.truncated {
                0
            } else {
                in_episode.saturating_add(1)
            };
            out.push(Ok(None));
            if in_episode < self.settings.skip_after_reset {
                continue;
            }
            let r = b.rows.len();
            gp_example(
                self.kind,
                tr,
                s.label_transform,
                &mut b.inputs[r * din..(r + 1) * din],
                &mut b.targets[r * dout..(r + 1) * dout],
            );
            b.rows.push(i);
        }
        let n = b.rows.len();
        let predicted = if n >= BATCH_MIN_INPUTS && gp.feature_dim() >= BATCH_MIN_FEATURES {
            let GpBatch {
                mean,
                inputs,
                predicted,
                ..
            } = &mut *b;
            gp.predict_mean_batch(&inputs[..n * din], mean, predicted)
                .is_ok()
        } else {
            for r in 0..n {
                gp.predict_mean_into(
                    &b.inputs[r * din..(r + 1) * din],
                    &mut self.scratch,
                    &mut b.predicted[r * dout..(r + 1) * dout],
                );
            }
            true
        };
        let mut finite = predicted;
        if finite {
            for r in 0..n {
                let span = r * dout..(r + 1) * dout;
                let score = ScoreSettings::compressed(
                    mse(&b.targets[span.clone()], &b.predicted[span]),
                    self.compress_at,
                );
                if !score.is_finite() {
                    finite = false;
                    break;
                }
                out[base + b.rows[r]] = Ok(Some(score));
            }
        }
        if finite {
            // Only now that every row is accepted, in order, so that a chunk scored again one
            // at a time below records each step once.
            for r in 0..n {
                let span = r * dout..(r + 1) * dout;
                let (y, mu) = (&b.targets[span.clone()], &b.predicted[span]);
                let factor = compression_factor(mse(y, mu), self.compress_at);
                record_squared_errors(&mut self.window, y, mu, factor);
            }
        } else {
            self.episode_step = before;
            out.truncate(base);
            out.extend(chunk.iter().map(|tr| self.score(tr)));
        }
    }
}

impl Monitor for GpMonitor {
    fn kind(&self) -> MonitorKind {
        self.kind
    }

    fn direction(&self) -> DriftDirection {
        DriftDirection::Up
    }

    fn score(&mut self, tr: &TransitionRef<'_>) -> Result<Option<f64>, MonitorError> {
        let s = &self.model.snapshot;
        check_transition(tr, s.obs_dim, s.action_dim)?;
        let Some(gp) = s.gp.as_ref() else {
            return Err(MonitorError::NonFiniteScore);
        };
        let in_episode = self.episode_step;
        let next = if tr.terminated || tr.truncated {
            0
        } else {
            in_episode.saturating_add(1)
        };
        if in_episode < self.settings.skip_after_reset {
            self.episode_step = next;
            return Ok(None);
        }
        gp_example(
            self.kind,
            tr,
            s.label_transform,
            &mut self.input,
            &mut self.target,
        );
        let kind = self.settings.kind;
        let raw = if kind.needs_variance() {
            gp.predict_mean_var_into(
                &self.input,
                &mut self.scratch,
                &mut self.kbuf,
                &mut self.predicted,
                &mut self.variance,
            );
            let n = self.target.len() as f64;
            self.target
                .iter()
                .zip(&self.predicted)
                .zip(&self.variance)
                .zip(&gp.outputs)
                .map(|(((y, mu), var), out)| kind.term(y - mu, var + out.noise))
                .sum::<f64>()
                / n
        } else {
            gp.predict_mean_into(&self.input, &mut self.scratch, &mut self.predicted);
            mse(&self.target, &self.predicted)
        };
        let score = ScoreSettings::compressed(raw, self.compress_at);
        if score.is_finite() {
            self.episode_step = next;
            let factor = compression_factor(raw, self.compress_at);
            if kind.needs_variance() {
                for ((((w, y), mu), var), out) in self
                    .window
                    .next_row()
                    .iter_mut()
                    .zip(&self.target)
                    .zip(&self.predicted)
                    .zip(&self.variance)
                    .zip(&gp.outputs)
                {
                    *w = kind.error_term(y - mu, var + out.noise) * factor;
                }
            } else {
                record_squared_errors(&mut self.window, &self.target, &self.predicted, factor);
            }
            Ok(Some(score))
        } else {
            Err(MonitorError::NonFiniteScore)
        }
    }

    fn score_many(
        &mut self,
        trs: &[TransitionRef<'_>],
        out: &mut Vec<Result<Option<f64>, MonitorError>>,
        scratch: &mut ScoreScratch,
    ) {
        out.clear();
        // The variance-weighed scores need `m^2` more per row, which the batch does not
        // cover: one at a time.
        if self.settings.kind.needs_variance() || self.model.snapshot.gp.is_none() {
            out.extend(trs.iter().map(|tr| self.score(tr)));
            return;
        }
        for chunk in trs.chunks(BATCH_INPUTS) {
            self.score_chunk(chunk, out, scratch);
        }
    }

    fn reset(&mut self) {
        self.episode_step = 0;
        self.window.clear();
    }

    fn attribution(&self, tr: &TransitionRef<'_>, ahead: usize) -> Option<Attribution> {
        let s = &self.model.snapshot;
        let gp = s.gp.as_ref()?;
        check_transition(tr, s.obs_dim, s.action_dim).ok()?;
        let (din, dout) = (self.input.len(), self.target.len());
        let mut sums = vec![0.0; dout];
        let steps = self.window.sums(ahead, &mut sums);
        if steps == 0 {
            return None;
        }
        let (mut input, mut target) = (vec![0.0; din], vec![0.0; dout]);
        gp_example(self.kind, tr, s.label_transform, &mut input, &mut target);
        let features = gp.feature_dim();
        let mut grads = vec![0.0; dout * features];
        let mut raw = vec![0.0; din];
        for (j, g) in grads.chunks_exact_mut(features.max(1)).enumerate() {
            gp.predict_mean_grad(j, &input, &mut raw, g);
        }
        // The outputs' undrifted levels: their held-out MSE, what an `mse` term averages to
        // (other scores' terms are on other scales, so they get no rise).
        let levels =
            (s.score.kind == crate::model::ScoreKind::Mse).then_some(s.meta.heldout_mse.as_slice());
        Some(Attribution::new(
            self.kind,
            s.obs_dim,
            &sums,
            steps as u64,
            &grads,
            &gp.standardizer.columns,
            levels,
        ))
    }

    fn state(&self) -> MonitorState {
        MonitorState::Gp {
            episode_step: self.episode_step,
        }
    }

    fn with_state(&self, state: MonitorState) -> Result<Box<dyn Monitor>, StateError> {
        match state {
            MonitorState::Gp { episode_step } => Ok(Box::new(Self {
                episode_step,
                ..self.clone()
            })),
            other => Err(StateError::Invalid {
                owner: "gp monitor",
                field: "state",
                reason: format!("is an {} monitor's", other.name()),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_each_kinds_input_and_target() {
        let tr = TransitionRef {
            obs: &[1.0, 2.0],
            action: &[-0.3, 0.2],
            reward: 0.0,
            next_obs: &[1.5, 1.0],
            terminated: false,
            truncated: false,
        };
        let (mut input, mut target) = ([0.0; 4], [0.0; 2]);
        gp_example(MonitorKind::GpAction, &tr, None, &mut input, &mut target);
        assert_eq!((input, target), ([1.0, 2.0, 0.5, -1.0], [-0.3, 0.2]));
        let label = Some(LabelTransform::LunarLander);
        gp_example(MonitorKind::GpAction, &tr, label, &mut input, &mut target);
        assert_eq!(target, [-1e-5, 0.0]);
        gp_example(MonitorKind::GpState, &tr, label, &mut input, &mut target);
        assert_eq!((input, target), ([1.0, 2.0, -1e-5, 0.0], [0.5, -1.0]));
    }

    fn transition<'a>(
        obs: &'a [f64],
        action: &'a [f64],
        next: &'a [f64],
        end: bool,
    ) -> TransitionRef<'a> {
        TransitionRef {
            obs,
            action,
            reward: 0.0,
            next_obs: next,
            terminated: false,
            truncated: end,
        }
    }

    /// A synthetic GPAction model of `obs` observations, `action` actions and `points`
    /// inducing points, scored as `score` says.
    fn model_of(
        obs: usize,
        action: usize,
        points: usize,
        seed: u64,
        score: ScoreSettings,
    ) -> Arc<LoadedModel> {
        let mut s =
            crate::model::synthetic_snapshot(MonitorKind::GpAction, obs, action, points, seed)
                .unwrap();
        s.score = score;
        LoadedModel::new(s).unwrap()
    }

    fn model_with(score: ScoreSettings) -> Arc<LoadedModel> {
        model_of(2, 2, 8, 11, score)
    }

    #[test]
    fn the_variance_weighed_scores_follow_their_formulas() {
        use crate::model::ScoreKind;
        let (obs, action, next) = ([0.3, -0.2], [0.5, -1.0], [0.1, 0.4]);
        let tr = transition(&obs, &action, &next, false);
        let score = |kind| {
            let m = model_with(ScoreSettings {
                kind,
                ..ScoreSettings::PAPER
            });
            m.monitor().score(&tr).unwrap().unwrap()
        };
        // By hand: the GP's mean and variance at the input, output by output.
        let m = model_with(ScoreSettings::PAPER);
        let gp = m.snapshot.gp.as_ref().unwrap();
        let x = [0.3, -0.2, 0.1 - 0.3, 0.4 + 0.2];
        let mut z = [0.0; 4];
        gp.standardizer.apply_into(&x, &mut z);
        let (mut mse, mut ssr, mut nlpd) = (0.0, 0.0, 0.0);
        for (j, out) in gp.outputs.iter().enumerate() {
            let e = action[j] - out.predict_mean(&z);
            let v = out.predict_var(&z) + out.noise;
            mse += e * e / 2.0;
            ssr += e * e / v / 2.0;
            nlpd += (0.5 * (2.0 * std::f64::consts::PI * v).ln() + 0.5 * e * e / v) / 2.0;
        }
        for (kind, want) in [
            (ScoreKind::Mse, mse),
            (ScoreKind::Ssr, ssr),
            (ScoreKind::Nlpd, nlpd),
        ] {
            let got = score(kind);
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                "{kind:?}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn compression_applies_to_the_mean_error_at_the_models_scale() {
        let (obs, action, next) = ([0.3, -0.2], [0.5, -1.0], [0.1, 0.4]);
        let tr = transition(&obs, &action, &next, false);
        let plain = model_with(ScoreSettings::PAPER);
        let mse = plain.monitor().score(&tr).unwrap().unwrap();
        let compressed = model_with(ScoreSettings {
            compress: 0.05,
            ..ScoreSettings::PAPER
        });
        let gp = compressed.snapshot.gp.as_ref().unwrap();
        let at = 0.05 * crate::model::ScoreKind::Mse.natural_scale(gp);
        let got = compressed.monitor().score(&tr).unwrap().unwrap();
        assert!(((mse / at).ln_1p() - got).abs() < 1e-12, "{got} vs {mse}");
    }

    #[test]
    fn skips_the_first_steps_of_every_episode() {
        let m = model_with(ScoreSettings {
            skip_after_reset: 2,
            ..ScoreSettings::PAPER
        });
        let mut mon = m.monitor();
        let (o, a) = ([0.1, 0.2], [0.0, 0.0]);
        // Episode of 4 steps (the last truncated), then a new one: None, None, score, score,
        // then None, None, score again.
        let ends = [false, false, false, true, false, false, false];
        let scored: Vec<bool> = ends
            .iter()
            .map(|&end| mon.score(&transition(&o, &a, &o, end)).unwrap().is_some())
            .collect();
        assert_eq!(scored, [false, false, true, true, false, false, true]);
        // A rejected transition does not count as a step of the episode.
        let mut mon = m.monitor();
        assert!(mon.score(&transition(&[0.1], &a, &[0.1], false)).is_err());
        assert!(mon.score(&transition(&o, &a, &o, false)).unwrap().is_none());
        assert!(mon.score(&transition(&o, &a, &o, false)).unwrap().is_none());
        assert!(mon.score(&transition(&o, &a, &o, false)).unwrap().is_some());
        // reset() starts a new episode.
        mon.reset();
        assert!(mon.score(&transition(&o, &a, &o, false)).unwrap().is_none());
    }

    /// Observations per transition of [`run`]: twenty GP features for GPAction, enough for
    /// the batched path ([`BATCH_MIN_FEATURES`]).
    const OBS: usize = 10;

    /// Transitions of an [`OBS`]-observation, 1-action agent: episodes of 7, some of them
    /// rejects (a short observation, a NaN).
    /// Observation, action, next observation, episode end.
    type Row = (Vec<f64>, Vec<f64>, Vec<f64>, bool);

    fn run(n: usize) -> Vec<Row> {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        (0..n)
            .map(|i| {
                let mut obs: Vec<f64> = (0..OBS).map(|_| next()).collect();
                let next_obs: Vec<f64> = obs.iter().map(|x| x + 0.1 * next()).collect();
                let action = vec![next()];
                if i % 37 == 5 {
                    obs.pop();
                }
                if i % 53 == 9 {
                    obs[0] = f64::NAN;
                }
                (obs, action, next_obs, i % 7 == 6)
            })
            .collect()
    }

    #[test]
    fn scoring_many_at_once_is_scoring_each_in_turn() {
        let score = ScoreSettings {
            skip_after_reset: 2,
            ..ScoreSettings::PAPER
        };
        let m = model_of(OBS, 1, 20, 4, score);
        let data = run(300);
        let trs: Vec<TransitionRef<'_>> = data
            .iter()
            .map(|(o, a, n, end)| transition(o, a, n, *end))
            .collect();
        // One scratch for all the calls, as a daemon worker keeps it.
        let mut scratch = ScoreScratch::new();
        // Lengths around the batch and its minimum: a tail under it, whole batches, both.
        for len in [1, 15, 16, 64, 65, 150, 300] {
            let mut one = m.monitor();
            let want: Vec<_> = trs[..len].iter().map(|tr| one.score(tr)).collect();
            let mut many = m.monitor();
            let mut got = Vec::new();
            many.score_many(&trs[..len], &mut got, &mut scratch);
            assert_eq!(got.len(), want.len());
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                match (g, w) {
                    // One output: the square root of the score is the error, and the two
                    // predictions agree to rounding of the mean's terms.
                    (Ok(Some(g)), Ok(Some(w))) => assert!(
                        (g.sqrt() - w.sqrt()).abs() <= 1e-10,
                        "len {len} step {i}: {g} vs {w}"
                    ),
                    _ => assert_eq!(g, w, "len {len} step {i}"),
                }
            }
            assert!(want.iter().any(|w| matches!(w, Ok(Some(_)))) || len < 16);
            assert_eq!(many.state(), one.state(), "len {len}");
        }
        assert_eq!(scratch.shapes(), 1);
        // Rejects and warm-up steps occur in the run.
        let mut one = m.monitor();
        let all: Vec<_> = trs.iter().map(|tr| one.score(tr)).collect();
        assert!(all.iter().any(|r| r.is_err()));
        assert!(all.iter().any(|r| matches!(r, Ok(None))));
    }

    #[test]
    fn one_scratch_serves_models_of_different_shapes_in_turn() {
        let model = |obs, points| model_of(obs, 1, points, 7, ScoreSettings::PAPER);
        // Ten features and 20 points, fourteen and 20, ten and 40: three shapes.
        let models = [model(5, 20), model(7, 20), model(5, 40)];
        let runs: Vec<Vec<_>> = [5usize, 7, 5]
            .iter()
            .map(|&obs| {
                run(100)
                    .into_iter()
                    .map(|(mut o, a, mut n, end)| {
                        o.resize(obs, 0.2);
                        n.resize(obs, -0.1);
                        (o, a, n, end)
                    })
                    .collect()
            })
            .collect();
        let mut scratch = ScoreScratch::new();
        let mut monitors: Vec<_> = models.iter().map(|m| m.monitor()).collect();
        let mut singles: Vec<_> = models.iter().map(|m| m.monitor()).collect();
        let mut got = Vec::new();
        // Interleaved chunks of 32, so each model finds the others' buffers in the scratch.
        for start in (0..100).step_by(32) {
            for k in 0..3 {
                let trs: Vec<_> = runs[k][start..(start + 32).min(100)]
                    .iter()
                    .map(|(o, a, n, end)| transition(o, a, n, *end))
                    .collect();
                monitors[k].score_many(&trs, &mut got, &mut scratch);
                for (i, (g, tr)) in got.iter().zip(&trs).enumerate() {
                    let w = singles[k].score(tr);
                    match (g, &w) {
                        (Ok(Some(g)), Ok(Some(w))) => assert!(
                            (g.sqrt() - w.sqrt()).abs() <= 1e-10,
                            "model {k} step {}: {g} vs {w}",
                            start + i
                        ),
                        _ => assert_eq!(g, &w, "model {k} step {}", start + i),
                    }
                }
            }
        }
        assert_eq!(scratch.shapes(), 3);
    }

    #[test]
    fn a_pipeline_stepping_many_raises_what_stepping_each_raises() {
        use crate::detect::DetectorSpec;
        use crate::monitor::{Pipeline, PipelineOptions};
        let m = model_of(OBS, 2, 8, 11, ScoreSettings::PAPER);
        let spec = DetectorSpec::parse("page-hinkley", &[]).unwrap();
        // Steady, then actions far from what the dynamics imply: alarms.
        let data: Vec<_> = run(400)
            .into_iter()
            .enumerate()
            .map(|(i, (o, a, n, end))| {
                let shift = if i >= 200 { 3.0 } else { 0.0 };
                (o, vec![a[0] + shift, a[0] - shift], n, end)
            })
            .collect();
        let trs: Vec<TransitionRef<'_>> = data
            .iter()
            .map(|(o, a, n, end)| transition(o, a, n, *end))
            .collect();
        let mut one = Pipeline::new(Arc::clone(&m), &spec, PipelineOptions::default()).unwrap();
        let want: Vec<_> = trs.iter().map(|tr| one.step(tr)).collect();
        let mut many = Pipeline::new(Arc::clone(&m), &spec, PipelineOptions::default()).unwrap();
        let (mut scratch, mut got) = (crate::monitor::StepScratch::new(), Vec::new());
        many.step_many(&trs, &mut scratch, &mut got);
        let alarms = |v: &[Result<crate::monitor::StepOutcome, _>]| -> Vec<u64> {
            v.iter()
                .filter_map(|o| o.as_ref().ok().filter(|o| o.alarm).map(|o| o.step))
                .collect()
        };
        assert!(!alarms(&want).is_empty());
        assert_eq!(alarms(&got), alarms(&want));
        assert_eq!(
            got.iter().map(|o| o.is_ok()).collect::<Vec<_>>(),
            want.iter().map(|o| o.is_ok()).collect::<Vec<_>>()
        );
        assert_eq!((many.steps(), many.alarms()), (one.steps(), one.alarms()));
    }

    /// A drift in one action dimension (action 1 off by 10 from step 200) makes it the top
    /// output of every alarm after it, whether the pipeline steps one transition at a time
    /// or many (the window then ends at the alarm's step, not at the batch's end), for the
    /// plain score, a compressed one and a variance-weighed one; the shares sum to 1, and the
    /// input sensitivities too.
    #[test]
    fn a_drift_in_one_action_dimension_tops_the_alarms_attribution() {
        use crate::detect::DetectorSpec;
        use crate::model::ScoreKind;
        use crate::monitor::{Pipeline, PipelineOptions, StepScratch};
        let spec = DetectorSpec::parse("page-hinkley", &[]).unwrap();
        let data: Vec<_> = run(600)
            .into_iter()
            .enumerate()
            .map(|(i, (o, a, n, end))| {
                let shift = if i >= 200 { 10.0 } else { 0.0 };
                (o, vec![a[0], a[0] + shift], n, end)
            })
            .collect();
        let trs: Vec<TransitionRef<'_>> = data
            .iter()
            .map(|(o, a, n, end)| transition(o, a, n, *end))
            .collect();
        let compressed = ScoreSettings {
            compress: 0.05,
            skip_after_reset: 2,
            ..ScoreSettings::PAPER
        };
        let ssr = ScoreSettings::PAPER.with_kind(ScoreKind::Ssr);
        // Every detection an alarm, so that many alarms fall inside runs.
        let options = PipelineOptions {
            alarm_holdoff: 0,
            ..PipelineOptions::default()
        };
        for score in [ScoreSettings::PAPER, compressed, ssr] {
            let m = model_of(OBS, 2, 8, 11, score);
            let mut one = Pipeline::new(Arc::clone(&m), &spec, options).unwrap();
            // Alarms by step, and the pipeline steps of the drift (from transition 200).
            let (mut want, mut drift_from) = (Vec::new(), None);
            for (i, tr) in trs.iter().enumerate() {
                if let Ok(o) = one.step(tr) {
                    if i >= 200 {
                        drift_from.get_or_insert(o.step);
                    }
                    if o.alarm {
                        want.push((o.step, one.take_attribution(o.step).unwrap()));
                        assert!(one.take_attribution(o.step).is_none(), "taken once");
                    }
                }
            }
            let drift_from = drift_from.unwrap();
            let mut many = Pipeline::new(Arc::clone(&m), &spec, options).unwrap();
            let (mut scratch, mut outcomes, mut got) = (StepScratch::new(), Vec::new(), Vec::new());
            // Runs of 100: batches that end past an alarm's step.
            for run in trs.chunks(100) {
                many.step_many(run, &mut scratch, &mut outcomes);
                for o in outcomes.iter().flatten().filter(|o| o.alarm) {
                    got.push((o.step, many.take_attribution(o.step).unwrap()));
                }
            }
            let drifted: Vec<_> = want
                .iter()
                .filter(|(step, _)| *step >= drift_from)
                .collect();
            assert!(!drifted.is_empty(), "{score:?}: no alarm in the drift");
            for (step, a) in &drifted {
                assert_eq!(a.top_output, "action[1]", "{score:?} step {step}: {a:?}");
                assert!(a.window_steps > 0 && a.window_steps <= 100);
                for list in [&a.outputs, &a.inputs] {
                    let total: f64 = list.iter().map(|s| s.share).sum();
                    assert!((total - 1.0).abs() < 1e-9, "{score:?}: {list:?}");
                }
                assert_eq!(a.inputs.len(), 2 * OBS);
                assert!(a.top_input.is_some());
            }
            assert_eq!(got.len(), want.len(), "{score:?}");
            for ((sg, g), (sw, w)) in got.iter().zip(&want) {
                assert_eq!(
                    (sg, &g.top_output, g.window_steps),
                    (sw, &w.top_output, w.window_steps)
                );
                for (x, y) in g
                    .outputs
                    .iter()
                    .zip(&w.outputs)
                    .chain(g.inputs.iter().zip(&w.inputs))
                {
                    assert_eq!(x.name, y.name, "{score:?} step {sg}");
                    assert!(
                        (x.share - y.share).abs() < 1e-6,
                        "{score:?} step {sg}: {x:?} vs {y:?}"
                    );
                }
            }
        }
    }

    /// GPState's outputs are the state change's dimensions: a change in how one state
    /// dimension moves (the fourth, from transition 200) tops its alarms' attribution, named
    /// `delta_obs[3]`, and the inputs are the state and the action.
    #[test]
    fn a_drift_in_one_state_dimension_tops_gp_states_attribution() {
        use crate::detect::DetectorSpec;
        use crate::monitor::{Pipeline, PipelineOptions};
        let s = crate::model::synthetic_snapshot(MonitorKind::GpState, OBS, 1, 8, 3).unwrap();
        let m = LoadedModel::new(s).unwrap();
        let spec = DetectorSpec::parse("page-hinkley", &[]).unwrap();
        let mut p = Pipeline::new(m, &spec, PipelineOptions::default()).unwrap();
        let mut drifted = Vec::new();
        for (i, (o, a, mut n, end)) in run(600).into_iter().enumerate() {
            if i >= 200 && n.len() > 3 {
                n[3] += 5.0;
            }
            if let Ok(out) = p.step(&transition(&o, &a, &n, end))
                && out.alarm
                && i >= 200
            {
                drifted.push(p.take_attribution(out.step).unwrap());
            }
        }
        assert!(!drifted.is_empty());
        for a in &drifted {
            assert_eq!(a.top_output, "delta_obs[3]", "{a:?}");
            assert_eq!(a.outputs.len(), OBS);
            let mut names: Vec<&str> = a.inputs.iter().map(|s| s.name.as_str()).collect();
            names.sort();
            assert!(
                names.contains(&"action[0]") && names.contains(&"obs[9]"),
                "{names:?}"
            );
            assert_eq!(names.len(), OBS + 1);
        }
    }
}
