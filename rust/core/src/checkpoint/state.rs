//! The tracker in a checkpoint: options, dimensions, step count, tree, leaves, dormant
//! branches and measurement history, in that order.

use super::codec::{Decoder, Encoder};
use super::frame;
use super::nodes::{decode_tree, encode_tree};
use super::validate::{check_history, check_tips};
use crate::error::Result;
use crate::geometry::Track;
use crate::noise::Noise;
use crate::scoring::{dormant_rank, Gaussian, Likelihood, NewPlace, Prior};
use crate::tracker::{Dormant, History, OnLimit, Options, Tracker, Workers};
use crate::tree::NodeId;

impl Tracker {
    /// The whole tracker as bytes; [`Tracker::from_bytes`] gives it back.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Encoder::default();
        let o = &self.options;
        let geometric =
            o.odometry_drift.is_some() || o.layout_radius.is_some() || o.junction_sd.is_some();
        let version = if o.min_face.is_some() {
            frame::VERSION
        } else if o.heading {
            frame::HEADING_VERSION
        } else if geometric {
            frame::GEOMETRY_VERSION
        } else {
            frame::PLAIN_VERSION
        };
        encode_options(&mut out, o, version);
        out.u32(self.d_e.map_or(u32::MAX, |d| d as u32));
        out.u32(self.d_v as u32);
        out.u64(self.k as u64);
        let order = encode_tree(&self.tree, &mut out);
        out.u32(self.leaves.len() as u32);
        for (leaf, &p) in self.leaves.iter().zip(&self.log_post) {
            out.u32(order[&leaf.index()]);
            out.f64(p);
        }
        out.u32(self.dormant.len() as u32);
        for d in &self.dormant {
            out.u32(order[&d.node.index()]);
            out.u64(d.step as u64);
            out.f64(d.score);
        }
        encode_history(&mut out, &self.history);
        if version >= 4 {
            encode_track(&mut out, self.history.initial_degree, &self.history.track);
        }
        frame::seal_as(out.bytes, version)
    }

    /// A tracker from [`Tracker::to_bytes`]. A truncated, damaged or newer-version input
    /// is refused with an error naming `checkpoint`. Threads are not recorded: the
    /// tracker uses `threads` (0: one per core).
    pub fn from_bytes(bytes: &[u8], threads: usize) -> Result<Tracker> {
        let (payload, version) = frame::open(bytes)?;
        let mut input = Decoder::new(payload);
        let options = decode_options(&mut input, threads, version)?;
        let d_e = match input.u32()? {
            u32::MAX => None,
            d => Some(d as usize),
        };
        let d_v = input.u32()? as usize;
        let k = input.u64()? as usize;
        let dims_ok = d_v >= 1
            && d_e != Some(0)
            && options.vertex_dim_fits(d_v).is_ok()
            && options
                .edge_dim()
                .is_ok_and(|d| d.is_none_or(|d| Some(d) == d_e))
            && (k == 0 || d_e.is_some());
        if !dims_ok {
            return Err(input.fail("its measurement dimensions disagree with its noise"));
        }
        let width = crate::geometry::Layout::of(&options, d_v).width();
        let (tree, ids) = decode_tree(&mut input, width, version)?;
        if tree.d_e() != d_e.unwrap_or(0) {
            return Err(input.fail("its tree's edge dimension disagrees"));
        }
        let (leaves, log_post) = decode_leaves(&mut input, &ids)?;
        let dormant = decode_dormant(&mut input, &ids, k, options.revival)?;
        let d = d_e.unwrap_or(0);
        let mut history = decode_history(&mut input, k, d, d_v)?;
        if version >= 4 {
            (history.initial_degree, history.track) = decode_track(&mut input, &options, &history)?;
        }
        input.finish()?;
        check_history(&history).map_err(|what| input.fail(what))?;
        check_tips(&tree, &ids, &leaves, &log_post, &dormant).map_err(|what| input.fail(what))?;
        if options.fits_priors() {
            history.refit(d, d_v);
        }
        let tracker = Tracker {
            options,
            d_e,
            d_v,
            k,
            tree,
            leaves,
            log_post,
            dormant,
            history,
            workers: Workers::default(),
        };
        tracker.check_maps().map_err(|what| input.fail(what))?;
        Ok(tracker)
    }
}

