//! Conformance with river 0.26.1 and scipy 1.17.1 (`tests/data/reference/`, format in its
//! README): Page-Hinkley and ADWIN reproduce every detection index exactly, the KS test every
//! statistic and p-value to 1e-9 relative. KSWIN is randomised (its draws cannot match
//! Python's `random`), so it is checked statistically; the `envdrift detect` CLI end to end.

use std::collections::BTreeMap;
use std::io::Write;
use std::process::{Command, Stdio};

use envdrift::detect::ks::ks_2samp;
use envdrift::detect::{DetectorContext, DetectorSpec};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;

#[derive(Deserialize)]
struct Reference {
    streams: BTreeMap<String, Vec<f64>>,
    cases: Vec<Case>,
    ks_2samp: Vec<KsCase>,
}

#[derive(Deserialize)]
struct Case {
    detector: String,
    params: BTreeMap<String, serde_json::Value>,
    stream: String,
    detections: Vec<usize>,
}

#[derive(Deserialize)]
struct KsCase {
    a: Vec<f64>,
    b: Vec<f64>,
    statistic: f64,
    pvalue: f64,
}

#[derive(Deserialize)]
struct KsExtra {
    ks_2samp: Vec<KsCase>,
}

fn reference() -> Reference {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/reference/river-detectors.json"
    );
    let text = std::fs::read_to_string(path).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A case's parameters as `NAME=VALUE` text, the way the CLI takes them.
fn params_of(case: &Case) -> Vec<(String, String)> {
    case.params
        .iter()
        .map(|(k, v)| {
            let v = match v {
                serde_json::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            (k.clone(), v)
        })
        .collect()
}

fn run_detector(spec: &DetectorSpec, xs: &[f64]) -> Vec<usize> {
    // No direction in the context: river's own defaults (Page-Hinkley mode "both").
    let mut d = spec.build(&DetectorContext::default()).unwrap();
    xs.iter()
        .enumerate()
        .filter_map(|(i, &x)| d.update(x).unwrap().then_some(i))
        .collect()
}

fn check_cases(detector: &str) -> usize {
    let r = reference();
    let mut n = 0;
    let mut failures = Vec::new();
    for case in r.cases.iter().filter(|c| c.detector == detector) {
        let spec = DetectorSpec::river_for(detector)
            .and_then(|s| s.with_params(&params_of(case)))
            .unwrap();
        let got = run_detector(&spec, &r.streams[&case.stream]);
        if got != case.detections {
            failures.push(format!(
                "{detector} {:?} on {}: got {:?}, river {:?}",
                case.params, case.stream, got, case.detections
            ));
        }
        n += 1;
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    n
}

#[test]
fn page_hinkley_reproduces_every_river_case() {
    assert_eq!(check_cases("page_hinkley"), 40);
}

#[test]
fn adwin_reproduces_every_river_case() {
    assert_eq!(check_cases("adwin"), 32);
}

#[test]
fn ks_2samp_matches_scipy_on_every_case() {
    let r = reference();
    assert_eq!(r.ks_2samp.len(), 60);
    check_ks(&r.ks_2samp);
}

#[test]
fn ks_2samp_matches_scipy_on_larger_and_edge_cases() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/reference/ks-extra.json"
    );
    let extra: KsExtra = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(extra.ks_2samp.len(), 10);
    check_ks(&extra.ks_2samp);
}

fn check_ks(cases: &[KsCase]) {
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(f64::MIN_POSITIVE);
    for (i, c) in cases.iter().enumerate() {
        let got = ks_2samp(&c.a, &c.b).unwrap();
        assert!(got.exact, "case {i}");
        assert!(
            rel(got.statistic, c.statistic) <= 1e-9,
            "case {i} ({}x{}): statistic {} vs scipy {}",
            c.a.len(),
            c.b.len(),
            got.statistic,
            c.statistic
        );
        assert!(
            rel(got.pvalue, c.pvalue) <= 1e-9,
            "case {i} ({}x{}): p-value {} vs scipy {}",
            c.a.len(),
            c.b.len(),
            got.pvalue,
            c.pvalue
        );
    }
}

fn normal_stream(seed: u64, n: usize, shift_at: usize, shift: f64) -> Vec<f64> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let x: f64 = StandardNormal.sample(&mut rng);
            if i >= shift_at { x + shift } else { x }
        })
        .collect()
}

fn kswin(seed: u64) -> DetectorSpec {
    DetectorSpec::river_for("kswin")
        .and_then(|s| s.with_params(&[("seed".into(), seed.to_string())]))
        .unwrap()
}

/// On stationary N(0, 1) data each full-window update tests at alpha = 0.005, but successive
/// tests share most of their data, so false alarms come in far fewer than 0.5% of updates.
/// Over 20 seeds x 6,000 updates we require the false-alarm rate to be small and non-zero
/// (a detector that never fires would pass a one-sided bound).
#[test]
fn kswin_false_alarm_rate_on_stationary_data_is_small() {
    let (mut alarms, mut updates) = (0usize, 0usize);
    for seed in 0..20 {
        let xs = normal_stream(1000 + seed, 6000, usize::MAX, 0.0);
        alarms += run_detector(&kswin(seed), &xs).len();
        updates += xs.len();
    }
    let rate = alarms as f64 / updates as f64;
    assert!(
        rate < 0.005,
        "false-alarm rate {rate} ({alarms} in {updates})"
    );
    assert!(alarms > 0, "no false alarm at all in {updates} updates");
}

