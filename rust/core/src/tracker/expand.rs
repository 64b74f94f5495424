//! Algorithm 1's expansion (MODEL.md section 3): every leaf's children by its departures,
//! moves along explored edges and, by an unexplored slot, a new vertex and every loop
//! closure, tested for degree, gate and planarity as they are made.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, OnceLock};
use std::time::Duration;

use super::{Inputs, StepReport, Tracker};
use crate::error::{Error, Result};
use crate::map::{Extent, UNEXPLORED};
use crate::options::Options;
use crate::planarity::Faces;
use crate::scoring::StepModel;
use crate::tree::{Change, ChildSpec, Cursor, NodeId, Tree, View};

/// How many leaves an expansion handles between two looks at its interrupt flag.
const INTERRUPT_EVERY: usize = 512;

/// Steps with fewer leaves than this are expanded on the calling thread.
const PARALLEL_MIN_LEAVES: usize = 8192;

/// What a tracker shards with but is not its state: the thread pool and the buffers of the
/// expansion's shards. A clone shares the pool and starts with fresh buffers.
#[derive(Default)]
pub(crate) struct Workers {
    pub(super) pool: OnceLock<Arc<rayon::ThreadPool>>,
    pub(super) shards: Vec<Shard>,
}

impl Clone for Workers {
    fn clone(&self) -> Self {
        Workers {
            pool: self.pool.clone(),
            shards: Vec::new(),
        }
    }
}

/// A child that passed tests 1-3 (or, for revival, a dropped one), not yet in the tree.
pub(super) struct Child {
    pub(super) spec: ChildSpec,
    pub(super) score: f64,
    /// Position in the step's child order: leaf index, then order within the leaf.
    pub(super) pos: u64,
}

/// The children of one shard of leaves, in tree order.
pub(super) struct ChildBatch {
    /// Children built for the posterior test, with their new means (`stride` each).
    pub(super) children: Vec<Child>,
    pub(super) means: Vec<f64>,
    /// The score of every child that passed tests 1-3, built or not.
    pub(super) scores: Vec<f64>,
    /// Revival candidates that are not children: gated children that pass the certain tests,
    /// and children certain to fail the posterior test. The best `revival` are enough.
    pub(super) spare: Vec<(Child, Vec<f64>)>,
    pub(super) report: StepReport,
    pub(super) best: f64,
}

impl ChildBatch {
    fn clear(&mut self) {
        self.children.clear();
        self.means.clear();
        self.scores.clear();
        self.spare.clear();
        self.report = StepReport::default();
        self.best = f64::NEG_INFINITY;
    }
}

/// A contiguous run of leaves with what expanding it needs, kept from step to step so that large steps reuse their
/// buffers rather than fault in fresh memory.
pub(super) struct Shard {
    cursor: Cursor,
    scratch: Scratch,
    pub(super) batch: ChildBatch,
}

impl Shard {
    fn new(tree: &Tree, d_e: usize, d_v: usize) -> Self {
        Shard {
            cursor: Cursor::new(tree),
            scratch: Scratch::new(d_e, d_v),
            batch: ChildBatch {
                children: Vec::new(),
                means: Vec::new(),
                scores: Vec::new(),
                spare: Vec::new(),
                report: StepReport::default(),
                best: f64::NEG_INFINITY,
            },
        }
    }
}

/// Per-shard buffers for the new means, so the expansion allocates nothing per child.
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

/// One step's expansion: what every shard reads; shared by every thread.
struct Expansion<'a> {
    tree: &'a Tree,
    options: &'a Options,
    model: &'a StepModel,
    inputs: &'a Inputs<'a>,
    leaves: &'a [NodeId],
}

impl Expansion<'_> {
    /// Expand `range` of the leaves into `shard.batch`; false when `stop` said so.
    fn expand_shard(
        &self,
        shard: &mut Shard,
        range: std::ops::Range<usize>,
        stop: &mut dyn FnMut() -> bool,
    ) -> bool {
        let Shard {
            cursor,
            scratch,
            batch,
        } = shard;
        batch.clear();
        cursor.reset(self.tree);
        for (n, i) in range.enumerate() {
            if n % INTERRUPT_EVERY == INTERRUPT_EVERY - 1 && stop() {
                return false;
            }
            let leaf = self.leaves[i];
            cursor.goto_parent(self.tree, leaf);
            let mut sink = Sink {
                batch,
                expansion: self,
                parent: leaf,
                pos: (i as u64) << 32,
            };
            expand(self, cursor, leaf, scratch, &mut sink);
        }
        true
    }
}

