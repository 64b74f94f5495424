//! The core on the benches' fixed office-floor scenarios: the truth survives exhaustive
//! tracking, results are deterministic, the incremental planarity test agrees with the full
//! one, and the tree stays small.

#[path = "../../../benches/scenario.rs"]
mod scenario;

use topo_slam_core::planarity::genus;
use topo_slam_core::{Noise, OnLimit, Options, Tracker};

fn options(sd: f64, gate: Option<f64>, tau: f64, planarity: bool) -> Options {
    Options {
        gate,
        posterior_threshold: tau,
        planarity,
        ..Options::new(
            Noise::isotropic("edge_noise", sd * sd).unwrap(),
            Noise::isotropic("vertex_noise", sd * sd).unwrap(),
        )
    }
}

fn run(walk: &scenario::Walk, steps: usize, opts: Options) -> Tracker {
    let mut t = Tracker::new(walk.initial_degree, &[walk.z_v0], opts).unwrap();
    for &(u, d, ze, zv) in &walk.steps[..steps] {
        t.step(u, d, &[ze], &[zv]).unwrap();
    }
    t
}

#[test]
fn truth_is_a_leaf_without_risky_tests() {
    let world = scenario::office(4, 3, 0.6, 0.5, 5);
    for seed in 0..4 {
        let walk = scenario::walk(&world, 16, 0.1, seed);
        let t = run(&walk, walk.steps.len(), options(0.1, None, 0.0, true));
        let (slots, v, a) = scenario::true_hypothesis(&world, &walk);
        let found = t
            .hypotheses(None)
            .iter()
            .any(|h| h.map.slots == slots && h.vertex == v && h.arrival_edge == a);
        assert!(found, "seed {seed}: the true hypothesis is not a leaf");
    }
}

#[test]
fn same_inputs_give_the_same_leaves_bit_for_bit() {
    let world = scenario::office(5, 4, 0.6, 0.5, 7);
    let walk = scenario::walk(&world, 120, 0.15, 9);
    let a = run(&walk, 120, options(0.15, Some(16.0), 1e-6, true)).hypotheses(None);
    let b = run(&walk, 120, options(0.15, Some(16.0), 1e-6, true)).hypotheses(None);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.map, y.map);
        assert_eq!(x.log_posterior.to_bits(), y.log_posterior.to_bits());
        assert_eq!((x.vertex, x.arrival_edge), (y.vertex, y.arrival_edge));
    }
}

#[test]
fn incremental_planarity_agrees_with_the_full_check() {
    let world = scenario::office(4, 3, 0.6, 0.5, 3);
    for seed in 0..3 {
        let walk = scenario::walk(&world, 12, 0.1, seed);
        for k in 1..=walk.steps.len() {
            let on = run(&walk, k, options(0.1, None, 0.0, true));
            let off = run(&walk, k, options(0.1, None, 0.0, false));
            let key =
                |h: &topo_slam_core::Hypothesis| (h.map.slots.clone(), h.vertex, h.arrival_edge);
            let mut planar: Vec<_> = off
                .hypotheses(None)
                .iter()
                .filter(|h| genus(&h.map.slots) == Ok(0))
                .map(key)
                .collect();
            let mut kept: Vec<_> = on.hypotheses(None).iter().map(key).collect();
            planar.sort();
            kept.sort();
            assert_eq!(kept, planar, "seed {seed}, step {k}");
        }
    }
}

#[test]
fn the_live_tree_has_fewer_than_two_nodes_per_leaf() {
    let world = scenario::office(5, 4, 0.6, 0.5, 7);
    let walk = scenario::walk(&world, 200, 0.2, 4);
    let mut t = Tracker::new(
        walk.initial_degree,
        &[walk.z_v0],
        options(0.2, Some(16.0), 1e-6, true),
    )
    .unwrap();
    for &(u, d, ze, zv) in &walk.steps {
        t.step(u, d, &[ze], &[zv]).unwrap();
    }
    // Every step ends by folding single-child chains.
    assert!(
        t.num_nodes() < 2 * t.num_leaves(),
        "{} nodes for {} leaves",
        t.num_nodes(),
        t.num_leaves()
    );
}

