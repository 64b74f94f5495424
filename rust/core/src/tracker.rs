//! The tracker: per step, expand every leaf (Algorithm 1, MODEL.md section 3), score the
//! children (section 5) and prune them (section 4).

use crate::checkpoint::{self, Decoder, Encoder};
use crate::error::{Error, Result};
use crate::map::{Extent, Map, Snapshot, UNEXPLORED};
use crate::noise::Noise;
use crate::planarity::Faces;
use crate::scoring::log_normalise;
use crate::tree::{Change, ChildSpec, Memory, NodeId, Tree};

/// How many leaves a step expands between two questions to its interrupt check.
const INTERRUPT_EVERY: usize = 512;

/// Largest degree accepted for a vertex: corridors meeting at one place, not an allocation
/// request.
pub const MAX_DEGREE: i64 = 1 << 16;

/// Everything that configures a tracker; the defaults reproduce the paper.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    pub edge_noise: Noise,
    pub vertex_noise: Noise,
    /// `None` disables the gate (MODEL.md 4.2).
    pub gate: Option<f64>,
    /// `0` disables the posterior test (4.4).
    pub posterior_threshold: f64,
    pub degree_test: bool,
    pub allow_self_loops: bool,
    /// Edge-ordered planarity (4.3).
    pub planarity: bool,
    /// At most this many leaves after a step; `None` for no limit.
    pub max_hypotheses: Option<usize>,
    /// What a step that would exceed `max_hypotheses` does.
    pub on_limit: OnLimit,
}

/// What a step does when it would leave more than `max_hypotheses` leaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnLimit {
    /// Keep the most probable (ties in tree order), count the rest in
    /// `StepReport::pruned_limit` and renormalise.
    KeepBest,
    /// Fail with [`Error::LimitExceeded`], leaving the tracker as it was.
    Raise,
}

impl Options {
    /// The paper's tests with the given noise.
    pub fn new(edge_noise: Noise, vertex_noise: Noise) -> Self {
        Options {
            edge_noise,
            vertex_noise,
            gate: Some(16.0),
            posterior_threshold: 1e-6,
            degree_test: true,
            allow_self_loops: false,
            planarity: true,
            max_hypotheses: None,
            on_limit: OnLimit::KeepBest,
        }
    }

    fn validate(&self) -> Result<()> {
        if let Some(g) = self.gate {
            if g.is_nan() || g < 0.0 {
                return Err(Error::invalid(
                    "gate",
                    format!("must be a squared Mahalanobis distance >= 0 (16 is the paper's 4 sigma), or None to disable; got {g}"),
                ));
            }
        }
        if self.max_hypotheses == Some(0) {
            return Err(Error::invalid(
                "max_hypotheses",
                "must be >= 1 (or None for no limit)",
            ));
        }
        let t = self.posterior_threshold;
        if !(0.0..1.0).contains(&t) {
            return Err(Error::invalid(
                "posterior_threshold",
                format!("must be in [0, 1) (0 disables the test); got {t}"),
            ));
        }
        Ok(())
    }
}

/// What one step did: every count is of children, before and after each test.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepReport {
    /// The step number `k` this report is for (1 for the first step).
    pub step: usize,
    /// Children Algorithm 1 made, before any test.
    pub created: u64,
    pub pruned_degree: u64,
    pub pruned_gate: u64,
    pub pruned_planarity: u64,
    pub pruned_posterior: u64,
    /// Leaves cut by `max_hypotheses` (the least probable).
    pub pruned_limit: u64,
    /// Leaves after the step.
    pub leaves: u64,
}

/// A leaf with its whole map materialised.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    pub vertex: u32,
    pub arrival_edge: u32,
    pub log_likelihood: f64,
    pub log_posterior: f64,
    pub map: Snapshot,
}

/// Measurements of one step, validated.
struct Inputs<'a> {
    u: i64,
    degree: u32,
    z_e: &'a [f64],
    z_v: &'a [f64],
}

