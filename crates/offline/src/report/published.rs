//! The paper's published results: the summary per cell (Table III), the raw runs (for the
//! published ranks and critical differences), and the values only the paper's text gives
//! (Table II's AUCs, Fig. 1's average ranks on S).

use std::collections::HashMap;

use super::ReportError;
use super::stats::Metric;

/// Table II of the paper: AUC of the normalised MSE, undrifted vs drifted steps, mean and sd
/// over runs, per environment (the paper's names), GPAction then GPState.
pub(crate) const PAPER_AUC: [(&str, [(f64, f64); 2]); 4] = [
    ("Pendulum", [(0.994, 0.003), (0.977, 0.005)]),
    ("MountainCar", [(0.999, 0.001), (0.737, 0.012)]),
    ("LunarLander", [(0.912, 0.013), (0.643, 0.028)]),
    ("Reacher", [(0.719, 0.048), (0.701, 0.026)]),
];

/// The average ranks on S the paper's text gives (Fig. 1c), per method.
pub(crate) const PAPER_TEXT_S_RANKS: [(&str, f64); 4] = [
    ("GPAction", 1.39),
    ("GPState", 2.27),
    ("AveStepRew100", 3.24),
    ("AveStepRew200", 3.09),
];

/// The environment's name in the published results, if the paper has it.
pub(crate) fn paper_env(env: &str) -> Option<&'static str> {
    match env {
        "pendulum" => Some("Pendulum"),
        "mountain-car" => Some("MountainCar"),
        "lunar-lander" => Some("LunarLander"),
        "reacher" => Some("Reacher"),
        _ => None,
    }
}

/// The detector's name in the published results, if the paper ran it.
pub(crate) fn paper_detector(detector: &str) -> Option<&'static str> {
    match detector {
        "prob-cusum" => Some("ProbCUSUM"),
        "page-hinkley" => Some("PageHinkley"),
        "adwin" => Some("ADWIN"),
        "kswin" => Some("KSWIN"),
        _ => None,
    }
}

/// The paper's AUC (mean, sd) for our environment name and GP method index.
pub(crate) fn paper_auc(env: &str, method: usize) -> Option<(f64, f64)> {
    let name = paper_env(env)?;
    PAPER_AUC
        .iter()
        .find(|(e, _)| *e == name)
        .and_then(|(_, v)| v.get(method).copied())
}

/// A parsed CSV: the header's column positions and the data lines (1-based line numbers).
struct Csv<'a> {
    what: &'static str,
    columns: HashMap<&'a str, usize>,
    lines: Vec<(usize, Vec<&'a str>)>,
}

impl<'a> Csv<'a> {
    /// Splits on commas; the published files hold no quoted fields.
    fn parse(what: &'static str, text: &'a str) -> Result<Self, ReportError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
            .filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or_else(|| ReportError::Published {
            file: what,
            line: 1,
            message: "empty file".into(),
        })?;
        let columns = header
            .split(',')
            .enumerate()
            .map(|(i, c)| (c.trim(), i))
            .collect();
        let lines = lines
            .map(|(n, l)| (n, l.split(',').map(str::trim).collect()))
            .collect();
        Ok(Self {
            what,
            columns,
            lines,
        })
    }

    /// The position of the first of `names` the header has.
    fn column(&self, names: &[&str]) -> Result<usize, ReportError> {
        names
            .iter()
            .find_map(|n| self.columns.get(n).copied())
            .ok_or_else(|| ReportError::Published {
                file: self.what,
                line: 1,
                message: format!("no column `{}` in the header", names.join("` or `")),
            })
    }

    fn field<'l>(
        &self,
        line: usize,
        fields: &'l [&'a str],
        col: usize,
    ) -> Result<&'l str, ReportError> {
        fields
            .get(col)
            .copied()
            .ok_or_else(|| ReportError::Published {
                file: self.what,
                line,
                message: format!("{} fields, expected at least {}", fields.len(), col + 1),
            })
    }

    fn number(&self, line: usize, fields: &[&'a str], col: usize) -> Result<f64, ReportError> {
        let s = self.field(line, fields, col)?;
        s.parse().map_err(|_| ReportError::Published {
            file: self.what,
            line,
            message: format!("`{s}` is not a number"),
        })
    }
}

