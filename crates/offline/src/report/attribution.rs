//! The report's "which dimension drifted" part: per environment, variant, detector and GP
//! method, how the first alarm after the drift attributed the score (`eval::attribution`):
//! how often each output carried it, the outputs' mean shares, the inputs most often named,
//! and, on a drift that changes one action only, how often the top output is the drifted one.

use super::fmt::{csv_num, show};
use super::tables::{Cell, Table, csv};
use crate::eval::{AttributionSummary, EvalReport};

/// Whether any report holds an attribution (the part is left out otherwise).
pub(crate) fn any(reports: &[EvalReport]) -> bool {
    reports
        .iter()
        .flat_map(|r| &r.variants)
        .flat_map(|v| &v.blocks)
        .flat_map(|b| &b.methods)
        .any(|m| m.attribution.as_ref().is_some_and(|a| a.runs > 0))
}

/// (env label, variant, detector, method, summary) of every GP method with detected runs.
fn rows<'a>(
    reports: &'a [EvalReport],
    labels: &'a [String],
) -> impl Iterator<Item = (&'a str, &'a str, &'a str, &'a str, &'a AttributionSummary)> {
    reports.iter().zip(labels).flat_map(|(r, label)| {
        r.variants.iter().flat_map(move |v| {
            v.blocks.iter().flat_map(move |b| {
                b.methods.iter().filter_map(move |m| {
                    let a = m.attribution.as_ref().filter(|a| a.runs > 0)?;
                    Some((
                        label.as_str(),
                        v.variant.name.as_str(),
                        b.detector.as_str(),
                        m.method.as_str(),
                        a,
                    ))
                })
            })
        })
    })
}

fn counts(v: &[(String, usize)]) -> String {
    v.iter()
        .map(|(n, c)| format!("{n} {c}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn shares(v: &[(String, f64)]) -> String {
    v.iter()
        .map(|(n, s)| format!("{n} {}", show(*s, 2)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The drifted output and how often it was on top: `action[1]: 28 of 30 (93%)`.
fn accuracy(a: &AttributionSummary, hits: Option<usize>, frac: Option<f64>) -> String {
    match (&a.drifted_output, hits, frac) {
        (Some(d), Some(hits), Some(frac)) => {
            format!("{d}: {hits} of {} ({:.0}%)", a.runs, 100.0 * frac)
        }
        _ => "-".into(),
    }
}

pub(crate) fn table(reports: &[EvalReport], labels: &[String]) -> Table {
    let mut t = Table {
        title: "Which dimension drifted".into(),
        note: "The attribution of each detected run's first alarm after the drift, as the daemon reports it (docs/operations.md, \"Which dimension drifted\"). top output: how many runs each output carried the score in (the largest share of the last 100 scored steps); shares: each output's share, averaged over the runs; top inputs: the inputs the prediction was most sensitive to at the alarm, most often first; drifted: on a drift that changes one action dimension only, how often GPAction's top output is that dimension; drifted (rise): how often the output whose error rose most against its own held-out level is.".into(),
        header: vec![
            "env".into(),
            "variant".into(),
            "detector".into(),
            "method".into(),
            "runs".into(),
            "top output".into(),
            "shares".into(),
            "top inputs".into(),
            "drifted".into(),
            "drifted (rise)".into(),
        ],
        text_columns: 4,
        ..Table::default()
    };
    for (label, variant, detector, method, a) in rows(reports, labels) {
        t.rows.push(vec![
            Cell::plain(label),
            Cell::plain(variant),
            Cell::plain(detector),
            Cell::plain(method),
            Cell::plain(a.runs.to_string()),
            Cell::plain(counts(&a.top_outputs)),
            Cell::plain(shares(&a.mean_shares)),
            Cell::plain(counts(&a.top_inputs)),
            Cell::plain(accuracy(a, a.top_is_drifted, a.accuracy())),
            Cell::plain(accuracy(a, a.rise_is_drifted, a.rise_accuracy())),
        ]);
    }
    t
}

/// Long format for programs: one line per (env, variant, detector, method, output).
pub(crate) fn table_csv(reports: &[EvalReport], labels: &[String]) -> String {
    let mut out = Vec::new();
    for (label, variant, detector, method, a) in rows(reports, labels) {
        for ((name, top), (_, share)) in a.top_outputs.iter().zip(&a.mean_shares) {
            out.push(vec![
                label.to_string(),
                variant.to_string(),
                detector.to_string(),
                method.to_string(),
                a.runs.to_string(),
                name.clone(),
                top.to_string(),
                csv_num(*share, 6),
                (a.drifted_output.as_deref() == Some(name.as_str())).to_string(),
            ]);
        }
    }
    csv(
        &[
            "env",
            "variant",
            "detector",
            "method",
            "runs",
            "output",
            "top_runs",
            "mean_share",
            "drifted",
        ],
        &out,
    )
}
