//! `envdrift demo` end to end through the binary, scaled down so a debug build runs it
//! quickly: it simulates, trains, serves on loopback, drives an agent over Zenoh and reports.

#![cfg(feature = "daemon")]

use std::process::Command;

#[test]
fn demo_catches_the_drift_and_reports_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args([
            "demo",
            "--train-steps",
            "600",
            "--reference-steps",
            "600",
            "--inducing",
            "15",
            "--steps",
            "1600",
            "--drift-at",
            "800",
            "--rate",
            "0",
            "--dir",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(
        stderr.contains("daemon ready: Zenoh tcp/127.0.0.1:"),
        "{stderr}"
    );
    let field = |name: &str| {
        stdout
            .lines()
            .find_map(|l| l.trim_start().strip_prefix(name))
            .map(|v| v.trim().to_string())
            .unwrap_or_else(|| panic!("no `{name}` in:\n{stdout}"))
    };
    assert!(field("steps published").starts_with("1600 "), "{stdout}");
    let first: u64 = field("first alarm after it")
        .trim_start_matches("step ")
        .parse()
        .unwrap();
    assert!(first >= 800, "{stdout}");
    let delay: u64 = field("delay").trim_end_matches(" steps").parse().unwrap();
    assert_eq!(delay, first - 800);
    // The alarms make incidents: the drift's is still firing at the end, and every alarm is
    // counted in exactly one.
    let alarms: usize = field("alarms in all").parse().unwrap();
    let incidents = field("incidents in all");
    assert!(incidents.contains("firing since step"), "{stdout}");
    let counted: usize = incidents
        .split(';')
        .filter_map(|i| {
            i.trim()
                .rsplit(", ")
                .next()?
                .strip_suffix(" alarms")?
                .parse::<usize>()
                .ok()
        })
        .sum();
    assert_eq!(counted, alarms, "{stdout}");
    // The daemon restarted half way through the drift (the default): the drift's incident
    // carried on, nothing opened anew, and every alarm in the durable log was published once.
    let restart = field("daemon restart");
    assert!(restart.starts_with("before step 1200: "), "{stdout}");
    let open: usize = restart
        .trim_start_matches("before step 1200: ")
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(open >= 1, "{stdout}");
    assert!(
        restart.ends_with(", 0 incident(s) opened after it"),
        "{stdout}"
    );
    assert_eq!(
        field("alarms against the log"),
        format!("{alarms} logged, 0 lost, 0 duplicated"),
        "{stdout}"
    );
    // It prints nothing that is gone when it returns: the daemon is said to be stopped, the
    // files are where --dir put them. (It never sat out a deadline either: `settle` fails the
    // demo when the daemon falls short within one, and the status above was success.)
    assert!(
        stdout.contains("\n  daemon                 stopped with the demo"),
        "{stdout}"
    );
    assert!(!stdout.contains("/metrics\n"), "{stdout}");
    assert!(
        field("files").starts_with(&dir.path().display().to_string()),
        "{stdout}"
    );
    // What the demo leaves behind is a real model, config and alarm log.
    for f in ["gp-action.envdrift", "envdrift.toml", "alarms.jsonl"] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    let log = std::fs::read_to_string(dir.path().join("alarms.jsonl")).unwrap();
    assert!(log.lines().count() as u64 >= 1);
    let inspect = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .arg("inspect")
        .arg(dir.path().join("gp-action.envdrift"))
        .output()
        .unwrap();
    assert!(inspect.status.success());
    assert!(String::from_utf8_lossy(&inspect.stdout).contains("gp-action"));
}

#[test]
fn demo_refuses_a_restart_outside_the_run() {
    for at in ["0", "1600"] {
        let out = Command::new(env!("CARGO_BIN_EXE_envdrift"))
            .args([
                "demo",
                "--steps",
                "1600",
                "--drift-at",
                "800",
                "--restart-at",
                at,
            ])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        assert!(
            stderr.contains(&format!(
                "--restart-at {at} must be between 1 and --steps 1600"
            )),
            "{stderr}"
        );
    }
}
