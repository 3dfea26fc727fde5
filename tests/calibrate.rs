//! `envdrift calibrate` and `train --false-alarm-every` end to end through the binary: the
//! calibration is stored in the model (whose id does not change), `inspect` shows it,
//! `replay` runs the calibrated detector by default and an explicit parameter wins and says
//! so; on undrifted data the calibration never saw, the realized false-alarm rate is within
//! 0.5x-2x of the budget; budgets the reference cannot support are refused or warned of,
//! naming the numbers.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn envdrift(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "status {:?}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_str(&ok(o)).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Pendulum from the built-in simulator: a model fitted on 3,000 steps, a 6,000-step
/// reference run (30 episodes) and 60,000 fresh undrifted steps.
struct Setup {
    _dir: tempfile::TempDir,
    model: PathBuf,
    reference: PathBuf,
    fresh: PathBuf,
    dir: PathBuf,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    let file = |n: &str| d.join(n);
    for (name, steps, seed) in [
        ("train.jsonl", "3000", "1"),
        ("ref.jsonl", "6000", "2"),
        ("fresh.jsonl", "60000", "3"),
    ] {
        ok(&envdrift(&[
            "sim",
            "--env",
            "pendulum",
            "--steps",
            steps,
            "--seed",
            seed,
            "--out",
            p(&file(name)),
        ]));
    }
    ok(&envdrift(&[
        "train",
        "--data",
        p(&file("train.jsonl")),
        "--reference",
        p(&file("ref.jsonl")),
        "--monitor",
        "action",
        "--inducing",
        "20",
        "--max-iters",
        "60",
        "--quiet",
        "--out",
        p(&file("m.envdrift")),
    ]));
    Setup {
        model: file("m.envdrift"),
        reference: file("ref.jsonl"),
        fresh: file("fresh.jsonl"),
        dir: d,
        _dir: dir,
    }
}

/// The setup's model calibrated for Page-Hinkley to one false alarm per 3,000 steps on its
/// reference run: the file and `calibrate --json`'s summary.
fn calibrated_at_3000(s: &Setup) -> (PathBuf, serde_json::Value) {
    let out = s.dir.join("calibrated.envdrift");
    let c = json(&envdrift(&[
        "calibrate",
        "--model",
        p(&s.model),
        "--reference",
        p(&s.reference),
        "--false-alarm-every",
        "3000",
        "--detector",
        "page-hinkley",
        "--out",
        p(&out),
        "--json",
    ]));
    (out, c)
}