pub struct Tracker {
    options: Options,
    /// Fixed by the edge noise, or by the first step when the noise is a scalar.
    d_e: Option<usize>,
    d_v: usize,
    k: usize,
    tree: Tree,
    map: Map,
    /// Leaves in tree (Algorithm 1) order, with their normalised log-posteriors.
    leaves: Vec<NodeId>,
    log_post: Vec<f64>,
}

fn check_vector(name: &'static str, z: &[f64], dim: Option<usize>) -> Result<()> {
    if z.is_empty() {
        return Err(Error::invalid(
            name,
            "a measurement needs at least one component",
        ));
    }
    if let Some(d) = dim {
        if z.len() != d {
            return Err(Error::invalid(
                name,
                format!(
                    "has {} components but the tracker's measurements have {d}",
                    z.len()
                ),
            ));
        }
    }
    if let Some(bad) = z.iter().find(|x| !x.is_finite()) {
        return Err(Error::invalid(name, format!("must be finite, got {bad}")));
    }
    Ok(())
}

fn check_degree(name: &'static str, degree: i64) -> Result<u32> {
    if !(1..=MAX_DEGREE).contains(&degree) {
        return Err(Error::invalid(
            name,
            format!("a degree counts the corridors leaving a place and must be in 1..={MAX_DEGREE}; got {degree}"),
        ));
    }
    Ok(degree as u32)
}

/// `mu + (z - mu) / count`, the running mean after the `count`-th measurement.
#[inline]
fn updated_mean(out: &mut [f64], mu: &[f64], z: &[f64], count: u32) {
    let c = f64::from(count);
    for ((o, m), x) in out.iter_mut().zip(mu).zip(z) {
        *o = m + (x - m) / c;
    }
}

impl Tracker {
    pub fn new(
        initial_degree: i64,
        initial_vertex_measurement: &[f64],
        options: Options,
    ) -> Result<Self> {
        let degree = check_degree("initial_degree", initial_degree)?;
        let z_v0 = initial_vertex_measurement;
        check_vector("initial_vertex_measurement", z_v0, None)?;
        if let Some(d) = options.vertex_noise.dim() {
            if d != z_v0.len() {
                return Err(Error::invalid(
                    "vertex_noise",
                    format!(
                        "is {d}x{d} but initial_vertex_measurement has {} components",
                        z_v0.len()
                    ),
                ));
            }
        }
        options.validate()?;
        let d_e = options.edge_noise.dim();
        let d_v = z_v0.len();
        let tree = Tree::new(degree, z_v0, d_e.unwrap_or(0));
        Ok(Tracker {
            leaves: vec![tree.root()],
            log_post: vec![0.0],
            tree,
            map: Map::new(d_e.unwrap_or(0), d_v),
            options,
            d_e,
            d_v,
            k: 0,
        })
    }

    pub fn options(&self) -> &Options {
        &self.options
    }
    /// Steps taken.
    pub fn k(&self) -> usize {
        self.k
    }
    pub fn num_leaves(&self) -> usize {
        self.leaves.len()
    }
    pub fn edge_dim(&self) -> Option<usize> {
        self.d_e
    }
    pub fn vertex_dim(&self) -> usize {
        self.d_v
    }
    /// Nodes alive in the tree: the leaves and their ancestors, single-child ones until the
    /// next traversal folds them.
    pub fn num_nodes(&self) -> usize {
        self.tree.num_nodes()
    }
    /// Memory the hypothesis tree holds.
    pub fn memory(&self) -> Memory {
        self.tree.memory()
    }

    /// Check one step's inputs without changing anything.
    pub fn check_step(&self, degree: i64, z_e: &[f64], z_v: &[f64]) -> Result<()> {
        check_degree("degree", degree)?;
        check_vector("edge_measurement", z_e, self.d_e)?;
        check_vector("vertex_measurement", z_v, Some(self.d_v))
    }

    /// One step of the filter. On error nothing changes.
    pub fn step(&mut self, u: i64, degree: i64, z_e: &[f64], z_v: &[f64]) -> Result<StepReport> {
        self.step_interruptible(u, degree, z_e, z_v, &mut || false)
    }

