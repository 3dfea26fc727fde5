//! The calibration's reference, episode by episode, and the bootstrap that resamples it.
//!
//! Steps within an episode are not independent (a GP's errors come in runs: a hard stretch of
//! an episode is hard for many steps), so the bootstrap draws whole episodes, uniformly with
//! replacement, and plays them end to end through the real pipeline. Episodes of one policy in
//! one environment are independent draws from the same distribution, which is what the
//! resampling assumes (docs/detectors.md, "False-alarm budget").

use std::sync::Arc;

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use crate::data::Transition;
use crate::model::{CalibrationValues, MonitorKind};
use crate::monitor::{AvgRewardMonitor, LoadedModel, Monitor, MonitorError};

/// Reference episodes as the bootstrap uses them: per-step values (raw GP scores, or rewards
/// for AveStepRew) and where each episode ends.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceEpisodes {
    values: CalibrationValues,
    /// Start of each episode in the values, and one past the last.
    starts: Vec<usize>,
    scored: u64,
}

/// Why reference runs could not become calibration episodes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EpisodesError {
    #[error("reference run {run}, step {step}: {source}")]
    Score {
        run: usize,
        step: usize,
        #[source]
        source: MonitorError,
    },
    #[error("the reference holds no steps")]
    Empty,
    #[error("an episode of {0} steps is longer than a calibration takes (at most {max})", max = u32::MAX)]
    EpisodeTooLong(usize),
    #[error("{0}")]
    Invalid(String),
}

impl ReferenceEpisodes {
    /// The episodes of undrifted runs, scored by `model`'s monitor. Each run starts a fresh
    /// monitor (as an agent's first step does); an episode ends at a terminated or truncated
    /// step, and a run's last steps form an episode of their own even if it did not end
    /// (the recording stopped, the episode did not).
    pub fn from_runs(
        model: &Arc<LoadedModel>,
        runs: &[&[Transition]],
    ) -> Result<Self, EpisodesError> {
        let rewards = matches!(model.kind(), MonitorKind::AvgReward { .. });
        let mut values = Vec::new();
        let mut lengths: Vec<u32> = Vec::new();
        let mut scored = 0u64;
        for (run, rows) in runs.iter().enumerate() {
            let mut monitor = model.monitor();
            let mut len = 0usize;
            for (step, tr) in rows.iter().enumerate() {
                let tr = tr.as_ref();
                if rewards {
                    if !tr.reward.is_finite() {
                        return Err(EpisodesError::Score {
                            run,
                            step,
                            source: MonitorError::NonFinite {
                                field: "reward",
                                index: 0,
                            },
                        });
                    }
                    values.push(tr.reward);
                } else {
                    let s = monitor.score(&tr).map_err(|source| EpisodesError::Score {
                        run,
                        step,
                        source,
                    })?;
                    if let Some(s) = s {
                        if !s.is_finite() {
                            return Err(EpisodesError::Score {
                                run,
                                step,
                                source: MonitorError::NonFiniteScore,
                            });
                        }
                        scored += 1;
                    }
                    values.push(s.unwrap_or(f64::NAN));
                }
                len += 1;
                if tr.terminated || tr.truncated {
                    lengths
                        .push(u32::try_from(len).map_err(|_| EpisodesError::EpisodeTooLong(len))?);
                    len = 0;
                }
            }
            if len > 0 {
                lengths.push(u32::try_from(len).map_err(|_| EpisodesError::EpisodeTooLong(len))?);
            }
        }
        let values = if rewards {
            scored = values.len() as u64;
            CalibrationValues::Rewards { lengths, values }
        } else {
            CalibrationValues::Scores { lengths, values }
        };
        Self::from_values(values, Some(scored))
    }

    /// 200 episodes of 50 scores, varied between 0.5 and 1.5 and the same every time: a
    /// reference for tests and examples that need a calibrated model without fitting or
    /// recording anything (the daemon's budget tests calibrate synthetic snapshots on it).
    pub fn synthetic() -> Result<Self, EpisodesError> {
        let values: Vec<f64> = (0..10_000)
            .map(|i| 1.0 + 0.5 * (((i * 7919) % 101) as f64 / 50.0 - 1.0))
            .collect();
        Self::from_values(
            CalibrationValues::Scores {
                lengths: vec![50; 200],
                values,
            },
            None,
        )
    }

    /// Episodes from stored values (a snapshot's calibration reference), checked.
    pub fn from_values(
        values: CalibrationValues,
        scored: Option<u64>,
    ) -> Result<Self, EpisodesError> {
        values.validate().map_err(EpisodesError::Invalid)?;
        let (lengths, vals) = values.parts();
        if vals.is_empty() {
            return Err(EpisodesError::Empty);
        }
        let mut starts = Vec::with_capacity(lengths.len() + 1);
        let mut at = 0usize;
        for &l in lengths {
            starts.push(at);
            at += l as usize;
        }
        starts.push(at);
        let scored = scored.unwrap_or_else(|| match &values {
            CalibrationValues::Scores { values, .. } => {
                values.iter().filter(|v| !v.is_nan()).count() as u64
            }
            CalibrationValues::Rewards { values, .. } => values.len() as u64,
        });
        Ok(Self {
            values,
            starts,
            scored,
        })
    }

