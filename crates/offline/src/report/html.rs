//! `index.html`: the whole report on one page. Styles are inline and there is no script or
//! remote resource, so the page renders the same from a CI artefact, a mail attachment's
//! folder or an offline machine; figures are the SVG files beside it.

use super::Figure;
use super::fmt::{html, sig};
use super::tables::{MetricRanks, Table, ranks_table};
use crate::eval::EvalReport;

/// Everything the page shows, already computed.
pub(crate) struct Page<'a> {
    pub reports: &'a [EvalReport],
    pub labels: &'a [String],
    pub table3: &'a [Vec<Table>],
    pub table2: &'a Table,
    pub ranks: &'a [MetricRanks],
    pub cd_figures: &'a [Vec<Figure>],
    pub score_figures: &'a [Vec<Figure>],
    /// Delay at matched false-alarm rates, when a variant was calibrated to a budget.
    pub budgets: Option<&'a (Table, Vec<Figure>)>,
    /// Which dimension drifted, when the runs' alarms had attributions.
    pub attribution: Option<&'a Table>,
}

const STYLE: &str = r#"
:root { color-scheme: light; }
body { margin: 0; background: #fff; color: #1f2328;
  font-family: system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif;
  font-size: 16px; line-height: 1.5; }
main { max-width: 1240px; margin: 0 auto; padding: 24px 32px 64px; }
h1 { font-size: 1.9rem; margin: 0.2em 0 0.1em; }
h2 { font-size: 1.45rem; margin: 2.2em 0 0.6em; padding-bottom: 0.2em; border-bottom: 1px solid #d0d7de; }
h3 { font-size: 1.15rem; margin: 1.6em 0 0.4em; }
h4 { font-size: 1rem; margin: 1.2em 0 0.3em; }
p { max-width: 75em; }
.lead { color: #57606a; margin-top: 0; }
.note { color: #57606a; font-size: 0.88rem; margin: 0.2em 0 0.5em; }
nav ul { padding-left: 1.2em; margin: 0.4em 0; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; font-size: 0.88em;
  background: #f3f4f6; padding: 0.05em 0.3em; border-radius: 4px; }
dl.setup { display: grid; grid-template-columns: max-content 1fr; gap: 0.15em 1.2em; margin: 0.4em 0 0.8em; }
dl.setup dt { color: #57606a; }
dl.setup dd { margin: 0; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; margin: 0.4em 0 1.4em; font-size: 0.86rem;
  font-variant-numeric: tabular-nums; }
th, td { padding: 4px 9px; border-bottom: 1px solid #e5e7eb; text-align: right; vertical-align: top; white-space: nowrap; }
td.l { text-align: left; }
table.wrap td, table.wrap th { white-space: normal; }
thead th { background: #f6f8fa; border-bottom: 2px solid #d0d7de; text-align: center; font-weight: 600; }
thead th.group { border-left: 1px solid #d0d7de; }
tbody th { text-align: left; font-weight: 600; }
tbody tr:nth-child(even) { background: #fafbfc; }
.paper { color: #8c959f; font-size: 0.92em; }
figure { margin: 0.6em 0 1.4em; }
figure img { max-width: 100%; height: auto; border: 1px solid #eaeef2; border-radius: 4px; }
figcaption { color: #57606a; font-size: 0.85rem; }
.cd { display: grid; grid-template-columns: repeat(auto-fill, minmax(580px, 1fr)); gap: 4px 24px; }
.cd figure { margin: 0.3em 0 0.8em; }
footer { margin-top: 3em; color: #57606a; font-size: 0.85rem; }
"#;

fn figure(f: &Figure) -> String {
    format!(
        "<figure><img src=\"{file}\" alt=\"{}\"><figcaption><a href=\"{file}\">{file}</a></figcaption></figure>\n",
        html(&f.caption),
        file = html(&f.file),
    )
}

fn list(values: &[f64]) -> String {
    if values.is_empty() {
        return "–".into();
    }
    values
        .iter()
        .map(|v| sig(*v, 3))
        .collect::<Vec<_>>()
        .join(", ")
}

fn names(values: &[String]) -> String {
    if values.is_empty() {
        "none".into()
    } else {
        values.join(", ")
    }
}

/// What was run: per report its source, sizes, detectors, label cleaning, variants and the
/// models' fit quality (held-out MSE, inputs dropped as constant).
fn setup(out: &mut String, r: &EvalReport, label: &str) {
    out.push_str(&format!("<h3>{}</h3>\n<dl class=\"setup\">\n", html(label)));
    let mut item = |k: &str, v: String| {
        out.push_str(&format!("<dt>{}</dt><dd>{v}</dd>\n", html(k)));
    };
    item("source", html(&r.source));
    item(
        "runs",
        format!(
            "{} production runs per detector and method, drift at step {}",
            r.runs, r.drift_at
        ),
    );
    item(
        "detectors",
        r.detectors
            .iter()
            .map(|d| format!("<code>{}</code>", html(d)))
            .collect::<Vec<_>>()
            .join(", "),
    );
    item(
        "label transform",
        html(r.label_transform.as_deref().unwrap_or("none")),
    );
    for v in &r.variants {
        item(&format!("variant {}", v.variant.name), html(&v.description));
    }
    out.push_str("</dl>\n");
    let mut t = Table {
        header: [
            "Model seed",
            "training rows",
            "reference rows",
            "production runs",
            "GPAction held-out MSE",
            "GPState held-out MSE",
            "dropped inputs (GPAction; GPState)",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        text_columns: 1,
        ..Table::default()
    };
    for m in &r.models {
        use super::tables::Cell;
        t.rows.push(vec![
            Cell::plain(m.seed.to_string()),
            Cell::plain(m.training_rows.to_string()),
            Cell::plain(m.reference_rows.to_string()),
            Cell::plain(m.production_runs.to_string()),
            Cell::plain(list(&m.heldout_mse[0])),
            Cell::plain(list(&m.heldout_mse[1])),
            Cell::plain(format!(
                "{}; {}",
                names(&m.dropped_inputs[0]),
                names(&m.dropped_inputs[1])
            )),
        ]);
    }
    out.push_str("<p class=\"note\">Held-out MSE per output dimension on the last part of each training run.</p>\n");
    out.push_str(&format!(
        "<div class=\"scroll\">{}</div>\n",
        t.html(4).replacen("<table>", "<table class=\"wrap\">", 1)
    ));
}

pub(crate) fn index(p: &Page) -> String {
    let mut out = String::with_capacity(64 * 1024);
    out.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    out.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    out.push_str("<title>envdrift evaluation report</title>\n");
    out.push_str(&format!(
        "<style>{STYLE}</style>\n</head>\n<body>\n<main>\n"
    ));
    out.push_str("<h1>envdrift evaluation report</h1>\n");
    out.push_str(
        "<p class=\"lead\">The GPAction paper's experiment as envdrift ran it: Tables III and II, \
         the ranking of Fig. 1 and the score traces of Fig. 2, each beside the paper's published \
         values (shown in grey or in parentheses).</p>\n",
    );
    out.push_str(
        "<nav><ul>\
         <li><a href=\"#setup\">What was run</a></li>\
         <li><a href=\"#table3\">Table III: false alarms, delay, normalised score</a></li>\
         <li><a href=\"#table2\">Table II: AUC</a></li>\
         <li><a href=\"#ranks\">Ranks and critical differences (Fig. 1)</a></li>\
         <li><a href=\"#scores\">Score over the steps (Fig. 2)</a></li>\
         </ul></nav>\n",
    );
    if p.budgets.is_some() {
        out.push_str(
            "<p class=\"note\"><a href=\"#budgets\">Delay at matched false-alarm rates</a>: \
             the variants calibrated to a false-alarm budget, beside a periodic detector.</p>\n",
        );
    }
    if p.attribution.is_some() {
        out.push_str(
            "<p class=\"note\"><a href=\"#attribution\">Which dimension drifted</a>: the \
             attribution of each detected run's first alarm after the drift.</p>\n",
        );
    }

    out.push_str("<section id=\"setup\">\n<h2>What was run</h2>\n");
    if p.reports.is_empty() {
        out.push_str("<p>No evaluation results: only the paper's side is shown.</p>\n");
    }
    for (r, label) in p.reports.iter().zip(p.labels) {
        setup(&mut out, r, label);
    }
    out.push_str("</section>\n");

    out.push_str(
        "<section id=\"table3\">\n<h2>Table III: false alarms, delay and normalised score</h2>\n",
    );
    out.push_str(
        "<p class=\"note\">Per environment and variant: rows are detectors; for each method F (false \
         alarms), D (delay in steps) and S (normalised score), means over runs, lower is better. Our \
         value on top, the paper's below in grey. Bold: the lowest S of the row (ours and the \
         paper's separately), as the paper marks it.</p>\n",
    );
    for (label, ts) in p.labels.iter().zip(p.table3) {
        out.push_str(&format!("<h3>{}</h3>\n", html(label)));
        for t in ts {
            out.push_str(&format!("<div class=\"scroll\">{}</div>\n", t.html(4)));
        }
    }
    out.push_str("</section>\n");

    out.push_str("<section id=\"table2\">\n<h2>Table II: AUC, undrifted vs drifted steps</h2>\n");
    let mut t2 = p.table2.clone();
    t2.title.clear();
    out.push_str(&format!("<div class=\"scroll\">{}</div>\n", t2.html(3)));
    out.push_str("</section>\n");

    out.push_str("<section id=\"ranks\">\n<h2>Ranks and critical differences (Fig. 1)</h2>\n");
    out.push_str(
        "<p class=\"note\">Each variant's rows are pooled over every environment evaluated, as the paper \
         pools its four: for S one row per (environment, detector, run) of normalised scores, for F \
         and D one per (environment, detector, run) of the run's outcomes. Methods are ranked within \
         each row (1 = lowest, ties averaged). The Friedman test asks whether the ranks differ more \
         than chance (p from a chi-square with k − 1 degrees of freedom); in the diagrams, thick \
         bars join methods whose average ranks differ by less than the Nemenyi critical difference \
         at α = 0.05. The paper's columns are recomputed the same way from its published runs.</p>\n",
    );
    for (mr, figs) in p.ranks.iter().zip(p.cd_figures) {
        out.push_str(&format!(
            "<div class=\"scroll\">{}</div>\n",
            ranks_table(mr).html(3)
        ));
        out.push_str("<div class=\"cd\">\n");
        for f in figs {
            out.push_str(&figure(f));
        }
        out.push_str("</div>\n");
    }
    out.push_str("</section>\n");

    out.push_str("<section id=\"scores\">\n<h2>Normalised score over the steps (Fig. 2)</h2>\n");
    out.push_str(
        "<p class=\"note\">Mean ± sd over runs of each step's normalised score (the score the detectors \
         see), GPAction and GPState, with the drift marked. Steps where no run had a score are left \
         out. The y axis is symlog: linear within ±1, logarithmic beyond, because the scores are \
         heavy-tailed after the drift.</p>\n",
    );
    for (label, figs) in p.labels.iter().zip(p.score_figures) {
        out.push_str(&format!("<h3>{}</h3>\n", html(label)));
        for f in figs {
            out.push_str(&figure(f));
        }
    }
    out.push_str("</section>\n");

    if let Some((table, figs)) = p.budgets {
        out.push_str("<section id=\"budgets\">\n<h2>Delay at matched false-alarm rates</h2>\n");
        let mut t = table.clone();
        t.title.clear();
        out.push_str(&format!("<div class=\"scroll\">{}</div>\n", t.html(3)));
        for f in figs {
            out.push_str(&figure(f));
        }
        out.push_str("</section>\n");
    }

    if let Some(table) = p.attribution {
        out.push_str("<section id=\"attribution\">\n<h2>Which dimension drifted</h2>\n");
        let mut t = table.clone();
        t.title.clear();
        out.push_str(&format!("<div class=\"scroll\">{}</div>\n", t.html(3)));
        out.push_str("</section>\n");
    }

    out.push_str(
        "<footer>The same tables as CSV: <a href=\"table3.csv\">table3.csv</a>, \
         <a href=\"table2.csv\">table2.csv</a>, <a href=\"ranks.csv\">ranks.csv</a>; as Markdown: \
         <a href=\"table3.md\">table3.md</a>, <a href=\"table2.md\">table2.md</a>, \
         <a href=\"ranks.md\">ranks.md</a>.</footer>\n",
    );
    out.push_str("</main>\n</body>\n</html>\n");
    out
}