    /// [`Tracker::step`] that asks `interrupted` now and then while it expands; when it
    /// says yes the step is abandoned with [`Error::Interrupted`] and nothing changes.
    pub fn step_interruptible(
        &mut self,
        u: i64,
        degree: i64,
        z_e: &[f64],
        z_v: &[f64],
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        self.check_step(degree, z_e, z_v)?;
        let fixing_dim = self.d_e.is_none();
        if fixing_dim {
            self.d_e = Some(z_e.len());
            self.tree.set_edge_dim(z_e.len());
            self.map = Map::new(z_e.len(), self.d_v);
        }
        let inputs = Inputs {
            u,
            degree: degree as u32,
            z_e,
            z_v,
        };
        let result = self.expand_and_prune(&inputs, interrupted);
        if result.is_err() && fixing_dim {
            self.d_e = None;
            self.tree.set_edge_dim(0);
            self.map = Map::new(0, self.d_v);
        }
        result
    }

    fn expand_and_prune(
        &mut self,
        inputs: &Inputs<'_>,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        let k = self.k + 1;
        let mut report = StepReport {
            step: k,
            ..StepReport::default()
        };
        let tau = self.options.posterior_threshold;
        let mut brood = Brood::new(k, tau);
        let mut scratch = Scratch::new(self.d_e.unwrap_or(0), self.d_v);
        self.tree.reset_cursor(&mut self.map);
        for (i, &leaf) in self.leaves.iter().enumerate() {
            if i % INTERRUPT_EVERY == INTERRUPT_EVERY - 1 && interrupted() {
                self.tree.reset_cursor(&mut self.map);
                for &c in brood.children.iter().flatten() {
                    self.tree.release(c, false);
                }
                return Err(Error::Interrupted { step: k });
            }
            self.tree.goto_parent(&mut self.map, leaf);
            expand(
                &mut self.tree,
                &mut self.map,
                &self.options,
                leaf,
                inputs,
                &mut scratch,
                &mut report,
                &mut brood,
            );
        }
        self.tree.reset_cursor(&mut self.map);

        let lost = |reason: &str| Error::TrackingLost {
            step: k,
            reason: reason.to_string(),
        };
        if brood.scores.is_empty() {
            return Err(lost(
                "every child failed the degree, gate or planarity test",
            ));
        }
        // Posterior (MODEL.md 5): log L - N log k, normalised over every child that passed
        // tests 1-3, including those already known to fail test 4.
        let Some(normalised) = log_normalise(&brood.scores) else {
            self.discard(&brood);
            return Err(lost("every hypothesis has zero likelihood"));
        };
        let ln_tau = brood.ln_tau;
        let mut leaves = Vec::with_capacity(brood.scores.len());
        let mut posts = Vec::with_capacity(brood.scores.len());
        for (&c, &p) in brood.children.iter().zip(&normalised) {
            if let Some(c) = c {
                if p >= ln_tau {
                    leaves.push(c);
                    posts.push(p);
                }
            }
        }
        report.pruned_posterior = (brood.scores.len() - leaves.len()) as u64;
        if leaves.is_empty() {
            self.discard(&brood);
            return Err(lost("the posterior test removed every hypothesis"));
        }
        let mut cut = Vec::new();
        if let Some(max) = self.options.max_hypotheses.filter(|&m| leaves.len() > m) {
            if self.options.on_limit == OnLimit::Raise {
                self.discard(&brood);
                return Err(Error::LimitExceeded {
                    step: k,
                    leaves: leaves.len(),
                    max,
                });
            }
            (leaves, posts, cut) = keep_best(leaves, posts, max);
            report.pruned_limit = cut.len() as u64;
        }

        // Commit: nothing below can fail.
        for (&c, &p) in brood.children.iter().zip(&normalised) {
            if let Some(c) = c {
                if p < ln_tau {
                    self.tree.release(c, false);
                }
            }
        }
        for c in cut {
            self.tree.release(c, false);
        }
        if report.pruned_posterior + report.pruned_limit > 0 {
            posts = log_normalise(&posts).expect("the best survivor has a finite log");
        }
        for &old in &self.leaves {
            if self.tree.node(old).live_children() == 0 {
                self.tree.release(old, true);
            }
        }
        report.leaves = leaves.len() as u64;
        self.leaves = leaves;
        self.log_post = posts;
        self.k = k;
        Ok(report)
    }