fn encode_options(out: &mut Encoder, o: &Options, version: u32) {
    encode_noise(out, &o.edge_noise);
    encode_noise(out, &o.vertex_noise);
    out.u8(u8::from(o.gate.is_some()));
    out.f64(o.gate.unwrap_or(0.0));
    out.f64(o.posterior_threshold);
    out.u8(u8::from(o.degree_test)
        | u8::from(o.allow_self_loops) << 1
        | u8::from(o.planarity) << 2);
    out.u8(u8::from(o.max_hypotheses.is_some()));
    out.u64(o.max_hypotheses.unwrap_or(0) as u64);
    out.u8(match o.on_limit {
        OnLimit::KeepBest => 0,
        OnLimit::Raise => 1,
    });
    out.f64(o.p_slip);
    out.u8(match o.likelihood {
        Likelihood::Paper => 0,
        Likelihood::Predictive { .. } => 1,
    });
    encode_prior(out, o.edge_prior());
    encode_prior(out, o.vertex_prior());
    out.u8(u8::from(o.revival.is_some()));
    out.u64(o.revival.unwrap_or(0) as u64);
    out.u8(u8::from(o.collapse.is_some()));
    out.f64(o.collapse.unwrap_or(0.0));
    let (prior, new_place) = match o.prior {
        Prior::Bic => (0, NewPlace::default()),
        Prior::None => (1, NewPlace::default()),
        Prior::Arrival { new_place } => (2, new_place),
    };
    out.u8(prior);
    match new_place {
        NewPlace::Fixed(p) => {
            out.u8(0);
            out.f64(p);
            out.f64(0.0);
        }
        NewPlace::Learned { a, b } => {
            out.u8(1);
            out.f64(a);
            out.f64(b);
        }
    }
    out.f64(o.prune_mass);
    out.f64(o.outlier_rate);
    out.f64(o.outlier_scale);
    if version >= 4 {
        let (t, h) = o.odometry_drift.unwrap_or((0.0, 0.0));
        out.u8(u8::from(o.odometry_drift.is_some()));
        out.f64(t);
        out.f64(h);
        out.u8(u8::from(o.layout_radius.is_some()));
        out.f64(o.layout_radius.unwrap_or(0.0));
        out.u8(u8::from(o.junction_sd.is_some()));
        out.f64(o.junction_sd.unwrap_or(0.0));
    }
    if version >= 5 {
        out.u8(u8::from(o.heading));
    }
    if version >= 6 {
        out.u32(o.min_face.unwrap_or(0));
    }
}

/// An optional `f64` (version 4 on): `u8` present, `f64` value.
fn decode_optional(input: &mut Decoder<'_>) -> Result<Option<f64>> {
    let present = input.u8()? != 0;
    let value = input.f64()?;
    Ok(present.then_some(value))
}

