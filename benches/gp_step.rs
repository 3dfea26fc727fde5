//! The per-step cost of GPAction: GP mean prediction, then the whole pipeline step (predict,
//! score, normalise, detector update), with 100 inducing points at GP input dims 6 (obs 3,
//! Pendulum-like), 12, 16 (obs 8, LunarLander-like) and 22 (obs 11, Reacher-like).
//!
//! `cargo bench --bench gp_step`; `bash bench/gp_floor/gp_floor.sh` runs the mean benches beside the C
//! floor kernel (../shared/bench/gp_floor.c) in one go and prints the ratios.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use envdrift::data::TransitionRef;
use envdrift::detect::DetectorSpec;
use envdrift::gp::MeanBatch;
use envdrift::model::{MonitorKind, synthetic_snapshot};
use envdrift::monitor::{LoadedModel, Pipeline, PipelineOptions};

fn bench(c: &mut Criterion) {
    for (obs_dim, action_dim) in [(3usize, 1usize), (6, 1), (8, 2), (11, 2)] {
        let d = 2 * obs_dim;
        let snap =
            synthetic_snapshot(MonitorKind::GpAction, obs_dim, action_dim, 100, 1).expect("model");
        let model = LoadedModel::new(snap).expect("load");
        let obs: Vec<f64> = (0..obs_dim).map(|i| 0.1 * i as f64).collect();
        let next: Vec<f64> = obs.iter().map(|x| x + 0.01).collect();
        let action = vec![0.3; action_dim];
        let tr = TransitionRef {
            obs: &obs,
            action: &action,
            reward: -1.0,
            next_obs: &next,
            terminated: false,
            truncated: false,
        };

        let gp = model.snapshot.gp.as_ref().expect("gp");
        let x: Vec<f64> = (0..d).map(|i| 0.05 * i as f64).collect();
        let mut scratch = vec![0.0; d];
        let mut out = vec![0.0; action_dim];
        c.bench_function(&format!("gp_predict_mean/m100_d{d}"), |b| {
            b.iter(|| {
                gp.predict_mean_into(black_box(&x), &mut scratch, &mut out);
                black_box(out[0])
            })
        });

        // One output's mean alone: the vector path beside the format-3 scalar path it
        // replaced (point-major, scalar exp), on the same standardised input.
        let one = &gp.outputs[0];
        c.bench_function(&format!("gp_mean_one_output/vector/m100_d{d}"), |b| {
            b.iter(|| black_box(one.predict_mean(black_box(&x))))
        });
        c.bench_function(&format!("gp_mean_one_output/reference/m100_d{d}"), |b| {
            b.iter(|| black_box(one.predict_mean_reference(black_box(&x))))
        });

        // Many inputs at once: one at a time against the batched product (`gp/batch.rs`), per
        // input, on the same raw inputs.
        let din = gp.input_dim();
        let mut g = c.benchmark_group(format!("gp_mean_batch/m100_d{d}"));
        for n in [16usize, 64, 256] {
            let xs: Vec<f64> = (0..n * din)
                .map(|i| 0.37 * ((i * 7919) % 101) as f64 / 101.0 - 0.18)
                .collect();
            let mut out = vec![0.0; n * action_dim];
            g.throughput(Throughput::Elements(n as u64));
            g.bench_function(format!("one_at_a_time/{n}"), |b| {
                b.iter(|| {
                    for (x, o) in xs.chunks_exact(din).zip(out.chunks_exact_mut(action_dim)) {
                        gp.predict_mean_into(black_box(x), &mut scratch, o);
                    }
                    black_box(out[0])
                })
            });
            let mut batch = MeanBatch::new(gp, n);
            g.bench_function(format!("batched/{n}"), |b| {
                b.iter(|| {
                    let _ = gp.predict_mean_batch(black_box(&xs), &mut batch, &mut out);
                    black_box(out[0])
                })
            });
        }
        g.finish();

        for detector in ["page-hinkley", "adwin", "kswin", "prob-cusum"] {
            let spec = DetectorSpec::parse(detector, &[]).expect("spec");
            let mut p = Pipeline::new(Arc::clone(&model), &spec, PipelineOptions::default())
                .expect("pipeline");
            c.bench_function(&format!("gp_action_step/m100_d{d}/{detector}"), |b| {
                b.iter(|| black_box(p.step(black_box(&tr)).map(|o| o.alarm)))
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