impl Tracker {
    /// Expand every leaf: on this thread for small steps, else in contiguous shards of
    /// leaves on the thread pool while this thread watches `interrupted`.
    pub(super) fn expand_all(
        &self,
        shards: &mut Vec<Shard>,
        model: &StepModel,
        inputs: &Inputs<'_>,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<()> {
        let k = self.k + 1;
        let n = self.leaves.len();
        let threads = self.threads();
        let expansion = Expansion {
            tree: &self.tree,
            options: &self.options,
            model,
            inputs,
            leaves: &self.leaves,
        };
        let count = if threads <= 1 || n < PARALLEL_MIN_LEAVES {
            1
        } else {
            (threads * 4).min(n / (PARALLEL_MIN_LEAVES / 4))
        };
        shards.truncate(count);
        while shards.len() < count {
            shards.push(Shard::new(&self.tree, inputs.z_e.len(), self.d_v));
        }
        let bounds = |r: usize| r * n / count..(r + 1) * n / count;
        if count == 1 {
            let mut check = || interrupted();
            return expansion
                .expand_shard(&mut shards[0], bounds(0), &mut check)
                .then_some(())
                .ok_or(Error::Interrupted { step: k });
        }
        let stop = AtomicBool::new(false);
        let pool = self.workers.pool.get_or_init(|| {
            Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("a thread pool can be built"),
            )
        });
        let (tx, rx) = mpsc::channel();
        let (expansion, stop) = (&expansion, &stop);
        // The pool works while this thread watches `interrupted`, which may only be asked
        // here (it may need the caller's thread, as Python's signal check does).
        let done = std::thread::scope(|s| {
            s.spawn(move || {
                use rayon::prelude::*;
                let done = pool.install(|| {
                    shards.par_iter_mut().enumerate().all(|(r, shard)| {
                        let mut check = || stop.load(Ordering::Relaxed);
                        expansion.expand_shard(shard, bounds(r), &mut check)
                    })
                });
                // The receiver waits for this; it cannot be gone.
                let _ = tx.send(done);
            });
            loop {
                match rx.recv_timeout(Duration::from_millis(20)) {
                    Ok(done) => break done,
                    Err(mpsc::RecvTimeoutError::Disconnected) => {
                        panic!("an expansion thread stopped without its result")
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => {
                        if !stop.load(Ordering::Relaxed) && interrupted() {
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                }
            }
        });
        done.then_some(()).ok_or(Error::Interrupted { step: k })
    }
}

/// Where one leaf's children go.
struct Sink<'b, 'a> {
    batch: &'b mut ChildBatch,
    expansion: &'b Expansion<'a>,
    parent: NodeId,
    pos: u64,
}

impl Sink<'_, '_> {
    fn score(&self, log_lik: f64, extent: Extent) -> f64 {
        self.expansion.model.score(log_lik, extent)
    }

    fn spec(
        &self,
        vertex: u32,
        arrival: u32,
        extent: Extent,
        log_lik: f64,
        change: Change,
    ) -> ChildSpec {
        ChildSpec {
            parent: self.parent,
            vertex,
            arrival,
            extent,
            log_lik,
            change,
        }
    }

    /// A child that passed tests 1-3: score it; build it unless the posterior test is sure
    /// to drop it (the normaliser is at least `exp(best)`, so `score - best < log tau`
    /// already fails it).
    fn passed(&mut self, spec: ChildSpec, em: &[f64], vm: &[f64]) {
        let pos = self.next_pos();
        let score = self.score(spec.log_lik, spec.extent);
        let b = &mut *self.batch;
        b.best = b.best.max(score);
        b.scores.push(score);
        let ln_tau = self.expansion.model.ln_tau;
        // With the test off, build everything: `-inf - -inf` is NaN, which compares false.
        if ln_tau == f64::NEG_INFINITY || score - b.best >= ln_tau {
            b.children.push(Child { spec, score, pos });
            b.means.extend_from_slice(em);
            b.means.extend_from_slice(vm);
        } else {
            self.spare(Child { spec, score, pos }, em, vm);
        }
    }

    /// A child the gate dropped that the certain tests keep: a revival candidate.
    fn gated(&mut self, spec: ChildSpec, em: &[f64], vm: &[f64]) {
        let pos = self.next_pos();
        let score = self.score(spec.log_lik, spec.extent);
        self.spare(Child { spec, score, pos }, em, vm);
    }

    fn spare(&mut self, child: Child, em: &[f64], vm: &[f64]) {
        let Some(budget) = self.expansion.options.revival else {
            return;
        };
        let spare = &mut self.batch.spare;
        spare.push((child, [em, vm].concat()));
        if spare.len() >= budget.saturating_mul(2) {
            // The best `budget` of a shard hold every one of it the dormant set could keep.
            spare.sort_by(|a, b| b.0.score.total_cmp(&a.0.score).then(a.0.pos.cmp(&b.0.pos)));
            spare.truncate(budget);
            spare.sort_by_key(|(k, _)| k.pos);
        }
    }

    /// A child that was enumerated (whatever its fate), for the child order.
    fn skip(&mut self) {
        self.pos += 1;
    }

    fn next_pos(&mut self) -> u64 {
        let p = self.pos;
        self.pos += 1;
        p
    }
}

/// Algorithm 1 for one leaf and each of its departures, with the degree, gate and
/// planarity tests applied as children are made.
fn expand(
    expansion: &Expansion<'_>,
    cursor: &mut Cursor,
    leaf: NodeId,
    scratch: &mut Scratch,
    sink: &mut Sink<'_, '_>,
) {
    let (opts, model, inp) = (expansion.options, expansion.model, expansion.inputs);
    let node = expansion.tree.node(leaf);
    let (v, alpha, ll, ext) = (node.vertex, node.arrival, node.log_lik, node.extent);

    // The departures, distinct slots with their log-probabilities. Most leaves only move:
    // look the departures up without writing the leaf into the map.
    let mut departures: [(u32, f64); 3] = [(0, 0.0); 3];
    let mut n_dep = 0;
    let view = cursor.view(expansion.tree, leaf);
    let here = view.vertex(v);
    let (deg_v, off_v) = (here.degree, here.offset);
    let d = i64::from(deg_v);
    // Reduce `u` first: `alpha + u` could overflow for extreme offsets.
    let beta = (i64::from(alpha) + inp.u.rem_euclid(d)) % d;
    let mut all_explored = true;
    let p = opts.p_slip;
    for &(shift, ln_p) in &model.departures {
        if shift != 0 && (p == 0.0 || deg_v == 1 || (deg_v == 2 && shift == -1)) {
            continue;
        }
        // With two slots, both neighbours are the other slot: it takes both halves. With
        // one, there is nowhere else to go.
        let ln_p = match (deg_v, shift) {
            (1, _) => 0.0,
            (2, 1) => p.ln(),
            _ => ln_p,
        };
        let b = (beta + shift).rem_euclid(d) as u32;
        departures[n_dep] = (off_v + b, ln_p);
        n_dep += 1;
        all_explored &= view.slot(off_v + b).0 != UNEXPLORED;
    }
    let departures = &departures[..n_dep];
    let base = (ll, ext);
    if all_explored {
        for &(s, ln_p) in departures {
            moved(expansion, &view, s, ln_p, base, scratch, sink);
        }
        return;
    }
    // An unexplored departure needs the whole map.
    cursor.apply_leaf(expansion.tree, leaf);
    for &(s, ln_p) in departures {
        let view = cursor.plain_view();
        if view.slot(s).0 != UNEXPLORED {
            moved(expansion, &view, s, ln_p, base, scratch, sink);
            continue;
        }
        let at = Departure {
            v,
            degree: deg_v,
            offset: off_v,
            slot: s,
            log_lik: ll,
            ln_p,
            extent: ext,
        };
        closures(expansion, cursor, &at, scratch, sink);
    }
}

/// The one child of a departure by the explored global slot `s`: moved along its edge.
fn moved(
    expansion: &Expansion<'_>,
    view: &View<'_>,
    s: u32,
    ln_p: f64,
    (ll, ext): (f64, Extent),
    scratch: &mut Scratch,
    sink: &mut Sink<'_, '_>,
) {
    let (opts, model, inp) = (expansion.options, expansion.model, expansion.inputs);
    let gated = |d2: f64| opts.gate.is_some_and(|g| d2 > g);
    let (t, e) = view.slot(s);
    sink.batch.report.created += 1;
    let w = view.owner(t);
    let there = view.vertex(w);
    if opts.degree_test && there.degree != inp.degree {
        sink.batch.report.pruned_degree += 1;
        sink.skip();
        return;
    }
    let edge = view.edge(e);
    let d2e = opts.edge_noise.d2(inp.z_e, edge.mean, edge.count);
    let d2v = opts.vertex_noise.d2(inp.z_v, there.mean, there.count);
    updated_mean(&mut scratch.edge_mean, edge.mean, inp.z_e, edge.count + 1);
    updated_mean(
        &mut scratch.vertex_mean,
        there.mean,
        inp.z_v,
        there.count + 1,
    );
    let log_lik =
        ll + model.revisit_edge(d2e, edge.count) + model.revisit_vertex(d2v, there.count) + ln_p;
    let spec = sink.spec(
        w,
        t - there.offset,
        ext,
        log_lik,
        Change::Move {
            edge: e,
            edge_count: edge.count + 1,
            vertex_count: there.count + 1,
        },
    );
    if gated(d2e) || gated(d2v) {
        sink.batch.report.pruned_gate += 1;
        if opts.revival.is_some() {
            sink.gated(spec, &scratch.edge_mean, &scratch.vertex_mean);
        } else {
            sink.skip();
        }
        return;
    }
    sink.passed(spec, &scratch.edge_mean, &scratch.vertex_mean);
}

/// A leaf's departure by an unexplored slot.
struct Departure {
    /// The leaf's vertex, its degree and first global slot.
    v: u32,
    degree: u32,
    offset: u32,
    /// The departure's global slot.
    slot: u32,
    /// The leaf's log-likelihood and the departure's log-probability.
    log_lik: f64,
    ln_p: f64,
    extent: Extent,
}

/// The children of an unexplored departure: a new vertex, then every loop closure onto
/// an unexplored slot (the leaf is written into the cursor's map).
fn closures(
    expansion: &Expansion<'_>,
    cursor: &Cursor,
    at: &Departure,
    scratch: &mut Scratch,
    sink: &mut Sink<'_, '_>,
) {
    let (v, deg_v, off_v, s) = (at.v, at.degree, at.offset, at.slot);
    let (ll, ln_p, ext) = (at.log_lik, at.ln_p, at.extent);
    let (opts, model, inp) = (expansion.options, expansion.model, expansion.inputs);
    let gated = |d2: f64| opts.gate.is_some_and(|g| d2 > g);
    let revival = opts.revival.is_some();
    let map = cursor.map();
    let unexplored_v = (off_v..off_v + deg_v)
        .filter(|&a| map.twin(a) == UNEXPLORED)
        .count() as u64;
    let others_at_v = if opts.allow_self_loops {
        unexplored_v - 1
    } else {
        0
    };
    let candidates = u64::from(map.num_unexplored()) - unexplored_v + others_at_v;
    sink.batch.report.created += 1 + candidates;

    let spec = sink.spec(
        ext.vertices,
        0,
        Extent {
            vertices: ext.vertices + 1,
            edges: ext.edges + 1,
            slots: ext.slots + inp.degree,
        },
        ll + model.new_edge() + model.new_vertex() + ln_p,
        Change::NewVertex {
            slot: s,
            degree: inp.degree,
        },
    );
    sink.passed(spec, inp.z_e, inp.z_v);

    let closure_extent = Extent {
        edges: ext.edges + 1,
        ..ext
    };
    let closure_ll = ll + model.new_edge();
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
        let vc = map.vertex_count(x);
        let mut fit: Option<f64> = None;
        for sa in off..off + dx {
            if sa == s || map.twin(sa) != UNEXPLORED {
                continue;
            }
            tested += 1;
            let d2v = *fit.get_or_insert_with(|| {
                updated_mean(
                    &mut scratch.vertex_mean,
                    map.vertex_mean(x),
                    inp.z_v,
                    vc + 1,
                );
                opts.vertex_noise.d2(inp.z_v, map.vertex_mean(x), vc)
            });
            let is_gated = gated(d2v);
            if is_gated {
                sink.batch.report.pruned_gate += 1;
                if !revival {
                    sink.skip();
                    continue;
                }
            }
            if opts.planarity {
                if !faces_ready {
                    scratch.faces.mark_corner(map, s);
                    faces_ready = true;
                }
                if !scratch.faces.joinable(map, sa) {
                    if !is_gated {
                        sink.batch.report.pruned_planarity += 1;
                    }
                    sink.skip();
                    continue;
                }
            }
            let spec = sink.spec(
                x,
                sa - off,
                closure_extent,
                closure_ll + model.revisit_vertex(d2v, vc) + ln_p,
                Change::Closure {
                    slot: s,
                    twin: sa,
                    vertex_count: vc + 1,
                },
            );
            if is_gated {
                sink.gated(spec, inp.z_e, &scratch.vertex_mean);
            } else {
                sink.passed(spec, inp.z_e, &scratch.vertex_mean);
            }
        }
    }
    sink.batch.report.pruned_degree += candidates - tested;
}

/// `mu + (z - mu) / count`, the running mean after the `count`-th measurement.
#[inline]
fn updated_mean(sink: &mut [f64], mu: &[f64], z: &[f64], count: u32) {
    let c = f64::from(count);
    for ((o, m), x) in sink.iter_mut().zip(mu).zip(z) {
        *o = m + (x - m) / c;
    }
}
