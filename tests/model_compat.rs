//! Model files written by an older format (3: point-major prediction cache) still load and
//! serve the predictions they served (tests/data/models/v3/README.md says how the files were
//! made): the vectorised GP mean agrees with the format-3 path on every production step to a
//! few ulp of its terms' scale (`SparseGp::mean_term_scale`; relative to the mean itself the
//! difference is larger on steps whose condition number is in the thousands, as a near-exact
//! fit's are), and `replay` gives the committed per-step scores, to 1e-6 relative (a raw
//! score is the square of a tiny residual and magnifies the mean's last bits), and the same
//! alarms.

use std::path::Path;

fn scores(path: &Path) -> Vec<(f64, bool)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[2].parse().unwrap(), f[4] == "1")
        })
        .collect()
}

#[test]
fn format_3_models_serve_the_scores_they_served() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models/v3");
    let out = tempfile::tempdir().unwrap();
    for model in ["action", "state", "action-nlpd"] {
        let csv = out.path().join(format!("{model}.csv"));
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_envdrift"))
            // river's ADWIN, which the committed scores were made with.
            .args([
                "replay",
                "--detector",
                "adwin",
                "--param",
                "delta=0.002",
                "--model",
            ])
            .arg(dir.join(format!("{model}.envdrift")))
            .arg("--data")
            .arg(dir.join("prod.jsonl"))
            .arg("--scores")
            .arg(&csv)
            .output()
            .unwrap();
        assert!(status.status.success(), "{status:?}");
        let want = scores(&dir.join(format!("{model}.scores.csv")));
        let got = scores(&csv);
        assert_eq!(got.len(), want.len(), "{model}");
        assert_eq!(got.len(), 200, "{model}");
        let mut worst: f64 = 0.0;
        for (i, ((g, ga), (w, wa))) in got.iter().zip(&want).enumerate() {
            let rel = (g - w).abs() / w.abs().max(f64::MIN_POSITIVE);
            worst = worst.max(rel);
            assert!(rel <= 1e-6, "{model} step {i}: {g} vs {w} ({rel:e})");
            assert_eq!(ga, wa, "{model} step {i}: alarm");
        }
        println!("{model}: worst relative difference {worst:e}");
    }
}

#[test]
fn the_vector_mean_agrees_with_the_format_3_path_on_real_models() {
    use envdrift::data::read_transitions;
    use envdrift::model::ModelSnapshot;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models/v3");
    let file = std::fs::File::open(dir.join("prod.jsonl")).unwrap();
    let steps = read_transitions(std::io::BufReader::new(file)).unwrap();
    for model in ["action", "state", "action-nlpd"] {
        let snap = ModelSnapshot::load(&dir.join(format!("{model}.envdrift"))).unwrap();
        let gp = snap.gp.as_ref().unwrap();
        let (mut worst, mut worst_scaled, mut worst_cond): (f64, f64, f64) = (0.0, 0.0, 0.0);
        let mut z = vec![0.0; gp.feature_dim()];
        for tr in &steps {
            // The model's inputs: (S, S' - S) for GPAction, (S, A) for GPState.
            let x: Vec<f64> = if model == "state" {
                tr.obs.iter().chain(&tr.action).copied().collect()
            } else {
                let delta = tr.obs.iter().zip(&tr.next_obs).map(|(a, b)| b - a);
                tr.obs.iter().copied().chain(delta).collect()
            };
            gp.standardizer.apply_into(&x, &mut z);
            for out in &gp.outputs {
                let (v, r) = (out.predict_mean(&z), out.predict_mean_reference(&z));
                let scale = out.mean_term_scale(&z);
                let rel = (v - r).abs() / r.abs().max(f64::MIN_POSITIVE);
                let scaled = (v - r).abs() / scale.max(f64::MIN_POSITIVE);
                worst = worst.max(rel);
                worst_scaled = worst_scaled.max(scaled);
                worst_cond = worst_cond.max(scale / r.abs().max(f64::MIN_POSITIVE));
                // Summing the same terms in another order (four lanes) with an exponential
                // within 1 ulp differs by a few ulp of the terms' scale; relative to the mean
                // that is the condition number times as much.
                assert!(
                    scaled <= 64.0 * f64::EPSILON,
                    "{model}: {v} vs {r} ({scaled:e} of the scale)"
                );
            }
        }
        println!(
            "{model}: mean, worst relative difference {worst:e}, {worst_scaled:e} of the terms' scale (condition numbers up to {worst_cond:.0})"
        );
    }
}
