//! The report's figures, drawn with plotters' SVG backend: critical-difference diagrams (the
//! paper's Fig. 1) and the normalised score over the steps (its Fig. 2).
//!
//! plotters is built without its `ttf` feature, so it measures text with a fixed per-character
//! estimate and writes every label as an SVG `<text>` element in a generic `sans-serif` family
//! that the viewer lays out: no font file is read, here or on CI. Layout therefore leaves room
//! for labels rather than measuring them.

use std::ops::Range;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, KeyPointWeight};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::stats::cd_groups;
use crate::eval::Trace;

const FONT: &str = "sans-serif";

/// One colour per method in [`crate::eval::METHODS`] order (matplotlib's first four), the
/// same in every figure.
const COLOURS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

fn text_style(size: u32, pos: Pos) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font())
        .pos(pos)
        .color(&BLACK)
}

fn bold_style(size: u32, pos: Pos) -> TextStyle<'static> {
    TextStyle::from((FONT, size, FontStyle::Bold).into_font())
        .pos(pos)
        .color(&BLACK)
}

/// A critical-difference diagram (Demšar 2006): an axis of ranks 1..k (best on the left), each
/// method hung from its average rank with its label, thick bars joining the groups of methods
/// whose ranks differ by less than the CD, and the CD drawn to scale at the top.
pub(crate) fn cd_diagram(
    title: &str,
    subtitle: &str,
    methods: &[String],
    ranks: &[f64],
    cd: Option<f64>,
) -> Result<String, String> {
    let k = methods.len().max(2);
    let mut items: Vec<usize> = (0..methods.len().min(ranks.len()))
        .filter(|&i| ranks[i].is_finite())
        .collect();
    items.sort_by(|&a, &b| ranks[a].total_cmp(&ranks[b]).then(a.cmp(&b)));
    let groups = cd.map_or_else(Vec::new, |cd| cd_groups(ranks, cd));
    let left = items.len().div_ceil(2);
    let label_rows = left.max(items.len() - left).max(1);

    const W: i32 = 620;
    let (x0, x1) = (175, W - 175);
    let cd_y = 64;
    let axis_y = 108;
    let group_y0 = axis_y + 16;
    let label_y0 = group_y0 + 8 * groups.len() as i32 + 18;
    let row_h = 24;
    let footer_y = label_y0 + row_h * (label_rows as i32 - 1) + 22;
    let h = footer_y + 22;
    let x_of = |r: f64| -> i32 {
        let t = (r.clamp(1.0, k as f64) - 1.0) / (k as f64 - 1.0);
        x0 + (t * f64::from(x1 - x0)).round() as i32
    };

    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (W as u32, h as u32)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
        root.fill(&WHITE).map_err(e)?;
        let black = ShapeStyle {
            color: BLACK.to_rgba(),
            filled: false,
            stroke_width: 1,
        };
        let top_left = Pos::new(HPos::Left, VPos::Top);
        root.draw(&Text::new(
            title.to_string(),
            (10, 8),
            bold_style(18, top_left),
        ))
        .map_err(e)?;
        root.draw(&Text::new(
            subtitle.to_string(),
            (10, 30),
            text_style(15, top_left),
        ))
        .map_err(e)?;

        // The CD, to scale, from rank 1.
        match cd {
            Some(cd) => {
                let (a, b) = (x_of(1.0), x_of(1.0 + cd));
                root.draw(&PathElement::new(
                    vec![(a, cd_y), (b, cd_y)],
                    black.stroke_width(2),
                ))
                .map_err(e)?;
                for x in [a, b] {
                    root.draw(&PathElement::new(vec![(x, cd_y - 5), (x, cd_y + 5)], black))
                        .map_err(e)?;
                }
                root.draw(&Text::new(
                    format!("CD = {}", super::fmt::show(cd, 3)),
                    ((a + b) / 2, cd_y - 7),
                    text_style(15, Pos::new(HPos::Center, VPos::Bottom)),
                ))
                .map_err(e)?;
            }
            None => {
                root.draw(&Text::new(
                    "CD: not available (needs 2 to 10 methods and at least one row)".to_string(),
                    (x0, cd_y),
                    text_style(14, Pos::new(HPos::Left, VPos::Center)),
                ))
                .map_err(e)?;
            }
        }

        // The axis: ranks 1..k, ticks on the integers and halves.
        root.draw(&PathElement::new(
            vec![(x0, axis_y), (x1, axis_y)],
            black.stroke_width(2),
        ))
        .map_err(e)?;
        for i in 0..=(2 * (k - 1)) {
            let r = 1.0 + i as f64 / 2.0;
            let x = x_of(r);
            let major = i % 2 == 0;
            let len = if major { 8 } else { 4 };
            root.draw(&PathElement::new(
                vec![(x, axis_y - len), (x, axis_y)],
                black,
            ))
            .map_err(e)?;
            if major {
                root.draw(&Text::new(
                    format!("{}", 1 + i / 2),
                    (x, axis_y - 11),
                    text_style(15, Pos::new(HPos::Center, VPos::Bottom)),
                ))
                .map_err(e)?;
            }
        }
        root.draw(&Text::new(
            "average rank (1 = best)".to_string(),
            (x1, axis_y - 30),
            text_style(13, Pos::new(HPos::Right, VPos::Bottom)),
        ))
        .map_err(e)?;

        // Methods: the better half labelled on the left, the worse on the right, each line
        // dropping from the method's rank so no two lines cross.
        let (best, worst) = items.split_at(left);
        let sides = [
            (best.to_vec(), x0 - 12, true),
            (
                worst.iter().rev().copied().collect::<Vec<_>>(),
                x1 + 12,
                false,
            ),
        ];
        for (side, end_x, on_left) in sides {
            for (j, &mi) in side.iter().enumerate() {
                let y = label_y0 + row_h * j as i32;
                let x = x_of(ranks[mi]);
                let style = ShapeStyle {
                    color: colour(mi).to_rgba(),
                    filled: false,
                    stroke_width: 2,
                };
                root.draw(&PathElement::new(
                    vec![(x, axis_y), (x, y), (end_x, y)],
                    style,
                ))
                .map_err(e)?;
                let (text_x, anchor) = if on_left {
                    (end_x - 4, HPos::Right)
                } else {
                    (end_x + 4, HPos::Left)
                };
                root.draw(&Text::new(
                    format!("{} ({})", methods[mi], super::fmt::show(ranks[mi], 2)),
                    (text_x, y),
                    text_style(16, Pos::new(anchor, VPos::Center)),
                ))
                .map_err(e)?;
            }
        }

        root.draw(&Text::new(
            "thick bars: no significant difference (Nemenyi, α = 0.05)".to_string(),
            (10, footer_y),
            text_style(13, top_left),
        ))
        .map_err(e)?;

        // Groups not significantly different: thick bars under the axis.
        for (g, members) in groups.iter().enumerate() {
            let lo = members
                .iter()
                .map(|&i| ranks[i])
                .fold(f64::INFINITY, f64::min);
            let hi = members
                .iter()
                .map(|&i| ranks[i])
                .fold(f64::NEG_INFINITY, f64::max);
            let y = group_y0 + 8 * g as i32;
            root.draw(&Rectangle::new(
                [(x_of(lo) - 6, y - 2), (x_of(hi) + 6, y + 2)],
                BLACK.filled(),
            ))
            .map_err(e)?;
        }
        root.present().map_err(e)?;
    }
    Ok(buf)
}