    /// Take back the children of a failed step.
    fn discard(&mut self, brood: &Brood) {
        for &c in brood.children.iter().flatten() {
            self.tree.release(c, false);
        }
    }

    /// Leaf indices, most probable first; ties keep tree (Algorithm 1) order.
    pub fn ranking(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.leaves.len()).collect();
        order.sort_by(|&a, &b| self.log_post[b].total_cmp(&self.log_post[a]));
        order
    }

    /// The `top` most probable leaves (all when `None`) with their maps, most probable first.
    pub fn hypotheses(&mut self, top: Option<usize>) -> Vec<Hypothesis> {
        let order = self.ranking();
        let n = top.unwrap_or(order.len()).min(order.len());
        let mut chosen: Vec<(usize, usize)> = order[..n]
            .iter()
            .enumerate()
            .map(|(r, &i)| (i, r))
            .collect();
        // Visit in tree order so that positioning costs the tree's size once.
        chosen.sort_unstable();
        let mut out: Vec<Option<Hypothesis>> = (0..n).map(|_| None).collect();
        self.tree.reset_cursor(&mut self.map);
        for (i, rank) in chosen {
            let leaf = self.leaves[i];
            self.tree.goto_parent(&mut self.map, leaf);
            self.tree.apply_leaf(&mut self.map, leaf);
            let node = self.tree.node(leaf);
            out[rank] = Some(Hypothesis {
                vertex: node.vertex,
                arrival_edge: node.arrival,
                log_likelihood: node.log_lik,
                log_posterior: self.log_post[i],
                map: self.map.snapshot(),
            });
        }
        self.tree.reset_cursor(&mut self.map);
        out.into_iter()
            .map(|h| h.expect("every rank is filled"))
            .collect()
    }
}

/// Split leaves (tree order) into the `max` most probable, still in tree order, and the
/// rest. Ties rank in tree order.
fn keep_best(
    leaves: Vec<NodeId>,
    posts: Vec<f64>,
    max: usize,
) -> (Vec<NodeId>, Vec<f64>, Vec<NodeId>) {
    let mut order: Vec<usize> = (0..leaves.len()).collect();
    order.sort_by(|&a, &b| posts[b].total_cmp(&posts[a]));
    let mut keep = vec![false; leaves.len()];
    for &i in &order[..max] {
        keep[i] = true;
    }
    let (mut kept, mut kept_posts, mut cut) = (Vec::new(), Vec::new(), Vec::new());
    for (i, (c, p)) in leaves.into_iter().zip(posts).enumerate() {
        if keep[i] {
            kept.push(c);
            kept_posts.push(p);
        } else {
            cut.push(c);
        }
    }
    (kept, kept_posts, cut)
}

/// The children of one step that passed tests 1-3, in tree order, with their unnormalised
/// log-posteriors. A child certain to fail the posterior test is scored but never built:
/// the normaliser is at least `exp(best)`, so `score - best < log tau` already fails it.
struct Brood {
    children: Vec<Option<NodeId>>,
    scores: Vec<f64>,
    best: f64,
    ln_k: f64,
    ln_tau: f64,
}

impl Brood {
    fn new(k: usize, tau: f64) -> Self {
        Brood {
            children: Vec::new(),
            scores: Vec::new(),
            best: f64::NEG_INFINITY,
            ln_k: (k as f64).ln(),
            ln_tau: if tau > 0.0 {
                tau.ln()
            } else {
                f64::NEG_INFINITY
            },
        }
    }

