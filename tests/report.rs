//! The report end to end: a small real evaluation (two simulated environments, every
//! detector, two variants) written with `envdrift::report::write_report`, then its files read
//! back as a person or a program would.
//!
//! Set `ENVDRIFT_REPORT_KEEP=<dir>` to also write the report there for a look.

use std::path::Path;

use envdrift::detect::DetectorSpec;
use envdrift::eval::{
    EvalReport, LabelChoice, METHODS, ProtocolConfig, SimSource, Variant, run_protocol,
};
use envdrift::report::{ReportError, write_report};
use envdrift::sim::{EnvKind, EnvParams};
use envdrift::train::{FitOptions, LbfgsOptions};

const SUMMARY: &str = include_str!("data/published/published-summary.csv");
const RUNS: &str = include_str!("data/published/published-runs.csv");
const DETECTORS: [&str; 4] = ["prob-cusum", "page-hinkley", "adwin", "kswin"];

fn evaluate(kind: EnvKind, seed: u64) -> EvalReport {
    let source = SimSource {
        train_env: EnvParams::defaults(kind),
        drifted_env: EnvParams::paper_drift(kind),
        models: 2,
        runs_per_model: 2,
        train_steps: 150,
        // Prob CUSUM seeds with 200 reference values; AveStepRew-200 has (reference - 199).
        reference_steps: 600,
        production_steps: 500,
        drift_at: 250,
        seed,
    };
    let cfg = ProtocolConfig {
        fit: FitOptions {
            inducing: 5,
            threads: 1,
            lbfgs: LbfgsOptions {
                max_iters: 15,
                ..Default::default()
            },
            ..FitOptions::default()
        },
        detectors: DETECTORS
            .iter()
            .map(|d| DetectorSpec::default_for(d).unwrap())
            .collect(),
        variants: vec![Variant::paper(), Variant::envdrift()],
        label: LabelChoice::Auto,
        jobs: 1,
    };
    run_protocol(&source, &cfg, &()).unwrap()
}

fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn a_small_evaluation_gives_a_complete_report() {
    let reports = vec![
        evaluate(EnvKind::Pendulum, 3),
        evaluate(EnvKind::MountainCar, 5),
    ];
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("report");
    let written = write_report(&reports, SUMMARY, RUNS, &dir).unwrap();

    let mut expected: Vec<String> = [
        "table3.csv",
        "table3.md",
        "table2.csv",
        "table2.md",
        "ranks.csv",
        "ranks.md",
        // Which dimension drifted: the detected runs' first alarms carry attributions.
        "attribution.csv",
        "attribution.md",
        "index.html",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut svgs = Vec::new();
    for metric in ["false_alarms", "delay", "norm_score"] {
        for v in ["paper", "envdrift", "published"] {
            svgs.push(format!("cd-{v}-{metric}.svg"));
        }
    }
    for env in ["pendulum", "mountain-car"] {
        for v in ["paper", "envdrift"] {
            svgs.push(format!("scores-{env}-{v}.svg"));
        }
    }
    expected.extend(svgs.iter().cloned());
    assert_eq!(written, expected.len());
    for name in &expected {
        assert!(dir.join(name).is_file(), "{name} missing");
    }

    // Table III: one row per detector and variant and environment, ours then the paper's.
    let t3 = read(&dir, "table3.md");
    for env in ["pendulum", "mountain-car"] {
        for v in ["paper", "envdrift"] {
            assert!(t3.contains(&format!("## {env}: variant {v}")), "{env} {v}");
        }
    }
    for d in DETECTORS {
        let rows: Vec<&str> = t3
            .lines()
            .filter(|l| l.starts_with(&format!("| {d} |")))
            .collect();
        assert_eq!(rows.len(), 4, "{d}: a row per environment and variant");
        for row in rows {
            // 12 cells (4 methods x F, D, S), each "ours (paper)".
            assert_eq!(row.matches(" (").count(), 12, "{row}");
        }
    }
    // Pendulum, Prob CUSUM: the paper's GPAction F mean (2.77) beside ours.
    let pendulum_row = t3
        .lines()
        .find(|l| l.starts_with("| prob-cusum |"))
        .unwrap();
    assert!(pendulum_row.contains("(2.77)"), "{pendulum_row}");
    assert!(t3.contains("**"), "the best S of each row is bold");

    let t3csv = read(&dir, "table3.csv");
    let lines: Vec<&str> = t3csv.lines().collect();
    assert_eq!(lines[0], "env,variant,detector,method,metric,ours,paper");
    // 2 envs x 2 variants x 4 detectors x 4 methods x 3 metrics.
    assert_eq!(lines.len() - 1, 2 * 2 * 4 * 4 * 3);
    assert!(lines.iter().skip(1).all(|l| l.split(',').count() == 7));
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("mountain-car,paper,adwin,GPState,delay,"))
    );

    // Table II: AUCs beside the paper's.
    let t2 = read(&dir, "table2.md");
    assert!(
        t2.contains("(0.994 ± 0.003)") && t2.contains("(0.737 ± 0.012)"),
        "{t2}"
    );
    assert_eq!(read(&dir, "table2.csv").lines().count(), 1 + 2 * 2 * 2);

    // Ranks: per variant and metric, pooled over both environments; and the paper's.
    let ranks = read(&dir, "ranks.csv");
    for v in ["paper", "envdrift"] {
        for metric in ["false_alarms", "delay", "norm_score"] {
            for m in METHODS {
                assert!(
                    ranks.contains(&format!("ours,{v},{metric},{m},")),
                    "{v} {metric} {m}"
                );
            }
        }
    }
    // S rows: 2 envs x 4 detectors x 4 runs; k = 4 methods, so CD = 2.569 sqrt(20 / (6 * 32)).
    let cd = format!("{:.6}", 2.569 * (20.0f64 / (6.0 * 32.0)).sqrt());
    assert!(
        ranks
            .lines()
            .any(|l| l.starts_with("ours,paper,norm_score,GPAction,")
                && l.ends_with(&format!(",32,{cd}"))),
        "{ranks}"
    );
    assert!(ranks.contains("paper-runs,,norm_score,GPAction,1.391667"));
    assert!(read(&dir, "ranks.md").contains("Nemenyi CD"));

    // Figures: SVG with the method names; the score figures say their axis.
    for name in &svgs {
        let svg = read(&dir, name);
        assert!(svg.starts_with("<svg"), "{name}");
        assert!(svg.trim_end().ends_with("</svg>"), "{name}");
        assert!(
            svg.contains("<text"),
            "{name}: text is SVG text, no font needed"
        );
        let methods: &[&str] = if name.starts_with("cd-") {
            &METHODS
        } else {
            &METHODS[..2]
        };
        for m in methods {
            assert!(svg.contains(m), "{name} lacks {m}");
        }
        if name.starts_with("scores-") {
            assert!(
                svg.contains("symlog") && svg.contains("drift (step 250)"),
                "{name}"
            );
        }
    }

    // The page: every figure, every table, nothing remote.
    let html = read(&dir, "index.html");
    assert!(html.starts_with("<!DOCTYPE html>"));
    for name in &svgs {
        assert!(html.contains(&format!("<img src=\"{name}\"")), "{name}");
    }
    for r in &reports {
        assert!(html.contains(&r.source), "{}", r.source);
    }
    assert!(
        html.contains("Table III") && html.contains("Table II") && html.contains("held-out MSE")
    );
    assert!(!html.contains("http://") && !html.contains("https://") && !html.contains("<script"));

    // The same results give the same files.
    let again = tmp.path().join("again");
    write_report(&reports, SUMMARY, RUNS, &again).unwrap();
    for name in &expected {
        assert_eq!(read(&dir, name), read(&again, name), "{name}");
    }

    if let Some(keep) = std::env::var_os("ENVDRIFT_REPORT_KEEP") {
        write_report(&reports, SUMMARY, RUNS, Path::new(&keep)).unwrap();
    }
}

#[test]
fn a_broken_published_file_is_an_error_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    let e = write_report(&[], SUMMARY, "metric,env\nx,y\n", tmp.path()).unwrap_err();
    assert!(matches!(e, ReportError::Published { .. }), "{e}");
    assert!(e.to_string().starts_with("published runs"), "{e}");
}