#[test]
fn calibrate_stores_the_budget_and_replay_uses_it_unless_told_otherwise() {
    let s = setup();
    let (out, c) = calibrated_at_3000(&s);
    let cal = &c["calibration"];
    assert_eq!(cal["budget"], 3000.0);
    assert_eq!(cal["reference"]["episodes"], 30);
    assert_eq!(cal["reference"]["steps"], 6000);
    assert_eq!(cal["detectors"][0]["detector"], "page-hinkley");
    assert_eq!(cal["detectors"][0]["param"], "threshold");
    assert!(
        cal["reference"].get("values").is_none(),
        "kept out of the summary"
    );

    // The model keeps its id; inspect shows the calibration.
    let before = json(&envdrift(&["inspect", "--json", p(&s.model)]));
    let after = json(&envdrift(&["inspect", "--json", p(&out)]));
    assert_eq!(before["model_id"], after["model_id"]);
    assert_eq!(before["calibration"], serde_json::Value::Null);
    assert_eq!(after["format_version"], 5);
    assert_eq!(after["calibration"]["false_alarm_every"], 3000.0);
    let text = ok(&envdrift(&["inspect", p(&out)]));
    assert!(
        text.contains("one false alarm per 3000 undrifted steps"),
        "{text}"
    );

    // Replay runs the calibrated threshold, and on 60,000 undrifted steps it never saw raises
    // one false alarm per 1,500 to 6,000 steps.
    let r = json(&envdrift(&[
        "replay",
        "--model",
        p(&out),
        "--data",
        p(&s.fresh),
        "--detector",
        "page-hinkley",
        "--json",
    ]));
    assert_eq!(r["detector_origin"], "calibrated");
    assert_eq!(r["false_alarm_every"], 3000.0);
    assert_eq!(
        r["detector_spec"]["threshold"],
        cal["detectors"][0]["value"]
    );
    let alarms = r["alarms"].as_array().unwrap().len();
    let per = 60_000.0 / alarms.max(1) as f64;
    assert!(
        (1_500.0..=6_000.0).contains(&per),
        "{alarms} alarms in 60000 undrifted steps (one per {per:.0})"
    );

    // An explicit parameter wins, and says so; a detector the calibration lacks says that.
    let o = envdrift(&[
        "replay",
        "--model",
        p(&out),
        "--data",
        p(&s.fresh),
        "--detector",
        "page-hinkley",
        "--param",
        "threshold=50",
        "--json",
    ]);
    assert_eq!(json(&o)["detector_origin"], "explicit");
    assert!(
        stderr(&o).contains("overrides the calibrated"),
        "{}",
        stderr(&o)
    );
    let o = envdrift(&[
        "replay",
        "--model",
        p(&out),
        "--data",
        p(&s.fresh),
        "--detector",
        "adwin",
        "--json",
    ]);
    assert_eq!(json(&o)["detector_origin"], "default");
    assert!(stderr(&o).contains("has no adwin"), "{}", stderr(&o));
    // The uncalibrated model runs the defaults.
    let r = json(&envdrift(&[
        "replay",
        "--model",
        p(&s.model),
        "--data",
        p(&s.reference),
        "--detector",
        "page-hinkley",
        "--json",
    ]));
    assert_eq!(r["detector_origin"], "default");
    assert_eq!(r["detector_spec"]["threshold"], 100.0);
}