    /// Score a child; build it unless the posterior test is sure to drop it.
    fn offer(&mut self, tree: &mut Tree, parent: NodeId, spec: ChildSpec<'_>) {
        let score = spec.log_lik - f64::from(spec.extent.vertices) * self.ln_k;
        self.best = self.best.max(score);
        // With the test off, build everything: `-inf - -inf` is NaN, which compares false.
        let build = self.ln_tau == f64::NEG_INFINITY || score - self.best >= self.ln_tau;
        let child = build.then(|| tree.add_child(parent, spec));
        self.children.push(child);
        self.scores.push(score);
    }
}

/// Per-step buffers for the new means, so the expansion allocates nothing per child.
struct Scratch {
    edge_mean: Vec<f64>,
    vertex_mean: Vec<f64>,
    faces: Faces,
}

impl Scratch {
    fn new(d_e: usize, d_v: usize) -> Self {
        Scratch {
            edge_mean: vec![0.0; d_e],
            vertex_mean: vec![0.0; d_v],
            faces: Faces::default(),
        }
    }
}

/// Algorithm 1 for one leaf, with the degree, gate and planarity tests applied as children
/// are made.
#[allow(clippy::too_many_arguments)]
fn expand(
    tree: &mut Tree,
    map: &mut Map,
    opts: &Options,
    leaf: NodeId,
    inp: &Inputs<'_>,
    scratch: &mut Scratch,
    report: &mut StepReport,
    brood: &mut Brood,
) {
    let node = tree.node(leaf);
    let (v, alpha, ll, ext) = (node.vertex, node.arrival, node.log_lik, node.extent);
    let gated = |d2: f64| opts.gate.is_some_and(|g| d2 > g);

    // Look the departure up without writing the leaf into the map: most leaves only move.
    let view = tree.view(map, leaf);
    let here = view.vertex(v);
    let (deg_v, off_v) = (here.degree, here.offset);
    // Reduce `u` first: `alpha + u` could overflow for extreme offsets.
    let beta = ((i64::from(alpha) + inp.u.rem_euclid(i64::from(deg_v))) % i64::from(deg_v)) as u32;
    let s = off_v + beta;
    let (t, e) = view.slot(s);
    if t != UNEXPLORED {
        // Explored: one child, moved along the edge.
        report.created += 1;
        let w = view.owner(t);
        let there = view.vertex(w);
        if opts.degree_test && there.degree != inp.degree {
            report.pruned_degree += 1;
            return;
        }
        let edge = view.edge(e);
        let d2e = opts.edge_noise.d2(inp.z_e, edge.mean, edge.count);
        let d2v = opts.vertex_noise.d2(inp.z_v, there.mean, there.count);
        if gated(d2e) || gated(d2v) {
            report.pruned_gate += 1;
            return;
        }
        updated_mean(&mut scratch.edge_mean, edge.mean, inp.z_e, edge.count + 1);
        updated_mean(
            &mut scratch.vertex_mean,
            there.mean,
            inp.z_v,
            there.count + 1,
        );
        let arrival = t - there.offset;
        brood.offer(
            tree,
            leaf,
            ChildSpec {
                vertex: w,
                arrival,
                extent: ext,
                log_lik: ll - 0.5 * d2e - 0.5 * d2v,
                change: Change::Move { edge: e },
                edge_mean: &scratch.edge_mean,
                vertex_mean: &scratch.vertex_mean,
            },
        );
        return;
    }
    // Unexplored: a new vertex, then every loop closure onto an unexplored slot. Those need
    // the whole map.
    tree.apply_leaf(map, leaf);
    let map = &*map;
    let unexplored_v = (off_v..off_v + deg_v)
        .filter(|&a| map.twin(a) == UNEXPLORED)
        .count() as u64;
    let others_at_v = if opts.allow_self_loops {
        unexplored_v - 1
    } else {
        0
    };
    let candidates = u64::from(map.num_unexplored()) - unexplored_v + others_at_v;
    report.created += 1 + candidates;

    brood.offer(
        tree,
        leaf,
        ChildSpec {
            vertex: ext.vertices,
            arrival: 0,
            extent: Extent {
                vertices: ext.vertices + 1,
                edges: ext.edges + 1,
                slots: ext.slots + inp.degree,
            },
            log_lik: ll,
            change: Change::NewVertex {
                slot: s,
                degree: inp.degree,
            },
            edge_mean: inp.z_e,
            vertex_mean: inp.z_v,
        },
    );

    let closure_extent = Extent {
        edges: ext.edges + 1,
        ..ext
    };
    let mut tested = 0u64;
    // The departure corner's face, traced when the first closure needs it.
    let mut faces_ready = false;
    // No unexplored slot elsewhere: no closure, and no need to look at every vertex.
    let vertices = if candidates == 0 { 0 } else { ext.vertices };
    for x in 0..vertices {
        if x == v && !opts.allow_self_loops {
            continue;
        }
        let dx = map.degree(x);
        if opts.degree_test && dx != inp.degree {
            continue;
        }
        let off = map.offset(x);
        // The vertex's fit and new mean are shared by all its slots.
        let mut fit: Option<f64> = None;
        for sa in off..off + dx {
            if sa == s || map.twin(sa) != UNEXPLORED {
                continue;
            }
            tested += 1;
            let d2v = *fit.get_or_insert_with(|| {
                let vc = map.vertex_count(x);
                updated_mean(
                    &mut scratch.vertex_mean,
                    map.vertex_mean(x),
                    inp.z_v,
                    vc + 1,
                );
                opts.vertex_noise.d2(inp.z_v, map.vertex_mean(x), vc)
            });
            if gated(d2v) {
                report.pruned_gate += 1;
                continue;
            }
            if opts.planarity {
                if !faces_ready {
                    scratch.faces.mark_corner(map, s);
                    faces_ready = true;
                }
                if !scratch.faces.joinable(map, sa) {
                    report.pruned_planarity += 1;
                    continue;
                }
            }
            brood.offer(
                tree,
                leaf,
                ChildSpec {
                    vertex: x,
                    arrival: sa - off,
                    extent: closure_extent,
                    log_lik: ll - 0.5 * d2v,
                    change: Change::Closure { slot: s, twin: sa },
                    edge_mean: inp.z_e,
                    vertex_mean: &scratch.vertex_mean,
                },
            );
        }
    }
    report.pruned_degree += candidates - tested;
}

