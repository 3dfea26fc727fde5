/// False alarms and delay of one production run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunOutcome {
    pub false_alarms: u64,
    pub delay: u64,
    /// Whether any alarm came at or after the drift.
    pub detected: bool,
}

/// `alarm_steps` in any order; `missed_delay` is the delay charged when no alarm follows the
/// drift (the paper: 4000). Alarms after the first detection are not counted, as in the paper.
pub fn run_outcome(alarm_steps: &[u64], drift_at: u64, missed_delay: u64) -> RunOutcome {
    let false_alarms = alarm_steps.iter().filter(|&&s| s < drift_at).count() as u64;
    let first = alarm_steps.iter().copied().filter(|&s| s >= drift_at).min();
    RunOutcome {
        false_alarms,
        delay: first.map_or(missed_delay, |s| s - drift_at),
        detected: first.is_some(),
    }
}

/// The paper's normalised score per run of a block: `(z(F) + z(D)) / 2`, z-scores taken over
/// the whole block with the sample standard deviation. A metric constant over the block
/// contributes 0.
pub fn normalised_scores(block: &[RunOutcome]) -> Vec<f64> {
    let z = |values: Vec<f64>| -> Vec<f64> {
        let n = values.len();
        if n < 2 {
            return vec![0.0; n];
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd =
            (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64).sqrt();
        values
            .iter()
            .map(|v| if sd > 0.0 { (v - mean) / sd } else { 0.0 })
            .collect()
    };
    let f = z(block.iter().map(|r| r.false_alarms as f64).collect());
    let d = z(block.iter().map(|r| r.delay as f64).collect());
    f.iter().zip(&d).map(|(f, d)| (f + d) / 2.0).collect()
}

/// Area under the ROC curve for telling `positives` (drifted scores) from `negatives`
/// (undrifted): the Mann-Whitney probability that a positive exceeds a negative, ties counting
/// one half. `None` when either side is empty or holds a non-finite value.
pub fn auc(negatives: &[f64], positives: &[f64]) -> Option<f64> {
    if negatives.is_empty() || positives.is_empty() {
        return None;
    }
    if negatives.iter().chain(positives).any(|v| !v.is_finite()) {
        return None;
    }
    let mut all: Vec<(f64, bool)> = negatives
        .iter()
        .map(|&v| (v, false))
        .chain(positives.iter().map(|&v| (v, true)))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Sum of the positives' ranks, ties sharing the mean rank.
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += mean_rank * all[i..=j].iter().filter(|x| x.1).count() as f64;
        i = j + 1;
    }
    let (np, nn) = (positives.len() as f64, negatives.len() as f64);
    Some((rank_sum - np * (np + 1.0) / 2.0) / (np * nn))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_false_alarms_and_first_delay() {
        let r = run_outcome(&[5, 3100, 2999, 3050, 10], 3000, 4000);
        assert_eq!(
            r,
            RunOutcome {
                false_alarms: 3,
                delay: 50,
                detected: true
            }
        );
        let r = run_outcome(&[3000], 3000, 4000);
        assert_eq!((r.false_alarms, r.delay), (0, 0));
        let r = run_outcome(&[1, 2], 3000, 4000);
        assert_eq!(
            r,
            RunOutcome {
                false_alarms: 2,
                delay: 4000,
                detected: false
            }
        );
    }

    #[test]
    fn auc_matches_hand_computed_cases() {
        assert_eq!(auc(&[0.0, 1.0], &[2.0, 3.0]), Some(1.0));
        assert_eq!(auc(&[2.0, 3.0], &[0.0, 1.0]), Some(0.0));
        assert_eq!(auc(&[1.0], &[1.0]), Some(0.5));
        // negatives 1,2,3; positives 2,4: pairs won 1 + 0.5 + 0 + 1 + 1 + 1 = 4.5 of 6.
        assert_eq!(auc(&[1.0, 2.0, 3.0], &[2.0, 4.0]), Some(0.75));
        assert_eq!(auc(&[], &[1.0]), None);
        assert_eq!(auc(&[f64::NAN], &[1.0]), None);
    }
}