#[test]
fn budgets_the_reference_cannot_support_are_refused_or_warned_of() {
    let s = setup();
    let out = s.dir.join("c.envdrift");
    let calibrate = |budget: &str, extra: &[&str]| {
        let mut args = vec![
            "calibrate",
            "--model",
            p(&s.model),
            "--reference",
            p(&s.reference),
            "--false-alarm-every",
            budget,
            "--out",
            p(&out),
        ];
        args.extend_from_slice(extra);
        envdrift(&args)
    };
    for bad in ["0", "-3", "NaN", "often"] {
        let o = calibrate(bad, &[]);
        assert!(!o.status.success(), "{bad}");
        let e = stderr(&o);
        assert!(e.contains("false-alarm") && e.contains(bad), "{bad}: {e}");
    }
    let o = calibrate("1e8", &["--detector", "page-hinkley"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("16667x the reference (6000 undrifted steps)") && e.contains("more than 1000x"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written on a refusal");
    // Longer than the reference: done, with a warning naming the numbers.
    let o = calibrate("20000", &["--detector", "page-hinkley"]);
    ok(&o);
    let e = stderr(&o);
    assert!(
        e.contains("is 3.3x the reference (6000 undrifted steps in 30 episodes)"),
        "{e}"
    );
    assert!(e.contains("record at least 20000 undrifted steps"), "{e}");
    // A parameter must name its detector.
    let o = calibrate("3000", &["--param", "threshold=5"]);
    assert!(stderr(&o).contains("DETECTOR.NAME=VALUE"), "{}", stderr(&o));
    let o = calibrate(
        "3000",
        &["--detector", "page-hinkley", "--param", "adwin.delta=0.1"],
    );
    assert!(stderr(&o).contains("adwin is not among"), "{}", stderr(&o));
}

#[test]
fn train_calibrates_on_its_reference_when_asked() {
    let s = setup();
    let out = s.dir.join("t.envdrift");
    let o = envdrift(&[
        "train",
        "--data",
        p(&s.dir.join("train.jsonl")),
        "--reference",
        p(&s.reference),
        "--monitor",
        "action",
        "--inducing",
        "20",
        "--max-iters",
        "60",
        "--quiet",
        "--false-alarm-every",
        "4000",
        "--out",
        p(&out),
    ]);
    let text = ok(&o);
    assert!(
        text.contains("calibrated to one false alarm per 4000 undrifted steps"),
        "{text}"
    );
    let i = json(&envdrift(&["inspect", "--json", p(&out)]));
    let names: Vec<&str> = i["calibration"]["detectors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["detector"].as_str().unwrap())
        .collect();
    // Every detector is either calibrated or named in a warning with the reason.
    for d in ["page-hinkley", "adwin", "kswin", "prob-cusum"] {
        let warned = i["calibration"]["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().starts_with(d));
        assert!(names.contains(&d) || warned, "{d}: {i}");
    }
    assert_eq!(i["calibration"]["reference_sources"][0][0], p(&s.reference));
    // The same model as without the flag: only the calibration differs.
    let plain = json(&envdrift(&["inspect", "--json", p(&s.model)]));
    assert_eq!(plain["model_id"], i["model_id"]);
}

/// `replay --false-alarm-every` recalibrates the model's detector as the daemon does for a
/// monitor's `false_alarm_every`: both go through `envdrift::spec::MonitorSpec`, so they run
/// the same threshold, and a recording replayed with the daemon's settings raises the alarms
/// the daemon would.
#[cfg(feature = "daemon")]
#[test]
fn replay_recalibrates_to_a_budget_as_the_daemon_does() {
    use envdrift::daemon::engine::monitor_def;

    let s = setup();
    let (out, _) = calibrated_at_3000(&s);
    let replay = |extra: &[&str]| {
        let mut args = vec![
            "replay",
            "--model",
            p(&out),
            "--data",
            p(&s.fresh),
            "--detector",
            "page-hinkley",
            "--json",
        ];
        args.extend_from_slice(extra);
        envdrift(&args)
    };
    let at_3000 = json(&replay(&[]));
    let o = replay(&["--false-alarm-every", "12000"]);
    let at_12000 = json(&o);
    assert_eq!(at_12000["false_alarm_every"], 12000.0);
    assert_eq!(at_12000["detector_origin"], "calibrated");
    assert!(
        stderr(&o).contains("recalibrating the model to one false alarm per 12000 steps"),
        "{}",
        stderr(&o)
    );
    let (t3, t12) = (
        at_3000["detector_spec"]["threshold"].as_f64().unwrap(),
        at_12000["detector_spec"]["threshold"].as_f64().unwrap(),
    );
    assert!(
        t12 > t3,
        "a longer budget is a higher threshold: {t12} vs {t3}"
    );
    assert!(
        at_12000["alarms"].as_array().unwrap().len() <= at_3000["alarms"].as_array().unwrap().len()
    );
    // The same budget as stored changes nothing.
    let same = json(&replay(&["--false-alarm-every", "3000"]));
    assert_eq!(same["detector_spec"], at_3000["detector_spec"]);

    // The daemon's monitor with the same budget runs the same detector.
    let config = envdrift::daemon::Config::from_toml(
        &format!(
            "[[monitor]]\nname = \"m\"\nmodel = {:?}\nfalse_alarm_every = 12000\ndetector = {{ kind = \"page-hinkley\" }}\n",
            p(&out)
        ),
        None,
        Vec::<(String, String)>::new(),
    )
    .unwrap();
    let defs = monitor_def::load_all(&config.monitors).unwrap();
    assert_eq!(
        serde_json::to_value(&defs[0].detector).unwrap(),
        at_12000["detector_spec"]
    );
    assert_eq!(defs[0].model.id, at_12000["model_id"].as_str().unwrap());

    // A budget the model has no reference for is refused, naming the flag.
    let o = envdrift(&[
        "replay",
        "--model",
        p(&s.model),
        "--data",
        p(&s.fresh),
        "--detector",
        "page-hinkley",
        "--false-alarm-every",
        "12000",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--false-alarm-every")
            && stderr(&o).contains("no calibration reference"),
        "{}",
        stderr(&o)
    );
}
