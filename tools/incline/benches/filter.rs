//! Criterion benchmarks of the filter core: one step, and a batch per method.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use incline_filter::{Kalman, Method, Params, Sample};

fn samples(n: usize) -> Vec<Sample> {
    let cfg = incline_sim::SimConfig {
        dur: n as f64 / 100.0 + 1.0,
        ..Default::default()
    };
    incline_sim::Simulation::new(&cfg)
        .expect("default simulation")
        .take(n)
        .map(|r| r.sample)
        .collect()
}

fn bench(c: &mut Criterion) {
    let data = samples(120_000);
    let p = Params::default();
    let mut g = c.benchmark_group("filter");
    g.throughput(Throughput::Elements(1));
    g.bench_function("kalman_step", |b| {
        let mut k = Kalman::new(&p, 100.0).expect("params");
        let mut i = 0usize;
        b.iter(|| {
            i = (i + 1) % data.len();
            std::hint::black_box(k.step(&data[i]))
        })
    });
    g.throughput(Throughput::Elements(data.len() as u64));
    for m in Method::ALL {
        g.bench_with_input(BenchmarkId::new("batch", m.name()), &m, |b, &m| {
            b.iter(|| incline_filter::estimate(&data, &p, m).expect("estimate"))
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