impl Tracker {
    /// Run whole sequences: `us` and `degrees` of length `K`, `z_e` and `z_v` row-major with
    /// `K` rows. Every row is checked before the first step, so a rejected call changes
    /// nothing. `interrupted` is asked between steps and now and then within them (see
    /// [`Tracker::step_interruptible`]). The report of every completed step is pushed to
    /// `reports` as it completes; on a lost track or an interrupt the tracker stays at the
    /// last completed step, and `reports` says how far it got.
    pub fn run(
        &mut self,
        us: &[i64],
        degrees: &[i64],
        z_e: &[f64],
        z_v: &[f64],
        interrupted: &mut dyn FnMut() -> bool,
        reports: &mut Vec<StepReport>,
    ) -> Result<()> {
        let k = us.len();
        if degrees.len() != k {
            return Err(Error::invalid(
                "degrees",
                format!(
                    "has {} entries but us has {k}; pass one per step",
                    degrees.len()
                ),
            ));
        }
        if k == 0 {
            if !z_e.is_empty() || !z_v.is_empty() {
                return Err(Error::invalid("us", "is empty but measurements were given"));
            }
            return Ok(());
        }
        for (name, len) in [
            ("edge_measurements", z_e.len()),
            ("vertex_measurements", z_v.len()),
        ] {
            if len % k != 0 || len == 0 {
                return Err(Error::invalid(
                    name,
                    format!("must have one row per step ({k} rows), got {len} values"),
                ));
            }
        }
        let (d_e, d_v) = (z_e.len() / k, z_v.len() / k);
        if let Some(d) = self.d_e.or(self.options.edge_noise.dim()) {
            if d != d_e {
                return Err(Error::invalid(
                    "edge_measurements",
                    format!(
                        "rows have {d_e} components but the tracker's edge measurements have {d}"
                    ),
                ));
            }
        }
        for i in 0..k {
            check_degree("degrees", degrees[i]).map_err(|e| at_row(e, i))?;
            check_vector("edge_measurements", &z_e[i * d_e..(i + 1) * d_e], Some(d_e))
                .map_err(|e| at_row(e, i))?;
            check_vector(
                "vertex_measurements",
                &z_v[i * d_v..(i + 1) * d_v],
                Some(self.d_v),
            )
            .map_err(|e| at_row(e, i))?;
        }
        reports.reserve(k);
        for i in 0..k {
            if interrupted() {
                return Err(Error::Interrupted { step: self.k + 1 });
            }
            let r = self.step_interruptible(
                us[i],
                degrees[i],
                &z_e[i * d_e..(i + 1) * d_e],
                &z_v[i * d_v..(i + 1) * d_v],
                interrupted,
            )?;
            reports.push(r);
        }
        Ok(())
    }
}

