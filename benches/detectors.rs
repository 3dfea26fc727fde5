//! Update throughput of each drift detector, and of the two-sample KS test KSWIN runs on
//! every update, over N(0, 1) values (with river's defaults detections are rare there, as on
//! a healthy agent).
//!
//! `cargo bench --no-default-features --bench detectors`; results in `docs/performance.md`.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{BatchSize, BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use envdrift::detect::ks::{KsWorkspace, ks_2samp_sorted};
use envdrift::detect::{DetectorContext, DetectorSpec, DriftDirection};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

const N: usize = 10_000;

fn normals(seed: u64, n: usize) -> Vec<f64> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..n).map(|_| StandardNormal.sample(&mut rng)).collect()
}

fn context() -> DetectorContext {
    DetectorContext {
        direction: Some(DriftDirection::Up),
        reference: Some(Arc::from(normals(2, 4000))),
        seed: 3,
    }
}

/// Each detector built fresh and fed 10,000 values (the build, which for Prob CUSUM includes
/// drawing its 200-value seed, is outside the timing).
fn detectors(c: &mut Criterion) {
    let xs = normals(1, N);
    let ctx = context();
    let mut group = c.benchmark_group("detector_update");
    group.throughput(Throughput::Elements(N as u64));
    // river's defaults (comparable with river's own speed), and envdrift's KSWIN, whose
    // larger window and test sample cost more per update.
    let mut specs: Vec<(String, DetectorSpec)> = ["page-hinkley", "adwin", "kswin", "prob-cusum"]
        .iter()
        .map(|n| {
            (
                n.to_string(),
                DetectorSpec::river_for(n).expect("known detector"),
            )
        })
        .collect();
    specs.push((
        "kswin-envdrift".into(),
        DetectorSpec::default_for("kswin").expect("known detector"),
    ));
    for (name, spec) in &specs {
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter_batched_ref(
                || spec.build(&ctx).expect("defaults build"),
                |d| {
                    let mut fired = 0u32;
                    for &x in &xs {
                        fired += u32::from(d.update(black_box(x)).unwrap_or(false));
                    }
                    black_box(fired)
                },
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

/// ADWIN's cost grows with log W: a detector that has watched a stationary stream for
/// 1,000,000 values (no drift), then 10,000 more.
fn adwin_long_window(c: &mut Criterion) {
    let warm = normals(6, 1_000_000);
    let xs = normals(1, N);
    let mut d = DetectorSpec::river_for("adwin")
        .and_then(|s| s.build(&context()))
        .expect("defaults build");
    for &x in &warm {
        let _ = d.update(x);
    }
    let mut group = c.benchmark_group("adwin_after_1m_values");
    group.throughput(Throughput::Elements(N as u64));
    group.bench_function("adwin", |b| {
        b.iter(|| {
            let mut fired = 0u32;
            for &x in &xs {
                fired += u32::from(d.update(black_box(x)).unwrap_or(false));
            }
            black_box(fired)
        })
    });
    group.finish();
}

fn ks_test(c: &mut Criterion) {
    let mut group = c.benchmark_group("ks_2samp_sorted");
    for (n1, n2) in [(30, 30), (50, 70), (100, 100)] {
        let mut a = normals(4, n1);
        let mut b: Vec<f64> = normals(5, n2).into_iter().map(|x| x + 0.3).collect();
        a.sort_unstable_by(f64::total_cmp);
        b.sort_unstable_by(f64::total_cmp);
        let mut ws = KsWorkspace::with_capacity(n1.max(n2));
        group.throughput(Throughput::Elements(1));
        group.bench_function(BenchmarkId::from_parameter(format!("{n1}x{n2}")), |bch| {
            bch.iter(|| ks_2samp_sorted(black_box(&a), black_box(&b), &mut ws))
        });
    }
    group.finish();
}

criterion_group!(benches, detectors, adwin_long_window, ks_test);
criterion_main!(benches);