/// `sign(y) log10(1 + |y|)`: linear near 0, logarithmic beyond ±1, defined for every y.
fn symlog(y: f64) -> f64 {
    y.signum() * y.abs().ln_1p() / std::f64::consts::LN_10
}

fn symlog_inv(t: f64) -> f64 {
    t.signum() * (10f64.powf(t.abs()) - 1.0)
}

/// A y axis in symlog scale, so a heavy-tailed score's band stays readable: the few huge
/// post-drift values do not flatten everything else to a line at 0.
#[derive(Debug, Clone, Copy)]
struct SymLog {
    lo: f64,
    hi: f64,
}

impl Ranged for SymLog {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let (a, b) = (symlog(self.lo), symlog(self.hi));
        if b <= a {
            return limit.0;
        }
        let t = (symlog(*v) - a) / (b - a);
        (f64::from(limit.0) + t * f64::from(limit.1 - limit.0)).round() as i32
    }

    /// Labels at 0 and the powers of ten (plus ±0.5 on a narrow axis); light grid lines also
    /// at 2 and 5 times them.
    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        let light = matches!(hint.weight(), KeyPointWeight::Any);
        let mut pts = vec![0.0];
        for e in 0..=12 {
            let p = 10f64.powi(e);
            let mults: &[f64] = if light { &[1.0, 2.0, 5.0] } else { &[1.0] };
            for m in mults {
                pts.push(m * p);
                pts.push(-m * p);
            }
        }
        if self.lo.abs().max(self.hi.abs()) < 3.0 {
            pts.extend([0.5, -0.5]);
        }
        pts.retain(|p| *p >= self.lo && *p <= self.hi);
        pts.sort_by(f64::total_cmp);
        let max = hint.max_num_points().max(1);
        if pts.len() > max {
            // Keep every n-th point counted outwards from 0, so 0 stays labelled.
            let step = pts.len().div_ceil(max);
            let zero = pts.iter().position(|p| *p == 0.0).unwrap_or(0);
            pts = pts
                .iter()
                .enumerate()
                .filter(|(i, _)| i.abs_diff(zero) % step == 0)
                .map(|(_, p)| *p)
                .collect();
        }
        pts
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