/// `held_bytes` counts, beyond the tree, at least the measurements the tracker was given
/// and its leaves with their log-posteriors; the tree's live bytes fit in what it allocated.
#[test]
fn memory_counts_what_the_tracker_holds() {
    let world = scenario::office(5, 4, 0.6, 0.5, 7);
    let walk = scenario::walk(&world, 60, 0.2, 4);
    let t = run(&walk, 60, options(0.2, Some(16.0), 1e-6, true));
    let m = t.memory();
    // Per step: `u` (8 bytes), the degree (4) and one edge and one vertex value (8 each).
    let history = 60 * (8 + 4 + 8 + 8);
    let leaves = t.num_leaves() * (4 + 8);
    assert!(m.live_bytes <= m.allocated_bytes, "{m:?}");
    assert!(
        m.held_bytes >= m.allocated_bytes + history + leaves,
        "{m:?} for {history} bytes of history and {leaves} of leaves"
    );
}

#[test]
fn an_interrupted_step_or_run_changes_nothing() {
    // The exhaustive tree of a walk, grown until a step is wide enough to ask its check.
    let world = scenario::office(5, 4, 0.6, 0.5, 7);
    let walk = scenario::walk(&world, 60, 0.1, 2);
    let opts = options(0.1, None, 0.0, false);
    let mut t = Tracker::new(walk.initial_degree, &[walk.z_v0], opts.clone()).unwrap();
    while t.num_leaves() < 512 {
        let (u, d, ze, zv) = walk.steps[t.k()];
        t.step(u, d, &[ze], &[zv]).unwrap();
    }
    let k = t.k();
    let before = t.hypotheses(None);
    let (u, d, ze, zv) = walk.steps[k];
    let err = t
        .step_interruptible(u, d, &[ze], &[zv], &mut || true)
        .unwrap_err();
    assert_eq!(err, topo_slam_core::Error::Interrupted { step: k + 1 });
    let rest = &walk.steps[k..k + 3];
    let us: Vec<i64> = rest.iter().map(|s| s.0).collect();
    let ds: Vec<i64> = rest.iter().map(|s| s.1).collect();
    let zes: Vec<f64> = rest.iter().map(|s| s.2).collect();
    let zvs: Vec<f64> = rest.iter().map(|s| s.3).collect();
    let mut reports = Vec::new();
    let err = t
        .run(&us, &ds, &zes, &zvs, &mut || true, &mut reports)
        .unwrap_err();
    assert_eq!(err, topo_slam_core::Error::Interrupted { step: k + 1 });
    assert!(reports.is_empty());
    assert_eq!(t.k(), k);
    assert_eq!(t.hypotheses(None), before);
    // And it steps on as if nothing had happened.
    let straight = run(&walk, k + 3, opts);
    t.run(&us, &ds, &zes, &zvs, &mut || false, &mut reports)
        .unwrap();
    assert_eq!(reports.len(), 3);
    assert_eq!(t.hypotheses(None), straight.hypotheses(None));
}

#[test]
fn posteriors_stay_normalised_at_extreme_log_likelihoods() {
    // Found by the fuzzer: a variance of 2e-308 makes every log-likelihood about -1e308,
    // where `x - (max + log sum)` loses the log sum and four equal leaves summed to 4.
    let opts = Options {
        gate: None,
        posterior_threshold: 0.0,
        degree_test: false,
        allow_self_loops: true,
        planarity: false,
        ..Options::new(
            Noise::isotropic("edge_noise", 2.2250738585072014e-308).unwrap(),
            Noise::matrix("vertex_noise", 1, &[0.890869140625]).unwrap(),
        )
    };
    let mut t = Tracker::new(4, &[1.0], opts).unwrap();
    t.step(0, 4, &[15.999755859375], &[15.999755859375])
        .unwrap();
    t.step(0, 4, &[15.996826171875], &[0.7529296875]).unwrap();
    let total: f64 = t
        .hypotheses(None)
        .iter()
        .map(|h| h.log_posterior.exp())
        .sum();
    assert!((total - 1.0).abs() < 1e-12, "posteriors sum to {total}");
}