/// Options from [`encode_options`], validated as [`crate::Tracker::new`] validates them.
fn decode_options(input: &mut Decoder<'_>, threads: usize, version: u32) -> Result<Options> {
    let edge_noise = decode_noise(input, "edge_noise")?;
    let vertex_noise = decode_noise(input, "vertex_noise")?;
    let has_gate = input.u8()? != 0;
    let gate = input.f64()?;
    let gate = has_gate.then_some(gate);
    let posterior_threshold = input.f64()?;
    let flags = input.u8()?;
    let has_max = input.u8()? != 0;
    let max = input.u64()?;
    let on_limit = match input.u8()? {
        0 => OnLimit::KeepBest,
        1 => OnLimit::Raise,
        _ => return Err(input.fail("unknown on_limit")),
    };
    let p_slip = input.f64()?;
    let predictive = match input.u8()? {
        0 => false,
        1 => true,
        _ => return Err(input.fail("unknown likelihood")),
    };
    let edge_prior = decode_prior(input, "edge_prior")?;
    let vertex_prior = decode_prior(input, "vertex_prior")?;
    let likelihood = if predictive {
        Likelihood::Predictive {
            edge_prior,
            vertex_prior,
        }
    } else if edge_prior.is_some() || vertex_prior.is_some() {
        return Err(input.fail("it has priors without the predictive likelihood"));
    } else {
        Likelihood::Paper
    };
    let has_revival = input.u8()? != 0;
    let revival = input.u64()?;
    let has_collapse = input.u8()? != 0;
    let collapse = input.f64()?;
    let paper = Options::new(edge_noise.clone(), vertex_noise.clone());
    let (prior, prune_mass, outlier_rate, outlier_scale) = if version >= 3 {
        let (prior, mass) = decode_prior_and_mass(input)?;
        (prior, mass, input.f64()?, input.f64()?)
    } else {
        (
            paper.prior,
            paper.prune_mass,
            paper.outlier_rate,
            paper.outlier_scale,
        )
    };
    let (odometry_drift, layout_radius, junction_sd) = if version >= 4 {
        let present = input.u8()? != 0;
        let drift = (input.f64()?, input.f64()?);
        (
            present.then_some(drift),
            decode_optional(input)?,
            decode_optional(input)?,
        )
    } else {
        (None, None, None)
    };
    let heading = version >= 5 && input.u8()? != 0;
    let min_face = if version >= 6 {
        Some(input.u32()?).filter(|&f| f != 0)
    } else {
        None
    };
    let options = Options {
        odometry_drift,
        layout_radius,
        junction_sd,
        heading,
        edge_noise,
        vertex_noise,
        gate,
        posterior_threshold,
        degree_test: flags & 1 != 0,
        allow_self_loops: flags & 2 != 0,
        planarity: flags & 4 != 0,
        min_face,
        max_hypotheses: has_max.then_some(max as usize),
        on_limit,
        p_slip,
        likelihood,
        revival: has_revival.then_some(revival as usize),
        collapse: has_collapse.then_some(collapse),
        prior,
        prune_mass,
        outlier_rate,
        outlier_scale,
        threads,
    };
    options.validate().map_err(|e| input.fail(&e.to_string()))?;
    Ok(options)
}

/// The map prior and bounded-mass pruning (version 3 on).
fn decode_prior_and_mass(input: &mut Decoder<'_>) -> Result<(Prior, f64)> {
    let prior = input.u8()?;
    let new_place = match input.u8()? {
        0 => NewPlace::Fixed(input.f64()?),
        1 => NewPlace::Learned {
            a: input.f64()?,
            b: input.f64()?,
        },
        _ => return Err(input.fail("unknown new_place")),
    };
    if matches!(new_place, NewPlace::Fixed(_)) {
        input.f64()?;
    }
    let prior = match prior {
        0 => Prior::Bic,
        1 => Prior::None,
        2 => Prior::Arrival { new_place },
        _ => return Err(input.fail("unknown prior")),
    };
    Ok((prior, input.f64()?))
}

fn encode_noise(out: &mut Encoder, noise: &Noise) {
    match noise {
        Noise::Isotropic { variance } => {
            out.u8(0);
            out.f64(*variance);
        }
        Noise::Full {
            dim, covariance, ..
        } => {
            out.u8(1);
            out.u32(*dim as u32);
            out.f64s(covariance);
        }
    }
}

fn decode_noise(input: &mut Decoder<'_>, name: &'static str) -> Result<Noise> {
    match input.u8()? {
        0 => Noise::isotropic(name, input.f64()?),
        1 => {
            let dim = input.count(0)?;
            let m = input.f64s(dim.saturating_mul(dim))?;
            Noise::matrix(name, dim, &m)
        }
        _ => return Err(input.fail("unknown noise kind")),
    }
    .map_err(|e| input.fail(&e.to_string()))
}

fn encode_prior(out: &mut Encoder, prior: Option<&Gaussian>) {
    out.u8(u8::from(prior.is_some()));
    if let Some(g) = prior {
        out.u32(g.mean.len() as u32);
        out.f64s(&g.mean);
        encode_noise(out, &g.covariance);
    }
}

fn decode_prior(input: &mut Decoder<'_>, name: &'static str) -> Result<Option<Gaussian>> {
    if input.u8()? == 0 {
        return Ok(None);
    }
    let d = input.count(8)?;
    let mean = input.f64s(d)?;
    let covariance = decode_noise(input, name)?;
    if d == 0 || covariance.dim().is_some_and(|c| c != d) || mean.iter().any(|m| !m.is_finite()) {
        return Err(input.fail("a prior's mean and covariance disagree"));
    }
    Ok(Some(Gaussian { mean, covariance }))
}

