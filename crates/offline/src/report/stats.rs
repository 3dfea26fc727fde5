//! The ranking behind the paper's Fig. 1: average ranks per metric, the Friedman test with its
//! p-value, and the Nemenyi critical difference with the groups a CD diagram joins.

use statrs::distribution::{ChiSquared, ContinuousCDF};

use crate::eval::{EvalReport, METHODS, friedman};

/// A metric the methods are ranked on (lower is better for all three).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Metric {
    FalseAlarms,
    Delay,
    Score,
}

impl Metric {
    pub(crate) const ALL: [Metric; 3] = [Metric::FalseAlarms, Metric::Delay, Metric::Score];

    /// The name in the published CSVs, also used in ours and in file names.
    pub(crate) fn key(self) -> &'static str {
        match self {
            Metric::FalseAlarms => "false_alarms",
            Metric::Delay => "delay",
            Metric::Score => "norm_score",
        }
    }

    pub(crate) fn from_key(key: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.key() == key)
    }

    pub(crate) fn label(self) -> &'static str {
        match self {
            Metric::FalseAlarms => "false alarms (F)",
            Metric::Delay => "delay (D)",
            Metric::Score => "normalised score (S)",
        }
    }

    pub(crate) fn letter(self) -> &'static str {
        match self {
            Metric::FalseAlarms => "F",
            Metric::Delay => "D",
            Metric::Score => "S",
        }
    }
}

/// The Nemenyi test's critical values `q_0.05` for k = 2..=10 methods (Demšar 2006, Table 5a:
/// the Studentized range statistic divided by sqrt 2).
const Q_05: [f64; 9] = [
    1.960, 2.343, 2.569, 2.728, 2.850, 2.949, 3.031, 3.102, 3.164,
];

/// The Nemenyi critical difference at alpha 0.05 for `k` methods ranked over `n` rows:
/// `q_0.05 * sqrt(k (k + 1) / (6 n))`. Two methods whose average ranks differ by at least this
/// much differ significantly. `None` outside the tabulated k = 2..=10, or with no rows.
pub(crate) fn nemenyi_cd(k: usize, n: usize) -> Option<f64> {
    let q = *Q_05.get(k.checked_sub(2)?)?;
    if n == 0 {
        return None;
    }
    let (k, n) = (k as f64, n as f64);
    Some(q * (k * (k + 1.0) / (6.0 * n)).sqrt())
}

/// The p-value of Friedman's chi-square over `k` methods: the upper tail of a chi-square with
/// `k - 1` degrees of freedom. Uses the survival function rather than `1 - cdf` so very small
/// p-values (the usual case with hundreds of rows) keep their size instead of rounding to 0.
pub(crate) fn friedman_p(chi_square: f64, k: usize) -> f64 {
    if k < 2 || !chi_square.is_finite() {
        return f64::NAN;
    }
    match ChiSquared::new((k - 1) as f64) {
        Ok(d) => d.sf(chi_square.max(0.0)),
        Err(_) => f64::NAN,
    }
}

/// The groups a CD diagram joins with a thick bar: maximal runs of methods, in rank order,
/// whose average ranks all lie less than `cd` apart. Each group is given as indices into
/// `ranks`, sorted by rank; a group inside a previous one is not repeated, single methods are
/// not groups. Non-finite ranks are left out.
pub(crate) fn cd_groups(ranks: &[f64], cd: f64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..ranks.len()).filter(|&i| ranks[i].is_finite()).collect();
    order.sort_by(|&a, &b| ranks[a].total_cmp(&ranks[b]).then(a.cmp(&b)));
    let mut groups = Vec::new();
    let mut last_end = 0usize;
    for i in 0..order.len() {
        let mut j = i;
        while j + 1 < order.len() && ranks[order[j + 1]] - ranks[order[i]] < cd {
            j += 1;
        }
        if j > i && (groups.is_empty() || j > last_end) {
            groups.push(order[i..=j].to_vec());
            last_end = j;
        }
    }
    groups
}

/// The methods' ranking on one metric over a set of rows.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RankSummary {
    pub methods: Vec<String>,
    /// Average rank per method (1 = lowest value), NaN when there are no rows.
    pub ranks: Vec<f64>,
    pub chi_square: f64,
    pub p_value: f64,
    pub rows: usize,
    pub cd: Option<f64>,
}

impl RankSummary {
    /// Ranks `rows` (one value per method, in `methods` order) with the crate's Friedman test.
    pub(crate) fn of(methods: &[&str], rows: &[Vec<f64>]) -> Self {
        let k = methods.len();
        let f = friedman(rows);
        let ok = f.rows > 0 && f.average_ranks.len() == k;
        Self {
            methods: methods.iter().map(|m| m.to_string()).collect(),
            ranks: if ok {
                f.average_ranks
            } else {
                vec![f64::NAN; k]
            },
            chi_square: if ok { f.chi_square } else { f64::NAN },
            p_value: if ok {
                friedman_p(f.chi_square, k)
            } else {
                f64::NAN
            },
            rows: if ok { f.rows } else { 0 },
            cd: nemenyi_cd(k, if ok { f.rows } else { 0 }),
        }
    }
}