/// A one-sigma mean shift at step 3,000: KSWIN should catch it within a couple of windows in
/// nearly every run.
#[test]
fn kswin_detects_a_mean_shift() {
    let runs = 30;
    let mut delays = Vec::new();
    for seed in 0..runs {
        let xs = normal_stream(5000 + seed, 6000, 3000, 1.0);
        let d = run_detector(&kswin(seed), &xs);
        if let Some(&first) = d.iter().find(|&&i| i >= 3000) {
            delays.push(first - 3000);
        }
    }
    assert!(
        delays.len() >= 28,
        "caught in {} of {runs} runs",
        delays.len()
    );
    delays.sort_unstable();
    let median = delays[delays.len() / 2];
    assert!(median <= 100, "median delay {median}");
}

/// Prob CUSUM with the authors' settings catches a half-sigma shift, and its detection indices
/// are reproducible from the seed. Its sum runs over everything since the last (re-)seed, so
/// after ~3,000 quiet steps a shift of 0.5 needs about 200 steps to move z past 1.645
/// (0.5 k / sqrt(3200) = 1.645): the bound is 400.
#[test]
fn prob_cusum_is_seeded_and_detects_a_shift() {
    let reference: std::sync::Arc<[f64]> = normal_stream(7, 4000, usize::MAX, 0.0).into();
    let ctx = DetectorContext {
        direction: Some(envdrift::detect::DriftDirection::Up),
        reference: Some(reference),
        seed: 3,
    };
    let spec = DetectorSpec::river_for("prob-cusum").unwrap();
    let xs = normal_stream(8, 6000, 3000, 0.5);
    let run = || {
        let mut d = spec.build(&ctx).unwrap();
        xs.iter()
            .enumerate()
            .filter_map(|(i, &x)| d.update(x).unwrap().then_some(i))
            .collect::<Vec<_>>()
    };
    let a = run();
    assert_eq!(a, run());
    let first_after = a.iter().find(|&&i| i >= 3000).copied();
    assert!(first_after.is_some_and(|i| i < 3400), "{a:?}");
}

// ---- the CLI, end to end ----

fn envdrift_detect(args: &[&str], stdin: &str) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .arg("detect")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut pipe = child.stdin.take().unwrap();
    let input = stdin.to_string();
    let writer = std::thread::spawn(move || {
        // The CLI may exit early on a bad line; a broken pipe is then expected.
        let _ = pipe.write_all(input.as_bytes());
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    out
}

fn lines(xs: &[f64]) -> String {
    xs.iter().map(|x| format!("{x:?}\n")).collect()
}

#[test]
fn cli_reproduces_river_detections() {
    let r = reference();
    for detector in ["page_hinkley", "adwin"] {
        for case in r
            .cases
            .iter()
            .filter(|c| c.detector == detector && c.stream == "multi_drift")
        {
            let mut args = vec![
                "--river".to_string(),
                "--detector".to_string(),
                detector.replace('_', "-"),
            ];
            for (k, v) in params_of(case) {
                args.push("--param".into());
                args.push(format!("{k}={v}"));
            }
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let out = envdrift_detect(&args, &lines(&r.streams[&case.stream]));
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let got: Vec<usize> = String::from_utf8(out.stdout)
                .unwrap()
                .lines()
                .map(|l| l.parse().unwrap())
                .collect();
            assert_eq!(got, case.detections, "{detector} {:?}", case.params);
        }
    }
}

#[test]
fn cli_rejects_a_bad_line_naming_it() {
    let out = envdrift_detect(&["--detector", "adwin"], "1.0\n2.0\nbanana\n3.0\n");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3") && err.contains("banana"), "{err}");
    let out = envdrift_detect(&["--detector", "adwin"], "1.0\nNaN\n");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 2"));
}

#[test]
fn cli_rejects_an_unknown_parameter_listing_the_known_ones() {
    let out = envdrift_detect(&["--detector", "kswin", "--param", "windw=50"], "");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("windw") && err.contains("window_size"),
        "{err}"
    );
    let out = envdrift_detect(&["--detector", "cusum"], "");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cusum"));
}

#[test]
fn cli_runs_prob_cusum_with_a_reference_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reference.txt");
    std::fs::write(&path, lines(&normal_stream(1, 1000, usize::MAX, 0.0))).unwrap();
    let xs = normal_stream(2, 600, 300, 1.0);
    let args = [
        "--detector",
        "prob-cusum",
        "--reference",
        path.to_str().unwrap(),
        "--param",
        "seed=5",
    ];
    let out = envdrift_detect(&args, &lines(&xs));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Vec<usize> = String::from_utf8(out.stdout.clone())
        .unwrap()
        .lines()
        .map(|l| l.parse().unwrap())
        .collect();
    assert!(got.iter().any(|&i| (300..400).contains(&i)), "{got:?}");
    // Same seed, same output.
    assert_eq!(envdrift_detect(&args, &lines(&xs)).stdout, out.stdout);
    // Without a reference the default seed_size needs one: a clear error.
    let out = envdrift_detect(&["--detector", "prob-cusum"], "1.0\n");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("seed_size"));
}
