//! The evaluation report a person reads: the paper's tables and figures rebuilt from
//! [`EvalReport`]s, each beside the paper's published values, written to a folder as CSV (for
//! programs), Markdown, SVG and one self-contained `index.html`.
//!
//! What is written, and why in this form:
//!
//! - `table3.csv`, `table3.md`: the paper's Table III per environment and variant: false
//!   alarms F, delay D and normalised score S per detector and method, means over runs, with
//!   the published mean beside each; the lowest S of each row bold, as the paper marks it.
//! - `table2.csv`, `table2.md`: Table II, the AUC of GPAction's and GPState's score telling
//!   undrifted from drifted steps, ours beside the paper's.
//! - `ranks.csv`, `ranks.md`: Fig. 1's ranking per variant, pooled over every environment as
//!   the paper pools them: average ranks on F, D and S, the Friedman test and the Nemenyi
//!   critical difference, beside the same computed from the published runs (and the ranks on S
//!   the paper's text states), so a difference in the ranks is not a difference in the method.
//! - `cd-<variant>-<metric>.svg`, `cd-published-<metric>.svg`: the critical-difference
//!   diagrams.
//! - `scores-<env>-<variant>.svg`: Fig. 2, the normalised score over the steps, on a symlog
//!   axis (the score is heavy-tailed after the drift).
//! - `index.html`: everything on one page with no external resource and no script, so it
//!   opens from a CI artefact or an air-gapped machine.
//!
//! Numbers are formatted with fixed decimals throughout, so a report's files compare equal
//! across machines when the results do.

mod attribution;
mod budgets;
mod figures;
mod fmt;
mod html;
mod published;
mod stats;
mod tables;

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use crate::eval::{EvalReport, METHODS};
use published::Published;
use stats::{Metric, RankSummary};
use tables::{MetricRanks, RankSource};

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Creating the folder or writing one of its files failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// One of the published CSVs could not be read.
    #[error("{file}: line {line}: {message}")]
    Published {
        file: &'static str,
        line: usize,
        message: String,
    },
    /// plotters failed drawing a figure.
    #[error("drawing {file}: {message}")]
    Plot { file: String, message: String },
    /// The reports cannot be laid out (e.g. two outputs would share a file name).
    #[error("{0}")]
    Input(String),
}

/// The files of one report folder, counted, each name used once.
struct Output<'a> {
    dir: &'a Path,
    names: HashSet<String>,
}

impl Output<'_> {
    fn write(&mut self, name: &str, contents: &str) -> Result<(), ReportError> {
        if !self.names.insert(name.to_string()) {
            return Err(ReportError::Input(format!(
                "two parts of the report would both be written to {name} (a variant named `published`, or names equal once sanitised?)"
            )));
        }
        let path = self.dir.join(name);
        std::fs::write(&path, contents).map_err(|source| ReportError::Io { path, source })
    }
}

/// A figure as written: its file name, the part of the page it belongs to, and a caption.
pub(crate) struct Figure {
    pub file: String,
    pub caption: String,
}

/// One name per report for headings and file names: the environment, numbered from the
/// second report of the same environment on (`pendulum`, `pendulum-2`).
fn report_labels(reports: &[EvalReport]) -> Vec<String> {
    let mut labels = Vec::with_capacity(reports.len());
    for (i, r) in reports.iter().enumerate() {
        let n = reports[..i].iter().filter(|o| o.env == r.env).count();
        labels.push(if n == 0 {
            r.env.clone()
        } else {
            format!("{}-{}", r.env, n + 1)
        });
    }
    labels
}

/// The variants' names in the order they first appear over the reports.
fn variant_names(reports: &[EvalReport]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for v in reports.iter().flat_map(|r| &r.variants) {
        if !names.contains(&v.variant.name) {
            names.push(v.variant.name.clone());
        }
    }
    names
}

