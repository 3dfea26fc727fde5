//! Steps per second of the simulated agents (environment + controller), which bounds what
//! `envdrift loadgen` can offer the daemon. `cargo bench --no-default-features --bench sim`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use envdrift::sim::{EnvKind, EnvParams, Rollout};

const STEPS: u64 = 10_000;

fn rollout_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("rollout");
    group.throughput(Throughput::Elements(STEPS));
    for (kind, drifted) in [
        (EnvKind::Pendulum, false),
        (EnvKind::Pendulum, true),
        (EnvKind::MountainCar, false),
        (EnvKind::MountainCar, true),
    ] {
        let name = format!("{kind}{}", if drifted { "-drifted" } else { "" });
        let mut run = Rollout::new(&EnvParams::defaults(kind), 1).unwrap();
        if drifted {
            run = run.with_drift(0, &EnvParams::paper_drift(kind)).unwrap();
        }
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut sum = 0.0;
                for _ in 0..STEPS {
                    sum += run.step().unwrap().transition.reward;
                }
                black_box(sum)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, rollout_steps);
criterion_main!(benches);
