//! The report's tables (the paper's Table III, Table II and the ranks of Fig. 1), built once
//! and written as long-format CSV (for programs), Markdown and HTML (for people).

use super::fmt::{csv_field, csv_num, fixed, html, md, p_value, show};
use super::published::{PAPER_TEXT_S_RANKS, Published, paper_auc, paper_env};
use super::stats::{Metric, RankSummary};
use crate::eval::{EvalReport, GP_METHODS, METHODS, VariantReport};

/// One cell for people: our value, optionally the paper's beside it, each possibly bold.
#[derive(Debug, Clone, Default)]
pub(crate) struct Cell {
    pub text: String,
    pub bold: bool,
    pub paper: Option<String>,
    pub paper_bold: bool,
}

impl Cell {
    pub(crate) fn plain(text: impl Into<String>) -> Self {
        Self {
            text: text.into(),
            ..Self::default()
        }
    }

    fn md(&self) -> String {
        let b = |s: &str, bold: bool| {
            if bold {
                format!("**{}**", md(s))
            } else {
                md(s)
            }
        };
        let mut out = b(&self.text, self.bold);
        if let Some(p) = &self.paper {
            out.push_str(&format!(" ({})", b(p, self.paper_bold)));
        }
        out
    }

    fn html(&self) -> String {
        let b = |s: &str, bold: bool| {
            if bold {
                format!("<b>{}</b>", html(s))
            } else {
                html(s)
            }
        };
        let mut out = b(&self.text, self.bold);
        if let Some(p) = &self.paper {
            out.push_str(&format!(
                "<br><span class=\"paper\">{}</span>",
                b(p, self.paper_bold)
            ));
        }
        out
    }
}

/// A table for people. `groups` is an optional first header row of (label, columns spanned),
/// drawn in HTML only (Markdown has no spans, so `header` should name each column fully).
#[derive(Debug, Clone, Default)]
pub(crate) struct Table {
    pub title: String,
    pub note: String,
    pub groups: Vec<(String, usize)>,
    pub header: Vec<String>,
    /// Short HTML headers used instead of `header` when `groups` is set (e.g. "F" under
    /// "GPAction").
    pub short_header: Vec<String>,
    pub rows: Vec<Vec<Cell>>,
    /// Leading columns holding text rather than numbers, aligned left (at least the first).
    pub text_columns: usize,
}

impl Table {
    fn is_text(&self, column: usize) -> bool {
        column < self.text_columns.max(1)
    }