/// The rank rows of one variant pooled over every report that has it, as the paper pools
/// environments in Fig. 1. For S these are the reports' own `score_rows` (one per detector and
/// run); for F and D one row per (environment, detector, run) from the per-run outcomes.
/// Columns follow [`METHODS`]; a block missing one of them is left out.
pub(crate) fn variant_rows(reports: &[EvalReport], variant: &str, metric: Metric) -> Vec<Vec<f64>> {
    let mut rows = Vec::new();
    for v in reports
        .iter()
        .flat_map(|r| &r.variants)
        .filter(|v| v.variant.name == variant)
    {
        if metric == Metric::Score {
            rows.extend(
                v.score_rows
                    .iter()
                    .filter(|r| r.len() == METHODS.len())
                    .cloned(),
            );
            continue;
        }
        for b in &v.blocks {
            let Some(per_method) = METHODS
                .iter()
                .map(|name| b.methods.iter().find(|m| m.method == *name))
                .collect::<Option<Vec<_>>>()
            else {
                continue;
            };
            let runs = per_method
                .iter()
                .map(|m| m.outcomes.len())
                .min()
                .unwrap_or(0);
            for r in 0..runs {
                rows.push(
                    per_method
                        .iter()
                        .map(|m| {
                            let o = &m.outcomes[r];
                            match metric {
                                Metric::FalseAlarms => o.false_alarms as f64,
                                _ => o.delay as f64,
                            }
                        })
                        .collect(),
                );
            }
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nemenyi_cd_follows_demsar() {
        let cd = nemenyi_cd(4, 480).unwrap();
        assert!((cd - 2.569 * (20.0f64 / 2880.0).sqrt()).abs() < 1e-12);
        assert!((nemenyi_cd(2, 10).unwrap() - 1.960 * (6.0f64 / 60.0).sqrt()).abs() < 1e-12);
        assert!((nemenyi_cd(10, 1).unwrap() - 3.164 * (110.0f64 / 6.0).sqrt()).abs() < 1e-12);
        assert_eq!(nemenyi_cd(1, 10), None);
        assert_eq!(nemenyi_cd(11, 10), None);
        assert_eq!(nemenyi_cd(4, 0), None);
    }

    #[test]
    fn the_friedman_p_value_of_known_cases() {
        // Two degrees of freedom: the tail is exp(-x / 2).
        assert!((friedman_p(8.0, 3) - (-4.0f64).exp()).abs() < 1e-12);
        // One degree of freedom, 3.841 is the 5% point.
        assert!((friedman_p(3.841458820694124, 2) - 0.05).abs() < 1e-9);
        // Three degrees of freedom, 7.815 is the 5% point.
        assert!((friedman_p(7.814727903251178, 4) - 0.05).abs() < 1e-9);
        // Far in the tail the p-value stays positive instead of rounding to 0.
        let tiny = friedman_p(400.0, 4);
        assert!(tiny > 0.0 && tiny < 1e-80, "{tiny}");
        assert!(friedman_p(f64::NAN, 4).is_nan());
        assert!(friedman_p(1.0, 1).is_nan());
        assert_eq!(friedman_p(0.0, 4), 1.0);
    }

    #[test]
    fn cd_groups_join_methods_closer_than_the_cd() {
        // Two separate pairs.
        assert_eq!(
            cd_groups(&[1.0, 1.2, 2.5, 2.6], 0.5),
            vec![vec![0, 1], vec![2, 3]]
        );
        // Overlapping groups: 1.0-1.4 and 1.4-1.8, but not 1.0-1.8.
        assert_eq!(
            cd_groups(&[1.8, 1.0, 1.4], 0.5),
            vec![vec![1, 2], vec![2, 0]]
        );
        // A group inside a previous one is not repeated.
        assert_eq!(cd_groups(&[1.0, 1.1, 1.2, 3.0], 0.5), vec![vec![0, 1, 2]]);
        // All apart: no groups; all together: one.
        assert!(cd_groups(&[1.0, 2.0, 3.0, 4.0], 0.5).is_empty());
        assert_eq!(
            cd_groups(&[2.0, 2.0, 3.0, 3.0], 5.0),
            vec![vec![0, 1, 2, 3]]
        );
        // A difference equal to the CD is significant: not joined.
        assert!(cd_groups(&[1.0, 2.0], 1.0).is_empty());
        assert_eq!(cd_groups(&[1.0, f64::NAN, 1.1], 0.5), vec![vec![0, 2]]);
    }

    #[test]
    fn a_rank_summary_of_a_textbook_case() {
        let rows = vec![vec![1.0, 2.0, 3.0]; 4];
        let s = RankSummary::of(&["a", "b", "c"], &rows);
        assert_eq!(s.ranks, vec![1.0, 2.0, 3.0]);
        assert!((s.chi_square - 8.0).abs() < 1e-12);
        assert!((s.p_value - (-4.0f64).exp()).abs() < 1e-12);
        assert_eq!(s.rows, 4);
        assert!((s.cd.unwrap() - 2.343 * (12.0f64 / 24.0).sqrt()).abs() < 1e-12);
        let empty = RankSummary::of(&["a", "b"], &[]);
        assert!(empty.ranks.iter().all(|r| r.is_nan()) && empty.cd.is_none());
    }

    #[test]
    fn metrics_round_trip_their_keys() {
        for m in Metric::ALL {
            assert_eq!(Metric::from_key(m.key()), Some(m));
        }
        assert_eq!(Metric::from_key("auc"), None);
    }
}