fn at_row(e: Error, row: usize) -> Error {
    match e {
        Error::InvalidArgument { name, message } => Error::InvalidArgument {
            name,
            message: format!("row {row} {message}"),
        },
        other => other,
    }
}

// Checkpoints (crate::checkpoint): options, dimensions, step count, tree, leaves.
impl Tracker {
    /// The whole tracker as bytes; [`Tracker::from_bytes`] gives it back.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Encoder::default();
        for noise in [&self.options.edge_noise, &self.options.vertex_noise] {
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
        out.u8(u8::from(self.options.gate.is_some()));
        out.f64(self.options.gate.unwrap_or(0.0));
        out.f64(self.options.posterior_threshold);
        out.u8(u8::from(self.options.degree_test)
            | u8::from(self.options.allow_self_loops) << 1
            | u8::from(self.options.planarity) << 2);
        out.u8(u8::from(self.options.max_hypotheses.is_some()));
        out.u64(self.options.max_hypotheses.unwrap_or(0) as u64);
        out.u8(match self.options.on_limit {
            OnLimit::KeepBest => 0,
            OnLimit::Raise => 1,
        });
        out.u32(self.d_e.map_or(u32::MAX, |d| d as u32));
        out.u32(self.d_v as u32);
        out.u64(self.k as u64);
        let order = self.tree.encode(&mut out);
        out.u32(self.leaves.len() as u32);
        for (leaf, &p) in self.leaves.iter().zip(&self.log_post) {
            out.u32(order[&leaf.index()]);
            out.f64(p);
        }
        checkpoint::seal(out.bytes)
    }