fn sym_label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() < 1.0 {
        format!("{v}")
    } else if v.abs() < 1e4 {
        format!("{v:.0}")
    } else {
        format!("{v:e}")
    }
}

/// The runs of consecutive steps where a trace has a finite mean and sd.
fn segments(t: &Trace) -> Vec<Vec<(f64, f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for (i, (m, s)) in t.mean.iter().zip(&t.sd).enumerate() {
        if m.is_finite() && s.is_finite() {
            cur.push((i as f64, *m, *s));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The paper's Fig. 2 for one environment and variant: the mean ± sd band of each GP
/// method's normalised score per step over the runs, a dashed line at the drift, on a symlog
/// y axis (stated on the figure).
pub(crate) fn scores_figure(
    title: &str,
    traces: &[Trace],
    drift_at: u64,
) -> Result<String, String> {
    let steps = traces
        .iter()
        .map(|t| t.mean.len())
        .max()
        .unwrap_or(0)
        .max(1);
    let segs: Vec<Vec<Vec<(f64, f64, f64)>>> = traces.iter().map(segments).collect();
    // The band's top is mean + sd; its bottom is cut at the lowest mean of any trace: the sd
    // of a skewed, heavy-tailed score reaches far below any value the score takes, and drawing
    // that would spend half the axis on nothing.
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for &(_, m, s) in segs.iter().flatten().flatten() {
        lo = lo.min(m);
        hi = hi.max(m + s);
    }
    let floor = lo;
    // 4% headroom in the transformed scale.
    let (a, b) = (symlog(lo), symlog(hi));
    let pad = 0.04 * (b - a);
    let y = SymLog {
        lo: symlog_inv(a - pad),
        hi: symlog_inv(b + pad),
    };
    let x_max = steps as f64;

    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (1000, 460)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
        root.fill(&WHITE).map_err(e)?;
        let (top, plot) = root.split_vertically(52);
        let top_left = Pos::new(HPos::Left, VPos::Top);
        top.draw(&Text::new(
            title.to_string(),
            (12, 8),
            bold_style(18, top_left),
        ))
        .map_err(e)?;
        top.draw(&Text::new(
            "y axis symlog, sign(y)·log10(1 + |y|): linear within ±1, logarithmic beyond (the scores are heavy-tailed); band cut below at the lowest mean".to_string(),
            (12, 30),
            text_style(14, top_left),
        ))
        .map_err(e)?;
        let mut chart = ChartBuilder::on(&plot)
            .margin_left(10)
            .margin_right(24)
            .margin_bottom(8)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_max, y)
            .map_err(e)?;
        let x_fmt = |x: &f64| format!("{x:.0}");
        let y_fmt = |v: &f64| sym_label(*v);
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("normalised score (symlog)")
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 16))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()
            .map_err(e)?;
        for (mi, (t, segs)) in traces.iter().zip(&segs).enumerate() {
            let c = colour(mi);
            for seg in segs {
                let band: Vec<(f64, f64)> = seg
                    .iter()
                    .map(|&(x, m, s)| (x, m + s))
                    .chain(seg.iter().rev().map(|&(x, m, s)| (x, (m - s).max(floor))))
                    .collect();
                chart
                    .draw_series(std::iter::once(Polygon::new(band, c.mix(0.22).filled())))
                    .map_err(e)?;
            }
            for (si, seg) in segs.iter().enumerate() {
                let line = chart
                    .draw_series(LineSeries::new(
                        seg.iter().map(|&(x, m, _)| (x, m)),
                        c.stroke_width(1),
                    ))
                    .map_err(e)?;
                if si == 0 {
                    line.label(format!("{} (mean ± sd)", t.method))
                        .legend(move |(x, y)| {
                            Rectangle::new([(x, y - 5), (x + 18, y + 5)], c.mix(0.5).filled())
                        });
                }
            }
        }
        let d = drift_at as f64;
        chart
            .draw_series(DashedLineSeries::new(
                [(d, y.lo), (d, y.hi)],
                6,
                4,
                RGBColor(200, 0, 0).stroke_width(2),
            ))
            .map_err(e)?
            .label(format!("drift (step {drift_at})"))
            .legend(|(x, y)| {
                PathElement::new(
                    vec![(x, y), (x + 18, y)],
                    RGBColor(200, 0, 0).stroke_width(2),
                )
            });
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Text must render on machines without fonts (CI has none configured): plotters' `ttf`
    /// feature would load system fonts through font-kit to measure text and fail there. With
    /// it off, text is SVG `<text>` the viewer lays out. Guard against its coming back through
    /// any crate of the build.
    #[test]
    fn no_font_loading_is_built_in() {
        let lock = include_str!("../../../../Cargo.lock");
        for font_crate in ["font-kit", "ttf-parser", "ab_glyph"] {
            assert!(
                !lock.contains(&format!("name = \"{font_crate}\"")),
                "{font_crate} is in the build: plotters would need font files at run time"
            );
        }
        let svg = cd_diagram("t", "s", &["a".into(), "b".into()], &[1.0, 2.0], Some(0.5)).unwrap();
        assert!(svg.contains("<text") && svg.contains("font-family=\"sans-serif\""));
    }

    #[test]
    fn symlog_is_odd_monotone_and_inverts() {
        for y in [-1e6, -12.5, -1.0, -0.3, 0.0, 0.3, 1.0, 9.0, 1e6] {
            assert!(
                (symlog_inv(symlog(y)) - y).abs() <= 1e-9 * y.abs().max(1.0),
                "{y}"
            );
            assert_eq!(symlog(-y), -symlog(y));
        }
        assert!((symlog(9.0) - 1.0).abs() < 1e-12);
        assert!(symlog(2.0) > symlog(1.0));
    }

    #[test]
    fn symlog_ticks_are_zero_and_powers_of_ten() {
        let y = SymLog {
            lo: -20.0,
            hi: 500.0,
        };
        assert_eq!(
            y.key_points(BoldPoints(10)),
            vec![-10.0, -1.0, 0.0, 1.0, 10.0, 100.0]
        );
        let light = y.key_points(LightPoints::new(10, 100));
        assert!(light.contains(&200.0) && light.contains(&-5.0));
        let narrow = SymLog { lo: -1.2, hi: 2.0 };
        assert_eq!(
            narrow.key_points(BoldPoints(10)),
            vec![-1.0, -0.5, 0.0, 0.5, 1.0]
        );
        // Top and bottom of the axis map to the ends of the pixel range.
        assert_eq!(y.map(&-20.0, (400, 0)), 400);
        assert_eq!(y.map(&500.0, (400, 0)), 0);
        assert_eq!(sym_label(100.0), "100");
        assert_eq!(sym_label(-0.5), "-0.5");
        assert_eq!(sym_label(1e5), "1e5");
    }

    use plotters::coord::ranged1d::{BoldPoints, LightPoints};

    #[test]
    fn a_cd_diagram_is_svg_with_every_method_and_its_bars() {
        let methods: Vec<String> = ["GPAction", "GPState", "AveStepRew100", "AveStepRew200"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let svg = cd_diagram(
            "t & t",
            "sub",
            &methods,
            &[1.39, 2.27, 3.24, 3.09],
            Some(0.214),
        )
        .unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..80]);
        assert!(svg.trim_end().ends_with("</svg>"));
        for m in &methods {
            assert!(svg.contains(m.as_str()), "{m}");
        }
        assert!(svg.contains("CD = 0.214"));
        assert!(svg.contains("t &amp; t"));
        // One group (the two AveStepRew): one thick bar, drawn as a filled rect.
        assert_eq!(svg.matches("<rect").count(), 2, "background + 1 bar");
        let none = cd_diagram("t", "s", &methods, &[f64::NAN; 4], None).unwrap();
        assert!(none.contains("not available"));
    }

    #[test]
    fn a_score_figure_skips_missing_steps_and_marks_the_drift() {
        let t = |name: &str, scale: f64| Trace {
            method: name.into(),
            mean: (0..100)
                .map(|i| if i < 3 { f64::NAN } else { scale * i as f64 })
                .collect(),
            sd: vec![1.0; 100],
        };
        let svg = scores_figure("x", &[t("GPAction", 1.0), t("GPState", -0.1)], 50).unwrap();
        assert!(svg.starts_with("<svg"));
        assert!(svg.contains("GPAction (mean ± sd)") && svg.contains("GPState (mean ± sd)"));
        assert!(svg.contains("drift (step 50)") && svg.contains("symlog"));
        assert!(svg.contains("<polygon"));
        // No data at all still draws a figure.
        let empty = Trace {
            method: "GPAction".into(),
            mean: vec![f64::NAN; 10],
            sd: vec![f64::NAN; 10],
        };
        assert!(scores_figure("x", &[empty], 5).unwrap().starts_with("<svg"));
    }
}