/// Writes the report of `reports` (one per environment) into `dir`, created if missing:
/// Tables III and II, the ranks with their CD diagrams, the score figures and `index.html`,
/// each beside the paper's values from `published_summary_csv` (`published-summary.csv`:
/// metric, env, detector, method, mean, ...) and `published_runs_csv` (`published-runs.csv`:
/// metric, env, detector, run, method, value). Returns the number of files written.
///
/// The published files are given as text, not paths, so callers can embed them
/// (`include_str!`) and the report never depends on where the binary runs. Environments and
/// detectors the paper did not run are reported without published values.
pub fn write_report(
    reports: &[EvalReport],
    published_summary_csv: &str,
    published_runs_csv: &str,
    dir: &Path,
) -> Result<usize, ReportError> {
    let published = Published::parse(published_summary_csv, published_runs_csv)?;
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out = Output {
        dir,
        names: HashSet::new(),
    };
    let labels = report_labels(reports);
    let variants = variant_names(reports);

    // Table III, one table per environment and variant.
    let table3: Vec<Vec<tables::Table>> = reports
        .iter()
        .zip(&labels)
        .map(|(r, label)| {
            r.variants
                .iter()
                .map(|v| {
                    let mut t = tables::table3(r, v, &published);
                    t.title = format!("{label}: variant {}", v.variant.name);
                    t
                })
                .collect()
        })
        .collect();
    out.write("table3.csv", &tables::table3_csv(reports, &published))?;
    let mut md = String::from(
        "# Table III: false alarms, delay and normalised score\n\n\
         Each cell: ours, then the paper's mean in parentheses.\n\n",
    );
    for (r, ts) in reports.iter().zip(&table3) {
        for t in ts {
            md.push_str(&t.markdown(2));
        }
        if ts.is_empty() {
            md.push_str(&format!("{}: no variants evaluated.\n\n", r.env));
        }
    }
    out.write("table3.md", &md)?;

    // Table II.
    let table2 = tables::table2(reports);
    out.write("table2.csv", &tables::table2_csv(reports))?;
    out.write("table2.md", &table2.markdown(1))?;

    // Ranks, per metric: each variant pooled over the environments, then the paper's.
    let ranks: Vec<MetricRanks> = Metric::ALL
        .into_iter()
        .map(|metric| {
            let mut by_source: Vec<(RankSource, RankSummary)> = variants
                .iter()
                .map(|v| {
                    let rows = stats::variant_rows(reports, v, metric);
                    (
                        RankSource::Ours(v.clone()),
                        RankSummary::of(&METHODS, &rows),
                    )
                })
                .collect();
            by_source.push((
                RankSource::PaperRuns,
                RankSummary::of(&METHODS, &published.rank_rows(metric, &METHODS)),
            ));
            if metric == Metric::Score {
                by_source.push((RankSource::PaperText, tables::paper_text_ranks()));
            }
            MetricRanks { metric, by_source }
        })
        .collect();
    out.write("ranks.csv", &tables::ranks_csv(&ranks))?;

    // CD diagrams: ours per variant, the paper's from its runs.
    let mut cd_figures: Vec<Vec<Figure>> = Vec::with_capacity(ranks.len());
    for mr in &ranks {
        let mut figs = Vec::new();
        for (source, s) in &mr.by_source {
            let name = match source {
                RankSource::Ours(v) => fmt::file_part(v),
                RankSource::PaperRuns => "published".to_string(),
                RankSource::PaperText => continue,
            };
            let file = format!("cd-{name}-{}.svg", mr.metric.key());
            let title = format!("{}: {}", source.heading(), mr.metric.label());
            let subtitle = format!(
                "N = {} rows, Friedman χ² = {}, p = {}",
                s.rows,
                fmt::show(s.chi_square, 1),
                fmt::p_value(s.p_value)
            );
            let svg = figures::cd_diagram(&title, &subtitle, &s.methods, &s.ranks, s.cd).map_err(
                |message| ReportError::Plot {
                    file: file.clone(),
                    message,
                },
            )?;
            out.write(&file, &svg)?;
            figs.push(Figure {
                file,
                caption: format!("{}: {}", source.heading(), mr.metric.label()),
            });
        }
        cd_figures.push(figs);
    }
    let mut md = String::from(
        "# Ranks (the paper's Fig. 1)\n\n\
         Each variant's rows pooled over every environment evaluated: for S one row per \
         (environment, detector, run) of normalised scores; for F and D one row per \
         (environment, detector, run) of the per-run outcomes. The paper's ranks are computed \
         the same way from its published runs.\n\n",
    );
    for (mr, figs) in ranks.iter().zip(&cd_figures) {
        md.push_str(&tables::ranks_table(mr).markdown(2));
        for f in figs {
            md.push_str(&format!("![{}]({})\n\n", fmt::md(&f.caption), f.file));
        }
    }
    out.write("ranks.md", &md)?;

    // Score figures, one per environment and variant.
    let mut score_figures: Vec<Vec<Figure>> = Vec::with_capacity(reports.len());
    for (r, label) in reports.iter().zip(&labels) {
        let mut figs = Vec::new();
        for v in &r.variants {
            let file = format!(
                "scores-{}-{}.svg",
                fmt::file_part(label),
                fmt::file_part(&v.variant.name)
            );
            let title = format!(
                "{label}, variant {}: normalised score per step, mean ± sd over {} runs",
                v.variant.name, r.runs
            );
            let svg = figures::scores_figure(&title, &v.traces, r.drift_at).map_err(|message| {
                ReportError::Plot {
                    file: file.clone(),
                    message,
                }
            })?;
            out.write(&file, &svg)?;
            figs.push(Figure {
                caption: format!(
                    "{label}, variant {}: GPAction and GPState, drift at step {}",
                    v.variant.name, r.drift_at
                ),
                file,
            });
        }
        score_figures.push(figs);
    }

    // The false-alarm budget part: delay at matched rates, beside the periodic floor.
    let mut budget_part = None;
    if budgets::any(reports) {
        let after_drift: Vec<f64> = reports
            .iter()
            .map(|r| {
                let len = r
                    .variants
                    .first()
                    .and_then(|v| v.traces.first())
                    .map_or(0, |t| t.mean.len());
                len.saturating_sub(r.drift_at as usize) as f64
            })
            .collect();
        let table = budgets::table(reports, &labels, &after_drift);
        out.write(
            "budgets.csv",
            &budgets::table_csv(reports, &labels, &after_drift),
        )?;
        out.write("budgets.md", &table.markdown(1))?;
        let mut figs = Vec::new();
        for ((r, label), &after) in reports.iter().zip(&labels).zip(&after_drift) {
            let file = format!("budgets-{}.svg", fmt::file_part(label));
            let title = format!("{label}: GPAction's delay against the false-alarm budget");
            let svg = budgets::figure(&title, r, after).map_err(|message| ReportError::Plot {
                file: file.clone(),
                message,
            })?;
            if let Some(svg) = svg {
                out.write(&file, &svg)?;
                figs.push(Figure {
                    caption: title,
                    file,
                });
            }
        }
        budget_part = Some((table, figs));
    }

    // Which dimension drifted: the attribution of each detected run's first alarm.
    let mut attribution_part = None;
    if attribution::any(reports) {
        let table = attribution::table(reports, &labels);
        out.write("attribution.csv", &attribution::table_csv(reports, &labels))?;
        out.write("attribution.md", &table.markdown(1))?;
        attribution_part = Some(table);
    }

    let page = html::index(&html::Page {
        reports,
        labels: &labels,
        table3: &table3,
        table2: &table2,
        ranks: &ranks,
        cd_figures: &cd_figures,
        score_figures: &score_figures,
        budgets: budget_part.as_ref(),
        attribution: attribution_part.as_ref(),
    });
    out.write("index.html", &page)?;
    Ok(out.names.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{
        BlockReport, GP_METHODS, MethodReport, ModelFit, RunOutcome, Trace, Variant, VariantReport,
    };

    const SUMMARY: &str = include_str!("../../../../tests/data/published/published-summary.csv");
    const RUNS: &str = include_str!("../../../../tests/data/published/published-runs.csv");

    /// A hand-made report: two detectors, three runs, deterministic values.
    fn report(env: &str, variants: &[&str]) -> EvalReport {
        let runs = 3;
        let detectors = ["prob-cusum", "kswin"];
        let variants = variants
            .iter()
            .map(|name| {
                let mut variant = Variant::paper();
                variant.name = name.to_string();
                let blocks: Vec<BlockReport> = detectors
                    .iter()
                    .enumerate()
                    .map(|(di, d)| BlockReport {
                        detector: d.to_string(),
                        methods: METHODS
                            .iter()
                            .enumerate()
                            .map(|(mi, m)| {
                                let outcomes: Vec<RunOutcome> = (0..runs)
                                    .map(|r| RunOutcome {
                                        false_alarms: (mi + r + di) as u64,
                                        delay: 100 * (mi as u64 + 1) + r as u64,
                                        detected: true,
                                    })
                                    .collect();
                                MethodReport {
                                    method: m.to_string(),
                                    false_alarms_mean: (mi + di) as f64 + 1.0,
                                    delay_mean: 100.0 * (mi as f64 + 1.0) + 1.0,
                                    score_mean: mi as f64 * 0.5 - 0.75,
                                    detected_runs: runs,
                                    outcomes,
                                    attribution: None,
                                }
                            })
                            .collect(),
                    })
                    .collect();
                let score_rows: Vec<Vec<f64>> = (0..runs * detectors.len())
                    .map(|r| {
                        (0..METHODS.len())
                            .map(|mi| (mi * 2 + r % 2) as f64)
                            .collect()
                    })
                    .collect();
                VariantReport {
                    description: variant.describe(),
                    variant,
                    blocks,
                    average_ranks: vec![],
                    friedman_chi_square: 0.0,
                    rank_rows: score_rows.len(),
                    score_rows,
                    auc: vec![
                        ("GPAction".into(), 0.9, 0.01),
                        ("GPState".into(), 0.7, 0.02),
                    ],
                    traces: (0..GP_METHODS)
                        .map(|mi| Trace {
                            method: METHODS[mi].into(),
                            mean: (0..60)
                                .map(|i| {
                                    if i < 2 {
                                        f64::NAN
                                    } else {
                                        (i * (mi + 1)) as f64
                                    }
                                })
                                .collect(),
                            sd: vec![2.0; 60],
                        })
                        .collect(),
                    realized: Vec::new(),
                }
            })
            .collect();
        EvalReport {
            env: env.into(),
            source: format!("hand-made {env}"),
            drift_at: 30,
            runs,
            detectors: detectors.iter().map(|d| d.to_string()).collect(),
            label_transform: None,
            calibration_notes: Vec::new(),
            models: vec![ModelFit {
                seed: 1,
                training_rows: 150,
                reference_rows: 300,
                production_runs: runs,
                heldout_mse: [vec![0.0123], vec![1e-5, 2e-5, 3e-5]],
                dropped_inputs: [vec![], vec!["x".into()]],
            }],
            variants,
        }
    }

    #[test]
    fn a_report_is_written_and_rewritten_identically() {
        let reports = vec![
            report("pendulum", &["paper", "envdrift"]),
            report("reacher", &["paper"]),
        ];
        let a = tempfile::tempdir().unwrap();
        let n = write_report(&reports, SUMMARY, RUNS, a.path()).unwrap();
        // 6 tables, 2 variants x 3 metrics + 3 published CD diagrams, 3 score figures, index.
        assert_eq!(n, 6 + 9 + 3 + 1);
        let b = tempfile::tempdir().unwrap();
        assert_eq!(write_report(&reports, SUMMARY, RUNS, b.path()).unwrap(), n);
        let mut names: Vec<_> = std::fs::read_dir(a.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names.len(), n);
        for name in &names {
            let x = std::fs::read(a.path().join(name)).unwrap();
            let y = std::fs::read(b.path().join(name)).unwrap();
            assert!(x == y, "{name} differs between two writes");
        }
        let t3 = std::fs::read_to_string(a.path().join("table3.csv")).unwrap();
        assert!(t3.starts_with("env,variant,detector,method,metric,ours,paper\n"));
        // Pendulum, Prob CUSUM, GPAction: the published mean is 2.7666...
        assert!(
            t3.contains("pendulum,paper,prob-cusum,GPAction,false_alarms,1.000000,2.766667\n"),
            "{t3}"
        );
        let md = std::fs::read_to_string(a.path().join("table3.md")).unwrap();
        // The lowest S (GPAction, -0.75) is bold.
        assert!(md.contains("**-0.750**"), "{md}");
        let t2 = std::fs::read_to_string(a.path().join("table2.csv")).unwrap();
        assert!(t2.contains("reacher,paper,GPAction,0.900000,0.010000,0.719000,0.048000\n"));
        let ranks = std::fs::read_to_string(a.path().join("ranks.csv")).unwrap();
        // Score rows rank the methods 1..4 always: GPAction 1.0, 3 reports' variants pooled.
        assert!(
            ranks.contains("ours,paper,norm_score,GPAction,1.000000,"),
            "{ranks}"
        );
        assert!(ranks.contains("paper-text,,norm_score,GPAction,1.390000"));
        assert!(
            ranks.contains("paper-runs,,norm_score,GPAction,1.391667"),
            "{ranks}"
        );
        let html = std::fs::read_to_string(a.path().join("index.html")).unwrap();
        for name in names.iter().filter(|n| n.ends_with(".svg")) {
            assert!(html.contains(&format!("src=\"{name}\"")), "{name}");
        }
    }

    #[test]
    fn budgeted_variants_get_the_matched_rates_part() {
        let mut r = report("pendulum", &["paper", "b1", "b2"]);
        for (v, budget) in r.variants.iter_mut().skip(1).zip([1_000.0, 10_000.0]) {
            v.variant.budget = Some(budget);
            v.realized = vec![crate::eval::RealizedRate {
                detector: "kswin".into(),
                method: "GPAction".into(),
                alarms: 4,
                steps: 4 * budget as u64,
            }];
        }
        let dir = tempfile::tempdir().unwrap();
        let plain = write_report(
            &[report("pendulum", &["paper", "b1", "b2"])],
            SUMMARY,
            RUNS,
            dir.path(),
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let n = write_report(std::slice::from_ref(&r), SUMMARY, RUNS, dir.path()).unwrap();
        // budgets.csv, budgets.md and the figure.
        assert_eq!(n, plain + 3);
        let md = std::fs::read_to_string(dir.path().join("budgets.md")).unwrap();
        assert!(md.contains("| pendulum | b1 | kswin | 1000 |"), "{md}");
        assert!(md.contains("1000 (1.00x)"), "{md}");
        // The floor at 1000 after a 30-step run: 3% of phases alarm within it, the rest miss.
        assert!(md.contains("| 3880 |"), "the floor at 1000: {md}");
        let svg = std::fs::read_to_string(dir.path().join("budgets-pendulum.svg")).unwrap();
        assert!(svg.contains("periodic (floor)"));
        let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
        assert!(html.contains("id=\"budgets\""));
    }

    #[test]
    fn attributions_get_their_part() {
        let mut r = report("reacher", &["paper"]);
        let summary = |tops: [usize; 2], drifted: Option<usize>| crate::eval::AttributionSummary {
            runs: tops[0] + tops[1],
            top_outputs: vec![("action[0]".into(), tops[0]), ("action[1]".into(), tops[1])],
            mean_shares: vec![("action[0]".into(), 0.25), ("action[1]".into(), 0.75)],
            top_inputs: vec![("obs[4]".into(), 2), ("delta_obs[6]".into(), 1)],
            drifted_output: drifted.map(|k| format!("action[{k}]")),
            top_is_drifted: drifted.map(|k| tops[k]),
            top_rises: vec![
                ("action[0]".into(), 0),
                ("action[1]".into(), tops[0] + tops[1]),
            ],
            rise_is_drifted: drifted.map(|k| if k == 1 { tops[0] + tops[1] } else { 0 }),
        };
        r.variants[0].blocks[0].methods[0].attribution = Some(summary([1, 2], Some(1)));
        r.variants[0].blocks[0].methods[1].attribution = Some(summary([3, 0], None));
        let dir = tempfile::tempdir().unwrap();
        let plain =
            write_report(&[report("reacher", &["paper"])], SUMMARY, RUNS, dir.path()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let n = write_report(std::slice::from_ref(&r), SUMMARY, RUNS, dir.path()).unwrap();
        // attribution.csv and attribution.md.
        assert_eq!(n, plain + 2);
        let md = std::fs::read_to_string(dir.path().join("attribution.md")).unwrap();
        assert!(
            md.contains("| reacher | paper | prob-cusum | GPAction | 3 | action[0] 1, action[1] 2 | action[0] 0.25, action[1] 0.75 | obs[4] 2, delta_obs[6] 1 | action[1]: 2 of 3 (67%) | action[1]: 3 of 3 (100%) |"),
            "{md}"
        );
        assert!(
            md.contains("| GPState | 3 |") && md.contains("| - |"),
            "{md}"
        );
        let csv = std::fs::read_to_string(dir.path().join("attribution.csv")).unwrap();
        assert!(
            csv.contains("reacher,paper,prob-cusum,GPAction,3,action[1],2,0.750000,true"),
            "{csv}"
        );
        let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
        assert!(html.contains("id=\"attribution\""));
    }

    #[test]
    fn the_ranks_pool_a_variant_over_environments() {
        let reports = vec![
            report("pendulum", &["paper"]),
            report("reacher", &["paper", "x"]),
        ];
        // S: 6 rows per report.
        assert_eq!(
            stats::variant_rows(&reports, "paper", Metric::Score).len(),
            12
        );
        assert_eq!(stats::variant_rows(&reports, "x", Metric::Score).len(), 6);
        // F and D: detectors x runs per report.
        let f = stats::variant_rows(&reports, "paper", Metric::FalseAlarms);
        assert_eq!(f.len(), 12);
        assert_eq!(f[0], vec![0.0, 1.0, 2.0, 3.0]);
        let d = stats::variant_rows(&reports, "paper", Metric::Delay);
        assert_eq!(d[1], vec![101.0, 201.0, 301.0, 401.0]);
        assert!(stats::variant_rows(&reports, "none", Metric::Delay).is_empty());
    }

    #[test]
    fn clashing_names_and_bad_inputs_are_errors_not_panics() {
        let reports = vec![report("pendulum", &["published"])];
        let dir = tempfile::tempdir().unwrap();
        let e = write_report(&reports, SUMMARY, RUNS, dir.path()).unwrap_err();
        assert!(matches!(e, ReportError::Input(_)), "{e}");
        let e = write_report(&[], "nope\n", RUNS, dir.path()).unwrap_err();
        assert!(e.to_string().contains("published summary"), "{e}");
        // A folder that cannot be created names itself.
        let file = dir.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        let e = write_report(&[], SUMMARY, RUNS, &file.join("sub")).unwrap_err();
        assert!(e.to_string().contains("a-file"), "{e}");
        // No reports at all: the paper's side alone.
        let empty = dir.path().join("empty");
        assert_eq!(write_report(&[], SUMMARY, RUNS, &empty).unwrap(), 6 + 3 + 1);
    }

    #[test]
    fn two_reports_of_one_environment_get_their_own_figures() {
        let reports = vec![
            report("pendulum", &["paper"]),
            report("pendulum", &["paper"]),
        ];
        assert_eq!(report_labels(&reports), vec!["pendulum", "pendulum-2"]);
        let dir = tempfile::tempdir().unwrap();
        write_report(&reports, SUMMARY, RUNS, dir.path()).unwrap();
        assert!(dir.path().join("scores-pendulum-2-paper.svg").exists());
    }
}