    pub fn episodes(&self) -> usize {
        self.starts.len() - 1
    }

    pub fn steps(&self) -> usize {
        self.values.parts().1.len()
    }

    /// Steps that gave a score.
    pub fn scored(&self) -> u64 {
        self.scored
    }

    pub fn mean_episode_len(&self) -> f64 {
        self.steps() as f64 / self.episodes().max(1) as f64
    }

    /// The values as stored in a snapshot.
    pub fn values(&self) -> &CalibrationValues {
        &self.values
    }

    /// An endless resampled stream, seeded.
    pub(crate) fn bootstrap(&self, model: &LoadedModel, seed: u64) -> Bootstrap<'_> {
        let rewards = match (&self.values, model.kind()) {
            (CalibrationValues::Rewards { .. }, MonitorKind::AvgReward { window }) => {
                Some(AvgRewardMonitor::new(window))
            }
            _ => None,
        };
        let mut b = Bootstrap {
            episodes: self,
            rng: Pcg64::seed_from_u64(seed),
            at: 0,
            end: 0,
            rewards,
        };
        b.next_episode();
        b
    }
}

/// One resampled stream: whole reference episodes drawn uniformly with replacement, end to
/// end. Yields what the pipeline's detection half takes: the raw score (or none) and whether
/// the step ends an episode.
pub(crate) struct Bootstrap<'a> {
    episodes: &'a ReferenceEpisodes,
    rng: Pcg64,
    at: usize,
    end: usize,
    /// AveStepRew's moving mean, run over the resampled rewards.
    rewards: Option<AvgRewardMonitor>,
}

impl Bootstrap<'_> {
    fn next_episode(&mut self) {
        let e = self.rng.random_range(0..self.episodes.episodes());
        self.at = self.episodes.starts[e];
        self.end = self.episodes.starts[e + 1];
    }

    /// The next step: `(raw score, episode ends here)`.
    #[inline]
    pub(crate) fn next_step(&mut self) -> (Option<f64>, bool) {
        let v = self.episodes.values.parts().1[self.at];
        self.at += 1;
        let last = self.at == self.end;
        if last {
            self.next_episode();
        }
        let raw = match self.rewards.as_mut() {
            Some(m) => {
                let tr = crate::data::TransitionRef {
                    obs: &[],
                    action: &[],
                    reward: v,
                    next_obs: &[],
                    terminated: last,
                    truncated: false,
                };
                // Rewards were checked finite when the episodes were made.
                m.score(&tr).ok().flatten()
            }
            None => (!v.is_nan()).then_some(v),
        };
        (raw, last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scores(lengths: Vec<u32>, values: Vec<f64>) -> ReferenceEpisodes {
        ReferenceEpisodes::from_values(CalibrationValues::Scores { lengths, values }, None).unwrap()
    }

    #[test]
    fn resamples_whole_episodes_in_order() {
        let eps = scores(vec![2, 3], vec![1.0, 2.0, 10.0, f64::NAN, 30.0]);
        assert_eq!((eps.episodes(), eps.steps(), eps.scored()), (2, 5, 4));
        let model = crate::monitor::LoadedModel::new(
            crate::model::synthetic_snapshot(MonitorKind::GpAction, 1, 1, 4, 0).unwrap(),
        )
        .unwrap();
        let mut b = eps.bootstrap(&model, 3);
        let mut seen = Vec::new();
        for _ in 0..200 {
            seen.push(b.next_step());
        }
        // Every episode appears whole: a 1.0 is followed by 2.0 (its end), a 10.0 by none
        // and then 30.0 (its end).
        for w in seen.windows(3) {
            if w[0] == (Some(1.0), false) {
                assert_eq!(w[1], (Some(2.0), true));
            }
            if w[0] == (Some(10.0), false) {
                assert_eq!(w[1], (None, false));
                assert_eq!(w[2], (Some(30.0), true));
            }
        }
        let firsts = seen.iter().filter(|s| s.0 == Some(1.0)).count();
        let tens = seen.iter().filter(|s| s.0 == Some(10.0)).count();
        assert!(
            firsts > 10 && tens > 10,
            "both episodes drawn: {firsts}, {tens}"
        );
        // The same seed draws the same stream.
        let mut again = eps.bootstrap(&model, 3);
        assert!(seen.iter().all(|s| *s == again.next_step()));
    }

    #[test]
    fn refuses_inconsistent_values() {
        let bad = CalibrationValues::Scores {
            lengths: vec![2, 2],
            values: vec![0.0; 3],
        };
        assert!(ReferenceEpisodes::from_values(bad, None).is_err());
        let inf = CalibrationValues::Scores {
            lengths: vec![1],
            values: vec![f64::INFINITY],
        };
        assert!(ReferenceEpisodes::from_values(inf, None).is_err());
        let empty = CalibrationValues::Scores {
            lengths: vec![],
            values: vec![],
        };
        assert_eq!(
            ReferenceEpisodes::from_values(empty, None),
            Err(EpisodesError::Empty)
        );
    }
}
