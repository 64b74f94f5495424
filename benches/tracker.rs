//! Throughput of the tracker core on fixed scenarios (criterion). `cargo bench` runs them;
//! each reports children per second, where a child is one that Algorithm 1 made and that
//! was scored (created minus those the degree test dropped before scoring). The `tracker`
//! group runs on one thread; `threads` runs the wide cases at 1 and 2 threads.

mod scenario;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use topo_slam_core::{Noise, Options, Tracker};

fn options(sd: f64, gate: Option<f64>, tau: f64, planarity: bool) -> Options {
    let var = sd * sd;
    Options {
        gate,
        posterior_threshold: tau,
        planarity,
        threads: 1,
        ..Options::new(
            Noise::isotropic("edge_noise", var).unwrap(),
            Noise::isotropic("vertex_noise", var).unwrap(),
        )
    }
}

/// Run the walk; returns children scored.
fn run(walk: &scenario::Walk, opts: &Options) -> u64 {
    let mut t = Tracker::new(walk.initial_degree, &[walk.z_v0], opts.clone()).unwrap();
    let mut scored = 0;
    for &(u, d, ze, zv) in &walk.steps {
        match t.step(u, d, &[ze], &[zv]) {
            Ok(r) => scored += r.created - r.pruned_degree,
            Err(_) => break,
        }
    }
    scored
}

struct Case {
    name: &'static str,
    walk: scenario::Walk,
    opts: Options,
}

fn cases() -> Vec<Case> {
    let floor = scenario::office(5, 4, 0.6, 0.5, 7);
    let big = scenario::office(7, 5, 0.6, 0.4, 11);
    let wide = scenario::office(8, 6, 0.6, 0.5, 7);
    vec![
        // The paper's tests on an aliased office floor.
        Case {
            name: "office-5x4/paper-tests/300-steps",
            walk: scenario::walk(&floor, 300, 0.1, 1),
            opts: options(0.1, Some(16.0), 1e-6, true),
        },
        // A larger floor, more noise.
        Case {
            name: "office-7x5/paper-tests/400-steps",
            walk: scenario::walk(&big, 400, 0.15, 1),
            opts: options(0.15, Some(16.0), 1e-6, true),
        },
        // A lower threshold keeps a wide tree (about 2500 leaves at the peak).
        Case {
            name: "office-8x6/tau-1e-9/300-steps",
            walk: scenario::walk(&wide, 300, 0.2, 1),
            opts: options(0.2, Some(16.0), 1e-9, true),
        },
        // A very low threshold: about 100,000 leaves at the peak, the threads' case.
        Case {
            name: "office-8x6/tau-1e-15/150-steps",
            walk: scenario::walk(&wide, 150, 0.2, 1),
            opts: options(0.2, Some(16.0), 1e-15, true),
        },
        // No risky test: the exhaustive tree, short, with and without planarity.
        Case {
            name: "office-5x4/exhaustive/22-steps",
            walk: scenario::walk(&floor, 22, 0.1, 1),
            opts: options(0.1, None, 0.0, true),
        },
        Case {
            name: "office-5x4/exhaustive-no-planarity/22-steps",
            walk: scenario::walk(&floor, 22, 0.1, 1),
            opts: options(0.1, None, 0.0, false),
        },
    ]
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("tracker");
    g.sample_size(10);
    for case in cases()
        .into_iter()
        .filter(|c| !c.name.contains("tau-1e-15"))
    {
        let scored = run(&case.walk, &case.opts);
        g.throughput(Throughput::Elements(scored));
        g.bench_with_input(BenchmarkId::from_parameter(case.name), &case, |b, case| {
            b.iter(|| run(&case.walk, &case.opts))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("threads");
    g.sample_size(10);
    for case in cases().into_iter().filter(|c| c.name.contains("tau-1e-")) {
        let scored = run(&case.walk, &case.opts);
        g.throughput(Throughput::Elements(scored));
        for threads in [1, 2] {
            let opts = Options {
                threads,
                ..case.opts.clone()
            };
            let id = BenchmarkId::new(case.name, format!("{threads}-threads"));
            g.bench_with_input(id, &opts, |b, opts| b.iter(|| run(&case.walk, opts)));
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