/// The face test by hand (docs/model.md 8.14): from place A (3 slots) to a new place B (3
/// slots), then out of B's slot 1. Of the two closures onto A, the one onto A's slot 2 makes
/// the closed face `(B,1) -> (A,0)` of length 2 (no slot between A's 2 and 0, nor between
/// B's 0 and 1); onto A's slot 1 every new face keeps an open corner. So `min_face = 3`
/// drops exactly that child, `min_face = 2` none.
#[test]
fn the_face_test_drops_the_closure_that_closes_a_face_of_two() {
    for (min_face, leaves, dropped) in [(None, 3, 0), (Some(2), 3, 0), (Some(3), 2, 1)] {
        let opts = Options {
            min_face,
            ..options(0.1, None, 0.0, true)
        };
        let mut t = Tracker::new(3, &[1.0], opts).unwrap();
        t.step(0, 3, &[1.0], &[1.0]).unwrap();
        let r = t.step(1, 3, &[1.0], &[1.0]).unwrap();
        assert_eq!(
            (r.leaves, r.pruned_planarity),
            (leaves, dropped),
            "{min_face:?}"
        );
        let mut closures: Vec<u32> = t
            .hypotheses(None)
            .iter()
            .filter(|h| h.map.slots.len() == 2)
            .map(|h| h.map.slots[1][1].expect("B's slot 1 is explored").1)
            .collect();
        closures.sort_unstable();
        let want: &[u32] = if dropped == 1 { &[1] } else { &[1, 2] };
        assert_eq!(closures, want, "{min_face:?}");
    }
}

/// With revival, collapse and the limit on, every step leaves a tree that a checkpoint
/// accepts (every node but the leaves and the dormant branches has two live children or
/// more), and a tracker read back from it goes on as the one written.
#[test]
fn revival_runs_leave_trees_their_checkpoints_accept() {
    let world = scenario::office(5, 3, 0.6, 0.5, 1);
    let (mut revivals, mut steps) = (0, 0);
    for seed in 0..3 {
        let walk = scenario::walk(&world, 40, 0.15, seed);
        for (gate, tau, revival, collapse, max) in [
            (4.0, 1e-2, 16, Some(2.0), Some(30)),
            (2.0, 1e-1, 2, Some(0.5), None),
            (9.0, 1e-3, 4, None, Some(50)),
        ] {
            let opts = Options {
                gate: Some(gate),
                posterior_threshold: tau,
                revival: Some(revival),
                collapse,
                max_hypotheses: max,
                on_limit: OnLimit::KeepBest,
                ..options(0.1, None, 0.0, true)
            };
            let mut written = Tracker::new(walk.initial_degree, &[walk.z_v0], opts).unwrap();
            let mut read = written.clone();
            for &(u, d, ze, zv) in &walk.steps {
                let (Ok(report), Ok(again)) = (
                    written.step(u, d, &[ze], &[zv]),
                    read.step(u, d, &[ze], &[zv]),
                ) else {
                    break;
                };
                assert_eq!(report, again);
                revivals += report.revivals;
                steps += 1;
                read = Tracker::from_bytes(&read.to_bytes(), 1)
                    .expect("the tree after a step is one its checkpoint accepts");
            }
            let (a, b) = (written.hypotheses(None), read.hypotheses(None));
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(&b) {
                assert_eq!((&x.map, x.vertex), (&y.map, y.vertex));
                assert_eq!(x.log_posterior.to_bits(), y.log_posterior.to_bits());
            }
        }
    }
    assert!(
        revivals > 0 && steps > 100,
        "{revivals} revivals in {steps} steps"
    );
}