/// The node at the position a checkpoint gives.
fn node_at(input: &mut Decoder<'_>, ids: &[NodeId]) -> Result<NodeId> {
    let i = input.u32()? as usize;
    ids.get(i)
        .copied()
        .ok_or_else(|| input.fail("a leaf is not a node"))
}

fn decode_leaves(input: &mut Decoder<'_>, ids: &[NodeId]) -> Result<(Vec<NodeId>, Vec<f64>)> {
    let n = input.count(12)?;
    let mut leaves = Vec::with_capacity(n);
    let mut log_post = Vec::with_capacity(n);
    for _ in 0..n {
        leaves.push(node_at(input, ids)?);
        log_post.push(input.f64()?);
    }
    Ok((leaves, log_post))
}

fn decode_dormant(
    input: &mut Decoder<'_>,
    ids: &[NodeId],
    k: usize,
    budget: Option<usize>,
) -> Result<Vec<Dormant>> {
    let n = input.count(20)?;
    let mut dormant = Vec::with_capacity(n);
    for _ in 0..n {
        let node = node_at(input, ids)?;
        let step = input.u64()? as usize;
        let score = input.f64()?;
        if step == 0 || step > k || score.is_nan() {
            return Err(input.fail("a dormant branch is not from an earlier step"));
        }
        dormant.push(Dormant { node, step, score });
    }
    if dormant
        .windows(2)
        .any(|w| dormant_rank(w[0].score) < dormant_rank(w[1].score))
    {
        return Err(input.fail("its dormant branches are not best first"));
    }
    if dormant.len() > budget.unwrap_or(0) {
        return Err(input.fail("it keeps more dormant branches than its revival budget"));
    }
    Ok(dormant)
}

fn encode_history(out: &mut Encoder, h: &History) {
    out.f64s(&h.z_v0);
    out.u32(h.len() as u32);
    for (&u, &deg) in h.us.iter().zip(&h.degrees) {
        out.u64(u as u64);
        out.u32(deg);
    }
    out.f64s(&h.z_e);
    out.f64s(&h.z_v);
}

/// What the times sensed for odometry and junction shape (version 4 on): `u32` the initial
/// degree; with odometry, `f64` x, y, theta and distance per time `0..=k`; with junction
/// shape, every time's angles one after another.
fn encode_track(out: &mut Encoder, initial_degree: u32, track: &Track) {
    out.u32(initial_degree);
    for (pose, s) in track.poses.iter().zip(&track.distances) {
        out.f64s(pose);
        out.f64(*s);
    }
    out.f64s(&track.angles);
}

/// The track of [`encode_track`], checked as the steps checked it.
fn decode_track(
    input: &mut Decoder<'_>,
    options: &Options,
    history: &History,
) -> Result<(u32, Track)> {
    let initial_degree = input.u32()?;
    let mut degrees = vec![initial_degree];
    degrees.extend_from_slice(&history.degrees);
    let times = degrees.len();
    let (mut poses, mut distances) = (Vec::new(), Vec::new());
    if options.odometry_drift.is_some() {
        let values = input.f64s(times.saturating_mul(4))?;
        for row in values.chunks(4) {
            poses.push([row[0], row[1], row[2]]);
            distances.push(row[3]);
        }
    }
    let mut angles = Vec::new();
    if options.junction_sd.is_some() {
        let n = degrees.iter().map(|&d| d as usize).sum();
        angles = input.f64s(n)?;
    }
    let track = Track::rebuild(options, &degrees, &poses, &distances, &angles).map_err(|e| {
        input.fail(&format!(
            "its odometry or junction angles are not a robot's: {e}"
        ))
    })?;
    Ok((initial_degree, track))
}

/// The measurement rows of `k` steps (without the moments of fitted priors, which
/// [`History::refit`] rebuilds).
fn decode_history(input: &mut Decoder<'_>, k: usize, d_e: usize, d_v: usize) -> Result<History> {
    let mut history = History::new(&input.f64s(d_v)?, false);
    let steps = input.count(12)?;
    if steps != k {
        return Err(input.fail("its history does not cover its steps"));
    }
    for _ in 0..steps {
        history.us.push(input.u64()? as i64);
        history.degrees.push(input.u32()?);
    }
    history.z_e = input.f64s(steps * d_e)?;
    history.z_v = input.f64s(steps * d_v)?;
    Ok(history)
}