/// The published results, keyed by the paper's names.
#[derive(Debug, Clone, Default)]
pub(crate) struct Published {
    /// Mean per (metric, env, detector, method).
    means: HashMap<(String, String, String, String), f64>,
    /// Per metric, the rows (env, detector, run) in file order, each with a value per method.
    runs: Vec<(Metric, Vec<RunRow>)>,
}

/// (env, detector, run) of a published run.
type RowKey = (String, String, String);

/// One (env, detector, run) of the published runs: a value per method.
#[derive(Debug, Clone)]
struct RunRow {
    values: HashMap<String, f64>,
}

impl Published {
    /// Parses `published-summary.csv` (metric, env, detector, method, mean, ...; the sd column
    /// may be called `sd` or `std` and is not used) and `published-runs.csv` (metric, env,
    /// detector, run, method, value). Columns are found by name, so their order may change.
    pub(crate) fn parse(summary: &str, runs: &str) -> Result<Self, ReportError> {
        let mut out = Self::default();
        let s = Csv::parse("published summary", summary)?;
        let [metric, env, detector, method, mean] = [
            s.column(&["metric"])?,
            s.column(&["env"])?,
            s.column(&["detector"])?,
            s.column(&["method"])?,
            s.column(&["mean"])?,
        ];
        for (n, f) in &s.lines {
            let key = (
                s.field(*n, f, metric)?.to_string(),
                s.field(*n, f, env)?.to_string(),
                s.field(*n, f, detector)?.to_string(),
                s.field(*n, f, method)?.to_string(),
            );
            out.means.insert(key, s.number(*n, f, mean)?);
        }
        let r = Csv::parse("published runs", runs)?;
        let [metric, env, detector, run, method, value] = [
            r.column(&["metric"])?,
            r.column(&["env"])?,
            r.column(&["detector"])?,
            r.column(&["run"])?,
            r.column(&["method"])?,
            r.column(&["value"])?,
        ];
        // Where each (metric, (env, detector, run)) row is: (metric's entry, row).
        let mut index: HashMap<(Metric, RowKey), (usize, usize)> = HashMap::new();
        for (n, f) in &r.lines {
            let Some(m) = Metric::from_key(r.field(*n, f, metric)?) else {
                // Metrics the report does not rank are ignored.
                continue;
            };
            let key = (
                r.field(*n, f, env)?.to_string(),
                r.field(*n, f, detector)?.to_string(),
                r.field(*n, f, run)?.to_string(),
            );
            let v = r.number(*n, f, value)?;
            let name = r.field(*n, f, method)?.to_string();
            let (mi, ri) = match index.get(&(m, key.clone())) {
                Some(&at) => at,
                None => {
                    let mi = match out.runs.iter().position(|(x, _)| *x == m) {
                        Some(mi) => mi,
                        None => {
                            out.runs.push((m, Vec::new()));
                            out.runs.len() - 1
                        }
                    };
                    let rows = &mut out.runs[mi].1;
                    rows.push(RunRow {
                        values: HashMap::new(),
                    });
                    let at = (mi, rows.len() - 1);
                    index.insert((m, key), at);
                    at
                }
            };
            out.runs[mi].1[ri].values.insert(name, v);
        }
        Ok(out)
    }

    /// The published mean of `metric` for our environment, detector and method names.
    pub(crate) fn mean(
        &self,
        metric: Metric,
        env: &str,
        detector: &str,
        method: &str,
    ) -> Option<f64> {
        let key = (
            metric.key().to_string(),
            paper_env(env)?.to_string(),
            paper_detector(detector)?.to_string(),
            method.to_string(),
        );
        self.means.get(&key).copied()
    }

