//! The tracker's step on arbitrary options and inputs: it may refuse them, but it must never
//! panic, and what it accepts must leave normalised leaves whose maps are rotation systems.
//! The geometry options (odometry, layout, junction shape, heading) and their sensed inputs, the map
//! priors, bounded-mass pruning and the outlier mixture are fuzzed too.

#![no_main]

mod bytes;

use bytes::Bytes;
use libfuzzer_sys::fuzz_target;
use topo_slam_core::{
    Gaussian, Likelihood, NewPlace, Noise, OnLimit, Options, Prior, Sensed, Tracker,
};

fn noise(b: &mut Bytes, name: &'static str, dim: usize) -> Option<Noise> {
    match b.u8() % 3 {
        0 => Noise::isotropic(name, b.f64()).ok(),
        1 => Noise::diagonal(name, &(0..dim).map(|_| b.f64()).collect::<Vec<_>>()).ok(),
        _ => Noise::matrix(name, dim, &(0..dim * dim).map(|_| b.f64()).collect::<Vec<_>>()).ok(),
    }
}

/// Sensed inputs for a step: present or not, and arbitrary where present (the tracker must
/// refuse what no robot reports: a counter going back, angles not summing to a turn).
fn sensed<'a>(b: &mut Bytes, angles: &'a mut Vec<f64>, geometry: u8) -> Sensed<'a> {
    let odometry = (geometry & 1 != 0).then(|| [b.f64(), b.f64(), b.f64()]);
    let distance = (geometry & 2 != 0).then(|| b.f64());
    angles.clear();
    let junction_angles = if geometry & 4 != 0 {
        let n = 1 + b.u8() as usize % 5;
        if b.u8() % 2 == 0 {
            // Valid gaps: positive and summing to a full turn.
            let raw: Vec<f64> = (0..n).map(|_| 1.0 + f64::from(b.u8())).collect();
            let total: f64 = raw.iter().sum();
            angles.extend(raw.iter().map(|g| g / total * std::f64::consts::TAU));
        } else {
            angles.extend((0..n).map(|_| b.f64()));
        }
        Some(angles.as_slice())
    } else {
        None
    };
    Sensed {
        odometry,
        distance,
        junction_angles,
    }
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let (d_e, d_v) = (1 + b.u8() as usize % 2, 1 + b.u8() as usize % 2);
    let (Some(edge_noise), Some(vertex_noise)) = (noise(&mut b, "e", d_e), noise(&mut b, "v", d_v))
    else {
        return;
    };
    let flags = b.u8();
    let options = Options {
        gate: (flags & 1 != 0).then(|| b.f64()),
        posterior_threshold: if flags & 2 != 0 { b.f64() } else { 0.0 },
        degree_test: flags & 4 != 0,
        allow_self_loops: flags & 8 != 0,
        planarity: flags & 16 != 0,
        // Bound the tree so that a case stays small.
        max_hypotheses: Some(1 + b.u8() as usize * 8),
        on_limit: if flags & 32 != 0 { OnLimit::Raise } else { OnLimit::KeepBest },
        p_slip: if flags & 64 != 0 { b.f64() } else { 0.0 },
        likelihood: if flags & 128 != 0 {
            let mut prior = |dim: usize, name| {
                let mean = (0..dim).map(|_| b.f64()).collect();
                (b.u8() % 2 == 0)
                    .then(|| noise(&mut b, name, dim).map(|covariance| Gaussian { mean, covariance }))
                    .flatten()
            };
            let edge_prior = prior(d_e, "ep");
            let vertex_prior = prior(d_v, "vp");
            Likelihood::Predictive { edge_prior, vertex_prior }
        } else {
            Likelihood::Paper
        },
        revival: match b.u8() % 3 {
            0 => None,
            n => Some(usize::from(n) * 3),
        },
        collapse: (flags & 64 != 0).then(|| b.f64()),
        threads: 1 + b.u8() as usize % 2,
        ..Options::new(edge_noise, vertex_noise)
    };
    let more = b.u8();
    let options = Options {
        prior: match more % 4 {
            0 => Prior::Bic,
            1 => Prior::None,
            2 => Prior::Arrival { new_place: NewPlace::Fixed(b.f64()) },
            _ => Prior::Arrival { new_place: NewPlace::Learned { a: b.f64(), b: b.f64() } },
        },
        prune_mass: if more & 4 != 0 { b.f64() } else { 0.0 },
        outlier_rate: if more & 8 != 0 { b.f64() } else { 0.0 },
        outlier_scale: if more & 16 != 0 { b.f64() } else { 10.0 },
        odometry_drift: (more & 32 != 0).then(|| (b.f64(), b.f64())),
        layout_radius: (more & 64 != 0).then(|| b.f64()),
        junction_sd: (more & 128 != 0).then(|| b.f64()),
        heading: b.u8() % 2 == 0,
        ..options
    };
    // Which sensed inputs every call carries: mostly what the options read, sometimes not.
    let geometry = if b.u8() % 4 == 0 {
        b.u8()
    } else {
        (u8::from(more & 32 != 0) * 3) | (u8::from(more & 128 != 0) * 4)
    };
    let degree0 = i64::from(b.u8() % 7) - 1;
    let z_v0: Vec<f64> = (0..d_v).map(|_| b.f64()).collect();
    let mut angles = Vec::new();
    let start = sensed(&mut b, &mut angles, geometry);
    let Ok(mut t) = Tracker::with_start(degree0, &z_v0, &start, options) else {
        return;
    };
    for _ in 0..40 {
        if b.is_empty() {
            break;
        }
        let u = if b.u8() % 4 == 0 { b.i64() } else { i64::from(b.u8() % 5) };
        // Out-of-range degrees test the refusals; in-range ones stay small: a place of
        // degree d gives each leaf up to d closures, and a case must stay quick.
        let degree = if b.u8() % 8 == 0 { b.i64() % 256 } else { 1 + i64::from(b.u8() % 4) };
        let z_e: Vec<f64> = (0..d_e).map(|_| b.f64()).collect();
        let z_v: Vec<f64> = (0..d_v).map(|_| b.f64()).collect();
        let input = sensed(&mut b, &mut angles, geometry);
        if t.step_sensed(u, degree, &z_e, &z_v, &input, &mut || false).is_err() {
            continue;
        }
        let leaves = t.hypotheses(None);
        assert_eq!(leaves.len(), t.num_leaves());
        let total: f64 = leaves.iter().map(|h| h.log_posterior.exp()).sum();
        assert!((total - 1.0).abs() < 1e-6 || !total.is_finite(), "posteriors sum to {total}");
        for h in &leaves {
            assert!(topo_slam_core::planarity::genus(&h.map.slots).is_ok());
        }
    }
});
