//! The report's false-alarm budget part: for the variants whose detectors were calibrated to
//! a budget (`budget=` in the variant), each detector's delay and false alarms at each budget,
//! the realized rate on undrifted runs the calibration never saw, and the floor every detector
//! must beat: a periodic detector that alarms every `budget` steps regardless of the data, whose
//! expected delay from a drift at a random phase is `(budget - 1) / 2` steps (the protocol
//! counts a run with no alarm before its end as missed, [`MISSED_DELAY`]).

use plotters::prelude::*;

use super::fmt::{csv_num, show};
use super::tables::{Cell, Table, csv};
use crate::eval::{EvalReport, MISSED_DELAY, VariantReport};

/// The method the budget part is about: the paper's (GPAction).
const METHOD: &str = "GPAction";

/// The periodic floor's expected delay at a budget, within a run of `after_drift` steps after
/// the drift (a later alarm is a miss, counted as [`MISSED_DELAY`]).
pub(crate) fn periodic_delay(budget: f64, after_drift: f64) -> f64 {
    // The alarm falls uniformly at one of `budget` phases; a delay of k steps for k below
    // the run's remaining length, a miss otherwise.
    let b = budget.max(1.0);
    let within = after_drift.min(b);
    let hit = within * (within - 1.0) / 2.0 / b;
    let miss = (b - within) / b * MISSED_DELAY as f64;
    hit + miss
}

/// The budgeted variants of a report, in budget order.
fn budgeted(r: &EvalReport) -> Vec<(&VariantReport, f64)> {
    let mut v: Vec<(&VariantReport, f64)> = r
        .variants
        .iter()
        .filter_map(|v| v.variant.budget.map(|b| (v, b)))
        .collect();
    v.sort_by(|a, b| a.1.total_cmp(&b.1));
    v
}

/// Whether any report has a budgeted variant (the part is left out otherwise).
pub(crate) fn any(reports: &[EvalReport]) -> bool {
    reports.iter().any(|r| !budgeted(r).is_empty())
}

/// One row per (environment, variant, detector): budget, GPAction's false alarms per run and
/// delay, the periodic floor's delay, and the realized steps per false alarm on undrifted runs.
pub(crate) fn table(reports: &[EvalReport], labels: &[String], after_drift: &[f64]) -> Table {
    let mut t = Table {
        title: "Delay at matched false-alarm rates".into(),
        note: format!(
            "{METHOD}'s detectors calibrated to each budget (undrifted steps per false alarm). F: false alarms per run before the drift, D: mean delay, floor: a periodic detector's expected delay at the same rate, realized: undrifted steps per false alarm on long runs no fit or calibration saw (and its ratio to the budget)."
        ),
        header: vec![
            "env".into(),
            "variant".into(),
            "detector".into(),
            "budget".into(),
            "F".into(),
            "D".into(),
            "floor D".into(),
            "realized".into(),
        ],
        text_columns: 3,
        ..Table::default()
    };
    for ((r, label), &after) in reports.iter().zip(labels).zip(after_drift) {
        for (v, budget) in budgeted(r) {
            for b in &v.blocks {
                let Some(m) = b.methods.iter().find(|m| m.method == METHOD) else {
                    continue;
                };
                let realized = v
                    .realized
                    .iter()
                    .find(|x| x.detector == b.detector && x.method == METHOD)
                    .map_or("-".to_string(), |x| match x.steps_per_alarm() {
                        Some(per) => format!("{per:.0} ({:.2}x)", budget / per),
                        None if x.steps > 0 => format!("none in {}", x.steps),
                        None => "-".into(),
                    });
                t.rows.push(vec![
                    Cell::plain(label.clone()),
                    Cell::plain(v.variant.name.clone()),
                    Cell::plain(b.detector.clone()),
                    Cell::plain(format!("{budget}")),
                    Cell::plain(show(m.false_alarms_mean, 2)),
                    Cell::plain(show(m.delay_mean, 0)),
                    Cell::plain(show(periodic_delay(budget, after), 0)),
                    Cell::plain(realized),
                ]);
            }
        }
    }
    t
}