    /// The published runs of `metric` as rank rows: one row per (env, detector, run) that has
    /// a value for every one of `methods`, in that order.
    pub(crate) fn rank_rows(&self, metric: Metric, methods: &[&str]) -> Vec<Vec<f64>> {
        self.runs
            .iter()
            .filter(|(m, _)| *m == metric)
            .flat_map(|(_, rows)| rows)
            .filter_map(|row| {
                methods
                    .iter()
                    .map(|m| row.values.get(*m).copied())
                    .collect::<Option<Vec<f64>>>()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SUMMARY: &str = "metric,env,detector,method,mean,std,median\n\
        false_alarms,Pendulum,ADWIN,GPAction,0.5,0.9,0.0\n\
        norm_score,Pendulum,ADWIN,GPAction,-0.25,0.1,0.0\n";
    const RUNS: &str = "metric,env,detector,run,method,value\n\
        delay,Pendulum,ADWIN,0,GPAction,10\n\
        delay,Pendulum,ADWIN,0,GPState,20\n\
        delay,Pendulum,ADWIN,1,GPAction,30\n\
        delay,Pendulum,ADWIN,1,GPState,5\n\
        delay,Pendulum,ADWIN,2,GPAction,7\n";

    #[test]
    fn the_published_files_parse_by_column_name() {
        let p = Published::parse(SUMMARY, RUNS).unwrap();
        assert_eq!(
            p.mean(Metric::FalseAlarms, "pendulum", "adwin", "GPAction"),
            Some(0.5)
        );
        assert_eq!(
            p.mean(Metric::Score, "pendulum", "adwin", "GPAction"),
            Some(-0.25)
        );
        assert_eq!(p.mean(Metric::Delay, "pendulum", "adwin", "GPAction"), None);
        assert_eq!(p.mean(Metric::Score, "cartpole", "adwin", "GPAction"), None);
        assert_eq!(p.mean(Metric::Score, "pendulum", "ddm", "GPAction"), None);
        // Run 2 lacks GPState: left out.
        assert_eq!(
            p.rank_rows(Metric::Delay, &["GPAction", "GPState"]),
            vec![vec![10.0, 20.0], vec![30.0, 5.0]]
        );
        assert!(p.rank_rows(Metric::Score, &["GPAction"]).is_empty());
    }

    #[test]
    fn bad_published_files_say_where() {
        let e = Published::parse("metric,env,detector,method\n", RUNS).unwrap_err();
        assert!(e.to_string().contains("mean"), "{e}");
        let bad = "metric,env,detector,method,mean\nnorm_score,Pendulum,ADWIN,GPAction,x\n";
        let e = Published::parse(bad, RUNS).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        let short = "metric,env,detector,method,mean\nnorm_score,Pendulum\n";
        assert!(Published::parse(short, RUNS).is_err());
        assert!(Published::parse("", RUNS).is_err());
    }

    #[test]
    fn the_real_published_runs_give_the_papers_ranks_on_s() {
        let p = Published::parse(
            include_str!("../../../../tests/data/published/published-summary.csv"),
            include_str!("../../../../tests/data/published/published-runs.csv"),
        )
        .unwrap();
        let methods: Vec<&str> = PAPER_TEXT_S_RANKS.iter().map(|m| m.0).collect();
        let rows = p.rank_rows(Metric::Score, &methods);
        assert_eq!(rows.len(), 480);
        let ranks = crate::eval::average_ranks(&rows);
        for ((_, paper), ours) in PAPER_TEXT_S_RANKS.iter().zip(ranks) {
            assert!((paper - ours).abs() < 0.005, "{paper} vs {ours}");
        }
        assert_eq!(
            p.mean(Metric::FalseAlarms, "pendulum", "prob-cusum", "GPAction"),
            Some(2.7666666666666666)
        );
    }
}