    /// A tracker from [`Tracker::to_bytes`]. A truncated, damaged or newer-version input
    /// is refused with an error naming `checkpoint`.
    pub fn from_bytes(bytes: &[u8]) -> Result<Tracker> {
        let payload = checkpoint::open(bytes)?;
        let mut input = Decoder::new(payload);
        let mut noises = Vec::new();
        for name in ["edge_noise", "vertex_noise"] {
            noises.push(
                match input.u8()? {
                    0 => Noise::isotropic(name, input.f64()?),
                    1 => {
                        let dim = input.count(0)?;
                        let m = input.f64s(dim.saturating_mul(dim))?;
                        Noise::matrix(name, dim, &m)
                    }
                    _ => return Err(input.fail("unknown noise kind")),
                }
                .map_err(|e| input.fail(&e.to_string()))?,
            );
        }
        let vertex_noise = noises.pop().expect("two noises");
        let edge_noise = noises.pop().expect("two noises");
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
        let options = Options {
            edge_noise,
            vertex_noise,
            gate,
            posterior_threshold,
            degree_test: flags & 1 != 0,
            allow_self_loops: flags & 2 != 0,
            planarity: flags & 4 != 0,
            max_hypotheses: has_max.then_some(max as usize),
            on_limit,
        };
        options.validate().map_err(|e| input.fail(&e.to_string()))?;
        let d_e = match input.u32()? {
            u32::MAX => None,
            d => Some(d as usize),
        };
        let d_v = input.u32()? as usize;
        let k = input.u64()? as usize;
        let dims_ok = d_v >= 1
            && d_e != Some(0)
            && options.vertex_noise.dim().is_none_or(|d| d == d_v)
            && options.edge_noise.dim().is_none_or(|d| Some(d) == d_e);
        if !dims_ok {
            return Err(input.fail("its measurement dimensions disagree with its noise"));
        }
        let (tree, ids) = Tree::decode(&mut input, d_v)?;
        if tree.d_e() != d_e.unwrap_or(0) {
            return Err(input.fail("its tree's edge dimension disagrees"));
        }
        let n = input.count(12)?;
        let mut leaves = Vec::with_capacity(n);
        let mut log_post = Vec::with_capacity(n);
        for _ in 0..n {
            let i = input.u32()? as usize;
            let leaf = *ids
                .get(i)
                .ok_or_else(|| input.fail("a leaf is not a node"))?;
            leaves.push(leaf);
            log_post.push(input.f64()?);
        }
        input.finish()?;
        let childless = ids
            .iter()
            .filter(|&&id| tree.node(id).live_children() == 0)
            .count();
        let mut seen = std::collections::HashSet::new();
        let leaves_ok = !leaves.is_empty()
            && childless == leaves.len()
            && leaves
                .iter()
                .all(|&l| tree.node(l).live_children() == 0 && seen.insert(l.index()))
            && log_post
                .iter()
                .all(|p| p.is_finite() || *p == f64::NEG_INFINITY);
        if !leaves_ok {
            return Err(input.fail("its leaves are not the tree's leaves"));
        }
        let mut tracker = Tracker {
            map: Map::new(d_e.unwrap_or(0), d_v),
            options,
            d_e,
            d_v,
            k,
            tree,
            leaves,
            log_post,
        };
        tracker.check_maps().map_err(|what| input.fail(what))?;
        Ok(tracker)
    }

    /// Materialise every leaf and check that it is a map: twins in range and mutual, the
    /// state on the map, statistics sane. A file that passed its checksum but was not
    /// written by `to_bytes` could otherwise make later steps index outside the map.
    fn check_maps(&mut self) -> std::result::Result<(), &'static str> {
        let k = self.k;
        let all = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.hypotheses(None)))
            .map_err(|_| "its hypotheses do not form maps")?;
        for h in &all {
            let slots = &h.map.slots;
            let twins_ok = slots.iter().enumerate().all(|(x, row)| {
                !row.is_empty()
                    && row.iter().enumerate().all(|(s, t)| match *t {
                        None => true,
                        Some((w, b)) => slots
                            .get(w as usize)
                            .and_then(|r| r.get(b as usize))
                            .is_some_and(|back| {
                                *back == Some((x as u32, s as u32))
                                    && (w, b) != (x as u32, s as u32)
                            }),
                    })
            });
            let explored: usize = slots.iter().flatten().filter(|t| t.is_some()).count();
            let state_ok = slots.get(h.vertex as usize).is_some_and(|row| {
                (h.arrival_edge as usize) < row.len()
                    && (k == 0 || row[h.arrival_edge as usize].is_some())
            });
            let stats_ok = h
                .map
                .vertex_counts
                .iter()
                .chain(&h.map.edge_counts)
                .all(|&c| c >= 1)
                && h.map
                    .vertex_means
                    .iter()
                    .chain(&h.map.edge_means)
                    .all(|m| m.is_finite())
                && !h.log_likelihood.is_nan()
                && h.log_likelihood < f64::INFINITY;
            if !(twins_ok && explored == 2 * h.map.edges.len() && state_ok && stats_ok) {
                return Err("its hypotheses do not form maps");
            }
        }
        Ok(())
    }
}
