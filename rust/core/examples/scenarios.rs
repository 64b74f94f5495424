//! Figures of the fixed office-floor scenarios (the benches' and more): peak leaves,
//! children made and scored, what each test removed, time, and tree memory per leaf at the
//! peak, with and without the planarity test. `surviving` sums the leaves after every
//! step (the children that survived), the divisor of an instruction count per survivor.
//!
//!     cargo run --release -p topo_slam_core --example scenarios [-- NAME [on|off]]
//!
//! `NAME` keeps the scenarios whose name contains it, `on`/`off` one planarity setting:
//! one run alone, for an instruction count under `valgrind --tool=callgrind`.

#[path = "../../../benches/scenario.rs"]
mod scenario;

use std::time::Instant;
use topo_slam_core::{Noise, Options, Tracker};

struct Figures {
    steps: usize,
    peak: u64,
    created: u64,
    scored: u64,
    surviving: u64,
    planarity: u64,
    gate: u64,
    posterior: u64,
    seconds: f64,
    bytes_per_leaf: f64,
    live_per_leaf: f64,
    vertices_at_peak: u32,
    lost: Option<String>,
}

fn run(walk: &scenario::Walk, opts: Options) -> Figures {
    let mut t = Tracker::new(walk.initial_degree, &[walk.z_v0], opts).unwrap();
    let mut f = Figures {
        steps: 0,
        peak: 0,
        created: 0,
        scored: 0,
        surviving: 0,
        planarity: 0,
        gate: 0,
        posterior: 0,
        seconds: 0.0,
        bytes_per_leaf: 0.0,
        live_per_leaf: 0.0,
        vertices_at_peak: 0,
        lost: None,
    };
    let start = Instant::now();
    for &(u, d, ze, zv) in &walk.steps {
        let r = match t.step(u, d, &[ze], &[zv]) {
            Ok(r) => r,
            Err(e) => {
                f.lost = Some(e.to_string());
                break;
            }
        };
        f.steps += 1;
        f.created += r.created;
        f.scored += r.created - r.pruned_degree;
        f.planarity += r.pruned_planarity;
        f.gate += r.pruned_gate;
        f.surviving += r.leaves;
        f.posterior += r.pruned_posterior;
        if r.leaves > f.peak {
            f.peak = r.leaves;
            let m = t.memory();
            f.bytes_per_leaf = m.allocated_bytes as f64 / r.leaves as f64;
            f.live_per_leaf = m.live_bytes as f64 / r.leaves as f64;
            f.vertices_at_peak = t.hypotheses(Some(1))[0].map.slots.len() as u32;
        }
    }
    f.seconds = start.elapsed().as_secs_f64();
    f
}

fn options(sd: f64, gate: Option<f64>, tau: f64, planarity: bool) -> Options {
    Options {
        gate,
        posterior_threshold: tau,
        planarity,
        threads: 1,
        ..Options::new(
            Noise::isotropic("edge_noise", sd * sd).unwrap(),
            Noise::isotropic("vertex_noise", sd * sd).unwrap(),
        )
    }
}

/// A scenario: a floor, a walk length and noise, and the risky tests' settings.
struct Case {
    name: &'static str,
    world: scenario::World,
    steps: usize,
    sd: f64,
    gate: Option<f64>,
    tau: f64,
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    assert!(
        args.len() <= 2,
        "the arguments are [NAME [on|off]], not {args:?}"
    );
    let name_filter = args.first().map(String::as_str).unwrap_or("");
    let planarity_filter = match args.get(1).map(String::as_str) {
        None => None,
        Some("on") => Some(true),
        Some("off") => Some(false),
        Some(other) => panic!("the second argument is `on` or `off`, not {other:?}"),
    };
    let office = scenario::office;
    let cases = [
        Case {
            name: "office 5x4, paper tests",
            world: office(5, 4, 0.6, 0.5, 7),
            steps: 300,
            sd: 0.1,
            gate: Some(16.0),
            tau: 1e-6,
        },
        Case {
            name: "office 7x5, paper tests",
            world: office(7, 5, 0.6, 0.4, 11),
            steps: 400,
            sd: 0.15,
            gate: Some(16.0),
            tau: 1e-6,
        },
        Case {
            name: "office 8x6, tau 1e-9",
            world: office(8, 6, 0.6, 0.5, 7),
            steps: 300,
            sd: 0.2,
            gate: Some(16.0),
            tau: 1e-9,
        },
        Case {
            name: "office 5x4, exhaustive",
            world: office(5, 4, 0.6, 0.5, 7),
            steps: 22,
            sd: 0.1,
            gate: None,
            tau: 0.0,
        },
    ];
    println!(
        "| scenario | planarity | steps | peak leaves | created | scored | surviving | pruned planarity | pruned gate | pruned posterior | time s | M scored/s | tree bytes per leaf at peak: allocated / live (map vertices) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let chosen: Vec<&Case> = cases
        .iter()
        .filter(|c| c.name.contains(name_filter))
        .collect();
    assert!(
        !chosen.is_empty(),
        "no scenario's name contains {name_filter:?}"
    );
    for Case {
        name,
        world,
        steps,
        sd,
        gate,
        tau,
    } in chosen
    {
        let walk = scenario::walk(world, *steps, *sd, 1);
        for planarity in [true, false] {
            if planarity_filter.is_some_and(|p| p != planarity) {
                continue;
            }
            let f = run(&walk, options(*sd, *gate, *tau, planarity));
            println!(
                "| {name} | {} | {}{} | {} | {} | {} | {} | {} | {} | {} | {:.4} | {:.2} | {:.0} / {:.0} ({}) |",
                if planarity { "on" } else { "off" },
                f.steps,
                f.lost.as_ref().map(|_| " (lost)").unwrap_or(""),
                f.peak,
                f.created,
                f.scored,
                f.surviving,
                f.planarity,
                f.gate,
                f.posterior,
                f.seconds,
                f.scored as f64 / f.seconds / 1e6,
                f.bytes_per_leaf,
                f.live_per_leaf,
                f.vertices_at_peak,
            );
        }
    }
}