    pub(crate) fn markdown(&self, level: usize) -> String {
        let mut out = String::new();
        if !self.title.is_empty() {
            out.push_str(&format!("{} {}\n\n", "#".repeat(level), self.title));
        }
        if !self.note.is_empty() {
            out.push_str(&format!("{}\n\n", self.note));
        }
        let head: Vec<String> = self.header.iter().map(|h| md(h)).collect();
        out.push_str(&format!("| {} |\n", head.join(" | ")));
        let align: Vec<&str> = (0..self.header.len())
            .map(|i| if self.is_text(i) { "---" } else { "---:" })
            .collect();
        out.push_str(&format!("|{}|\n", align.join("|")));
        for row in &self.rows {
            let cells: Vec<String> = row.iter().map(Cell::md).collect();
            out.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        out.push('\n');
        out
    }

    pub(crate) fn html(&self, level: usize) -> String {
        let mut out = String::new();
        if !self.title.is_empty() {
            out.push_str(&format!("<h{level}>{}</h{level}>\n", html(&self.title)));
        }
        if !self.note.is_empty() {
            out.push_str(&format!("<p class=\"note\">{}</p>\n", html(&self.note)));
        }
        out.push_str("<table>\n<thead>\n");
        let header = if self.groups.is_empty() {
            &self.header
        } else {
            out.push_str("<tr>");
            for (g, span) in &self.groups {
                if *span == 1 {
                    out.push_str(&format!("<th rowspan=\"2\">{}</th>", html(g)));
                } else {
                    out.push_str(&format!(
                        "<th colspan=\"{span}\" class=\"group\">{}</th>",
                        html(g)
                    ));
                }
            }
            out.push_str("</tr>\n");
            &self.short_header
        };
        out.push_str("<tr>");
        for h in header {
            out.push_str(&format!("<th>{}</th>", html(h)));
        }
        out.push_str("</tr>\n</thead>\n<tbody>\n");
        for row in &self.rows {
            out.push_str("<tr>");
            for (i, c) in row.iter().enumerate() {
                let tag = if i == 0 { "th" } else { "td" };
                let class = if self.is_text(i) && i > 0 {
                    " class=\"l\""
                } else {
                    ""
                };
                out.push_str(&format!("<{tag}{class}>{}</{tag}>", c.html()));
            }
            out.push_str("</tr>\n");
        }
        out.push_str("</tbody>\n</table>\n");
        out
    }
}

/// Writes CSV lines from rows of already formatted fields.
pub(crate) fn csv(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut out = header.join(",");
    out.push('\n');
    for r in rows {
        let fields: Vec<String> = r.iter().map(|f| csv_field(f)).collect();
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// Decimals per metric in the tables for people (CSV keeps 6).
fn decimals(metric: Metric) -> usize {
    match metric {
        Metric::FalseAlarms => 2,
        Metric::Delay => 1,
        Metric::Score => 3,
    }
}

fn metric_value(m: &crate::eval::MethodReport, metric: Metric) -> f64 {
    match metric {
        Metric::FalseAlarms => m.false_alarms_mean,
        Metric::Delay => m.delay_mean,
        Metric::Score => m.score_mean,
    }
}

/// The index of the smallest finite value, the first on ties (the paper bolds the smallest
/// mean in each row).
fn best(values: &[Option<f64>]) -> Option<usize> {
    values
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.filter(|v| v.is_finite()).map(|v| (i, v)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// Table III for one environment and variant: rows = detectors, per method F, D and S with
/// the paper's mean beside each; the lowest S of the row bold, ours and the paper's apart.
pub(crate) fn table3(report: &EvalReport, v: &VariantReport, published: &Published) -> Table {
    let mut header = vec!["Detector".to_string()];
    let mut short_header = vec![];
    let mut groups = vec![("Detector".to_string(), 1)];
    for m in METHODS {
        groups.push((m.to_string(), Metric::ALL.len()));
        for metric in Metric::ALL {
            header.push(format!("{m} {}", metric.letter()));
            short_header.push(metric.letter().to_string());
        }
    }
    let mut rows = Vec::new();
    for b in &v.blocks {
        let methods: Vec<Option<&crate::eval::MethodReport>> = METHODS
            .iter()
            .map(|name| b.methods.iter().find(|m| m.method == *name))
            .collect();
        let ours_s: Vec<Option<f64>> = methods.iter().map(|m| m.map(|m| m.score_mean)).collect();
        let paper_s: Vec<Option<f64>> = METHODS
            .iter()
            .map(|name| published.mean(Metric::Score, &report.env, &b.detector, name))
            .collect();
        let (best_ours, best_paper) = (best(&ours_s), best(&paper_s));
        let mut row = vec![Cell::plain(b.detector.clone())];
        for (mi, (name, m)) in METHODS.iter().zip(&methods).enumerate() {
            for metric in Metric::ALL {
                let d = decimals(metric);
                let paper = published.mean(metric, &report.env, &b.detector, name);
                let is_s = metric == Metric::Score;
                row.push(Cell {
                    text: m.map_or_else(|| "–".to_string(), |m| show(metric_value(m, metric), d)),
                    bold: is_s && best_ours == Some(mi),
                    paper: paper_env(&report.env)
                        .map(|_| paper.map_or_else(|| "–".into(), |p| show(p, d))),
                    paper_bold: is_s && best_paper == Some(mi),
                });
            }
        }
        rows.push(row);
    }
    let paper_note = if paper_env(&report.env).is_some() {
        "the paper's mean in parentheses (– where the paper has none); bold: the lowest S of the row, ours and the paper's separately"
    } else {
        "the paper has no results for this environment; bold: the lowest S of the row"
    };
    Table {
        title: format!("{}: variant {}", report.env, v.variant.name),
        note: format!(
            "{}. Means over {} runs per cell: F false alarms, D delay (steps; {} when missed), S normalised score; lower is better. Ours first, {paper_note}.",
            v.description,
            report.runs,
            crate::eval::MISSED_DELAY
        ),
        groups,
        header,
        short_header,
        rows,
        text_columns: 1,
    }
}

/// `table3.csv`: env, variant, detector, method, metric, ours, paper.
pub(crate) fn table3_csv(reports: &[EvalReport], published: &Published) -> String {
    let mut rows = Vec::new();
    for r in reports {
        for v in &r.variants {
            for b in &v.blocks {
                for m in &b.methods {
                    for metric in Metric::ALL {
                        rows.push(vec![
                            r.env.clone(),
                            v.variant.name.clone(),
                            b.detector.clone(),
                            m.method.clone(),
                            metric.key().to_string(),
                            csv_num(metric_value(m, metric), 6),
                            published
                                .mean(metric, &r.env, &b.detector, &m.method)
                                .map_or_else(String::new, |p| csv_num(p, 6)),
                        ]);
                    }
                }
            }
        }
    }
    csv(
        &[
            "env", "variant", "detector", "method", "metric", "ours", "paper",
        ],
        &rows,
    )
}

fn pm(mean: f64, sd: f64) -> String {
    match (fixed(mean, 3), fixed(sd, 3)) {
        (Some(m), Some(s)) => format!("{m} ± {s}"),
        (Some(m), None) => m,
        _ => "–".to_string(),
    }
}

/// Our AUC (mean, sd) of GP method `mi` in a variant.
fn auc_of(v: &VariantReport, mi: usize) -> (f64, f64) {
    METHODS
        .get(mi)
        .and_then(|name| v.auc.iter().find(|(m, _, _)| m == name))
        .map_or((f64::NAN, f64::NAN), |(_, m, s)| (*m, *s))
}

/// Table II: AUC of the normalised score, undrifted vs drifted steps, per environment and
/// variant, GPAction and GPState, ours beside the paper's.
pub(crate) fn table2(reports: &[EvalReport]) -> Table {
    let mut header = vec!["Environment".to_string(), "Variant".to_string()];
    header.extend(METHODS.iter().take(GP_METHODS).map(|m| format!("{m} AUC")));
    let mut rows = Vec::new();
    for r in reports {
        for v in &r.variants {
            let mut row = vec![
                Cell::plain(r.env.clone()),
                Cell::plain(v.variant.name.clone()),
            ];
            for mi in 0..GP_METHODS {
                let (m, s) = auc_of(v, mi);
                row.push(Cell {
                    text: pm(m, s),
                    paper: paper_auc(&r.env, mi).map(|(m, s)| pm(m, s)),
                    ..Cell::default()
                });
            }
            rows.push(row);
        }
    }
    Table {
        title: "Table II: AUC, undrifted vs drifted steps".into(),
        note: "Area under the ROC curve of each step's normalised score, the steps before the drift against those after, mean ± sd over runs (higher is better). Ours first, the paper's in parentheses.".into(),
        header,
        rows,
        text_columns: 2,
        ..Table::default()
    }
}

/// `table2.csv`: env, variant, method, ours_mean, ours_sd, paper_mean, paper_sd.
pub(crate) fn table2_csv(reports: &[EvalReport]) -> String {
    let mut rows = Vec::new();
    for r in reports {
        for v in &r.variants {
            for (mi, method) in METHODS.iter().enumerate().take(GP_METHODS) {
                let (m, s) = auc_of(v, mi);
                let paper = paper_auc(&r.env, mi);
                rows.push(vec![
                    r.env.clone(),
                    v.variant.name.clone(),
                    method.to_string(),
                    csv_num(m, 6),
                    csv_num(s, 6),
                    paper.map_or_else(String::new, |p| csv_num(p.0, 6)),
                    paper.map_or_else(String::new, |p| csv_num(p.1, 6)),
                ]);
            }
        }
    }
    csv(
        &[
            "env",
            "variant",
            "method",
            "ours_mean",
            "ours_sd",
            "paper_mean",
            "paper_sd",
        ],
        &rows,
    )
}

/// Where a ranking comes from.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum RankSource {
    /// One of our variants, pooled over the reports' environments.
    Ours(String),
    /// Recomputed from the published runs.
    PaperRuns,
    /// As the paper's text states it (S only, no test statistics).
    PaperText,
}

impl RankSource {
    pub(crate) fn heading(&self) -> String {
        match self {
            RankSource::Ours(v) => format!("ours, variant {v}"),
            RankSource::PaperRuns => "published (from its runs)".into(),
            RankSource::PaperText => "published (its text)".into(),
        }
    }
}

/// The rankings of one metric, one per source.
pub(crate) struct MetricRanks {
    pub metric: Metric,
    pub by_source: Vec<(RankSource, RankSummary)>,
}

/// The paper's text ranks on S as a summary without test statistics.
pub(crate) fn paper_text_ranks() -> RankSummary {
    RankSummary {
        methods: METHODS.iter().map(|m| m.to_string()).collect(),
        ranks: METHODS
            .iter()
            .map(|m| {
                PAPER_TEXT_S_RANKS
                    .iter()
                    .find(|(n, _)| n == m)
                    .map_or(f64::NAN, |r| r.1)
            })
            .collect(),
        chi_square: f64::NAN,
        p_value: f64::NAN,
        rows: 0,
        cd: None,
    }
}

/// The ranks table of one metric: methods down, sources across, then the test's figures.
pub(crate) fn ranks_table(mr: &MetricRanks) -> Table {
    let mut header = vec!["Method".to_string()];
    header.extend(mr.by_source.iter().map(|(s, _)| s.heading()));
    let mut rows = Vec::new();
    for (mi, m) in METHODS.iter().enumerate() {
        let mut row = vec![Cell::plain(*m)];
        for (_, s) in &mr.by_source {
            let ranks: Vec<Option<f64>> = s.ranks.iter().map(|r| Some(*r)).collect();
            row.push(Cell {
                text: show(s.ranks.get(mi).copied().unwrap_or(f64::NAN), 2),
                bold: best(&ranks) == Some(mi),
                ..Cell::default()
            });
        }
        rows.push(row);
    }
    let stat = |label: &str, f: &dyn Fn(&RankSummary) -> String| {
        let mut row = vec![Cell::plain(label)];
        row.extend(mr.by_source.iter().map(|(_, s)| Cell::plain(f(s))));
        row
    };
    rows.push(stat("rows N", &|s| {
        if s.rows == 0 {
            "–".into()
        } else {
            s.rows.to_string()
        }
    }));
    rows.push(stat("Friedman χ²", &|s| show(s.chi_square, 1)));
    rows.push(stat("p (χ², k − 1 dof)", &|s| p_value(s.p_value)));
    rows.push(stat("Nemenyi CD (α = 0.05)", &|s| {
        s.cd.map_or_else(|| "–".into(), |cd| show(cd, 3))
    }));
    Table {
        title: format!("Average ranks on {}", mr.metric.label()),
        note: "Rank 1 = lowest value in the row, ties averaged; bold: the best average rank of each column. Two methods differ significantly when their average ranks differ by at least the CD.".into(),
        header,
        rows,
        ..Table::default()
    }
}

/// `ranks.csv`: source, variant, metric, method, average_rank, friedman_chi_square,
/// friedman_p, rows, cd.
pub(crate) fn ranks_csv(all: &[MetricRanks]) -> String {
    let mut rows = Vec::new();
    for mr in all {
        for (source, s) in &mr.by_source {
            let (src, variant) = match source {
                RankSource::Ours(v) => ("ours", v.as_str()),
                RankSource::PaperRuns => ("paper-runs", ""),
                RankSource::PaperText => ("paper-text", ""),
            };
            for (m, r) in s.methods.iter().zip(&s.ranks) {
                rows.push(vec![
                    src.to_string(),
                    variant.to_string(),
                    mr.metric.key().to_string(),
                    m.clone(),
                    csv_num(*r, 6),
                    csv_num(s.chi_square, 6),
                    if s.p_value.is_finite() {
                        format!("{:.6e}", s.p_value)
                    } else {
                        String::new()
                    },
                    if s.rows == 0 {
                        String::new()
                    } else {
                        s.rows.to_string()
                    },
                    s.cd.map_or_else(String::new, |cd| csv_num(cd, 6)),
                ]);
            }
        }
    }
    csv(
        &[
            "source",
            "variant",
            "metric",
            "method",
            "average_rank",
            "friedman_chi_square",
            "friedman_p",
            "rows",
            "cd",
        ],
        &rows,
    )
}