/// The same rows for programs.
pub(crate) fn table_csv(reports: &[EvalReport], labels: &[String], after_drift: &[f64]) -> String {
    let mut rows = Vec::new();
    for ((r, label), &after) in reports.iter().zip(labels).zip(after_drift) {
        for (v, budget) in budgeted(r) {
            for b in &v.blocks {
                for m in &b.methods {
                    let real = v
                        .realized
                        .iter()
                        .find(|x| x.detector == b.detector && x.method == m.method);
                    rows.push(vec![
                        label.clone(),
                        v.variant.name.clone(),
                        b.detector.clone(),
                        m.method.clone(),
                        csv_num(budget, 6),
                        csv_num(m.false_alarms_mean, 6),
                        csv_num(m.delay_mean, 6),
                        csv_num(periodic_delay(budget, after), 6),
                        real.map_or(String::new(), |x| x.alarms.to_string()),
                        real.map_or(String::new(), |x| x.steps.to_string()),
                    ]);
                }
            }
        }
    }
    csv(
        &[
            "env",
            "variant",
            "detector",
            "method",
            "budget",
            "false_alarms_mean",
            "delay_mean",
            "periodic_delay",
            "undrifted_alarms",
            "undrifted_steps",
        ],
        &rows,
    )
}

/// What a budgeted variant is apart from its budget: variants of one family differ only in
/// the budget, and only they share a line.
fn family(v: &VariantReport) -> String {
    let mut bare = v.variant.clone();
    bare.budget = None;
    bare.describe()
}

/// Delay against budget for one environment: one line per detector (GPAction), and the
/// periodic floor, on a logarithmic budget axis, for the family of budgeted variants with the
/// most budgets (variants that differ in more than the budget would not make a line). `None`
/// with fewer than two budgets in any family.
pub(crate) fn figure(
    title: &str,
    r: &EvalReport,
    after_drift: f64,
) -> Result<Option<String>, String> {
    let all = budgeted(r);
    let mut families: Vec<String> = all.iter().map(|(v, _)| family(v)).collect();
    families.dedup();
    let best = families.iter().max_by_key(|f| {
        let n = all.iter().filter(|(v, _)| family(v) == **f).count();
        (n, std::cmp::Reverse(families.iter().position(|g| g == *f)))
    });
    let variants: Vec<(&VariantReport, f64)> = match best {
        Some(f) => all.into_iter().filter(|(v, _)| family(v) == *f).collect(),
        None => Vec::new(),
    };
    let budgets: Vec<f64> = variants.iter().map(|(_, b)| *b).collect();
    if budgets.len() < 2 {
        return Ok(None);
    }
    let detectors: Vec<String> = variants[0]
        .0
        .blocks
        .iter()
        .map(|b| b.detector.clone())
        .collect();
    let mut lines: Vec<(String, Vec<(f64, f64)>)> = detectors
        .iter()
        .map(|d| {
            let pts = variants
                .iter()
                .filter_map(|(v, b)| {
                    let block = v.blocks.iter().find(|x| &x.detector == d)?;
                    let m = block.methods.iter().find(|m| m.method == METHOD)?;
                    Some((*b, m.delay_mean))
                })
                .collect();
            (d.clone(), pts)
        })
        .collect();
    lines.push((
        "periodic (floor)".into(),
        budgets
            .iter()
            .map(|&b| (b, periodic_delay(b, after_drift)))
            .collect(),
    ));
    let (lo, hi) = (budgets[0], budgets[budgets.len() - 1]);
    let ymax = lines
        .iter()
        .flat_map(|(_, p)| p.iter().map(|x| x.1))
        .fold(1.0f64, f64::max)
        * 1.1;
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (720, 420)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((lo * 0.8..hi * 1.25).log_scale(), 0.0..ymax)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("budget: undrifted steps per false alarm")
            .y_desc("mean delay (steps)")
            .x_label_formatter(&|x| format!("{x:.0e}"))
            .draw()
            .map_err(e)?;
        for (i, (name, pts)) in lines.iter().enumerate() {
            let style = if i + 1 == lines.len() {
                ShapeStyle::from(&BLACK).stroke_width(2)
            } else {
                ShapeStyle::from(&Palette99::pick(i)).stroke_width(2)
            };
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), style))
                .map_err(e)?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    Ok(Some(buf))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_periodic_floor_is_half_the_budget_within_the_run() {
        // Every phase lands within 3,000 steps: the mean of 0..999.
        assert_eq!(periodic_delay(1000.0, 3000.0), 499.5);
        // Budget 10,000 after a 3,000-step run: 30% of phases hit (mean 1499.5), the rest miss.
        let d = periodic_delay(10_000.0, 3000.0);
        let want = 0.3 * 1499.5 + 0.7 * MISSED_DELAY as f64;
        assert!((d - want).abs() < 1e-9, "{d} vs {want}");
    }
}
