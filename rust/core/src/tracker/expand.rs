//! Algorithm 1's expansion (MODEL.md section 3): the children of every leaf by each of its
//! departures, a move along an explored edge or, by an unexplored slot, a new vertex and
//! every loop closure, tested for degree, gate and planarity as they are made (`prune`).
//!
//! The leaves are split into contiguous [`Shard`]s, each expanded with its own cursor into
//! its own [`ChildBatch`], on the thread pool when the step is large. Nothing a shard
//! decides depends on how the leaves were split.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, OnceLock};
use std::time::Duration;

use super::prune::{Tests, Verdict};
use super::{Inputs, StepReport, Tracker};
use crate::error::{Error, Result};
use crate::geometry::{StepGeometry, JUNCTION_DEGREE_LIMIT};
use crate::map::{Extent, Map, UNEXPLORED};
use crate::options::Options;
use crate::planarity::{Faces, NextExplored};
use crate::scoring::{dormant_rank, Prior, StepModel};
use crate::tree::{Change, ChildSpec, Cursor, NodeId, Tree, View};

/// How many leaves an expansion handles between two looks at its interrupt flag.
const INTERRUPT_EVERY: usize = 512;

/// Steps with fewer leaves than this are expanded on the calling thread.
const PARALLEL_MIN_LEAVES: usize = 8192;

/// A child not yet in the tree: one the tests kept, or one a risky test removed that
/// revival may keep.
pub(super) struct Child {
    pub(super) spec: ChildSpec,
    pub(super) score: f64,
    /// Position in the step's child order: leaf index, then order within the leaf.
    pub(super) pos: u64,
}

/// The children of one shard of leaves, in tree order.
pub(super) struct ChildBatch {
    /// Children kept for the posterior test, with their new means (`stride` each).
    pub(super) children: Vec<Child>,
    pub(super) means: Vec<f64>,
    /// The score of every child that passed tests 1-3, kept or sure to fail test 4; after
    /// [`Tracker::exponentiate`], its term of the normaliser.
    pub(super) scores: Vec<f64>,
    /// Revival candidates among the removed children (with their means), cut now and then
    /// to those the dormant set could keep ([`cut_spares`]); cut next at `spare_cut` of them.
    pub(super) spare: Vec<(Child, Vec<f64>)>,
    spare_cut: usize,
    /// Children made and what each test removed.
    pub(super) report: StepReport,
    /// The best score so far, and a lower bound of the sum of `exp(score - best)` over this
    /// shard's scores so far ([`ChildBatch::weigh`]): the normaliser is at least
    /// `exp(best) mass`.
    best: f64,
    mass: f64,
    /// How far above `best` the log-normaliser is for sure, as last computed: `ln(mass)`
    /// less [`MASS_MARGIN`], or another shard's bound less `best` when that is higher (and
    /// at least 0). `mass` and the other shards' bounds have grown since, so it is still a
    /// lower bound; recomputed once `mass` reaches `refresh`.
    gap: f64,
    refresh: f64,
}

/// The largest lower bound of the log-normaliser any shard of a step has found so far
/// (an `f64` as bits): each shard's bound holds for all, so a shard may use another's.
/// Which shard raises it when depends on the threads' timing, so it decides only which
/// children are built, never which survive (nor which revival keeps: [`cut_spares`]).
struct Floor(AtomicU64);

impl Floor {
    fn new() -> Self {
        Floor(AtomicU64::new(f64::NEG_INFINITY.to_bits()))
    }

    fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }

    fn raise(&self, to: f64) {
        if to.is_finite() {
            let higher = |bits| (to > f64::from_bits(bits)).then_some(to.to_bits());
            let _ = self
                .0
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, higher);
        }
    }
}

/// What the bound on the normaliser gives up, in nats, for the rounding of its sum and of
/// the normaliser itself (both off by far less).
const MASS_MARGIN: f64 = 1e-6;

/// A lower bound of `e^x` for `x <= 0`, within 7 %, 0 below 2^-1022 and for NaN: the bits
/// of `2^y` (`y = x log2 e`) read off linearly, which is `2^floor(y) (1 + frac(y))`, at
/// most 1.0615 times `2^y`, scaled down by that. A few instructions instead of `exp`.
#[inline]
fn exp_below(x: f64) -> f64 {
    let y = x * std::f64::consts::LOG2_E;
    if y.is_nan() || y <= -1022.0 {
        return 0.0;
    }
    // Below 2^62: the signed conversion (one instruction) applies, and it truncates, so
    // the bits are of a number no larger than `2^floor(y) (1 + frac(y))`.
    let bits = ((y + 1023.0) * (1u64 << 52) as f64) as i64;
    f64::from_bits(bits as u64) * 0.94
}

impl ChildBatch {
    fn new() -> Self {
        ChildBatch {
            children: Vec::new(),
            means: Vec::new(),
            scores: Vec::new(),
            spare: Vec::new(),
            spare_cut: 0,
            report: StepReport::default(),
            best: f64::NEG_INFINITY,
            mass: 0.0,
            gap: 0.0,
            refresh: 0.0,
        }
    }

    fn clear(&mut self) {
        self.children.clear();
        self.means.clear();
        self.scores.clear();
        self.spare.clear();
        self.spare_cut = 0;
        self.report = StepReport::default();
        (self.best, self.mass, self.gap, self.refresh) = (f64::NEG_INFINITY, 0.0, 0.0, 0.0);
    }

    /// Count a kept child's `score` into the bound on the normaliser, and return a bound of
    /// its log-posterior, `score - best - gap`. The normaliser sums `exp` of every score of
    /// the step, at least this shard's so far, so it is at least `exp(best) mass`, and at
    /// least what any other shard found (`shared`); the child's log-posterior is at most
    /// `score` less either, and when the bound fails the posterior test, the child does.
    #[inline(always)]
    fn weigh(&mut self, score: f64, shared: &Floor) -> f64 {
        let d = score - self.best;
        if d > 0.0 {
            // A new best: the mass so far, scaled to it (down, by at least `e^-d`), and 1.
            self.mass = self.mass * exp_below(-d) + 1.0;
            self.best = score;
            self.refresh_gap(shared);
            return -self.gap;
        }
        self.mass += exp_below(d);
        if self.mass >= self.refresh {
            self.refresh_gap(shared);
        }
        d - self.gap
    }

    /// Recompute `gap`: offer `best + ln(mass)` to the other shards, rounded down by more
    /// than the rounding of that sum (half a unit in the last place of `best`), and take
    /// theirs if higher. Differences of scores, which are exact when near, not absolute
    /// values, reach the bound. Rare (at a new best, and each time the mass grows by a
    /// quarter), so kept out of line, where it leaves the hot path small.
    #[cold]
    #[inline(never)]
    fn refresh_gap(&mut self, shared: &Floor) {
        let ln_mass = (self.mass.ln() - MASS_MARGIN).max(0.0);
        // Often enough that the bound stays within ln 1.25 of the mass.
        self.refresh = self.mass * 1.25;
        shared.raise(self.best + ln_mass - 2.0 * f64::EPSILON * self.best.abs());
        self.gap = ln_mass.max(shared.get() - self.best);
    }

    /// Forget the children, and give back the room beyond `keep` children (of `stride`
    /// means each).
    pub(super) fn release(&mut self, keep: usize, stride: usize) {
        self.clear();
        self.children.shrink_to(keep);
        self.means.shrink_to(keep * stride);
        self.scores.shrink_to(keep);
        self.spare.shrink_to(keep);
    }

    /// Replace every score by its term `exp(score - max)` of the normaliser.
    fn exponentiate(&mut self, max: f64) {
        for s in &mut self.scores {
            *s = (*s - max).exp();
        }
    }

    /// The new means `[edge | vertex]` of `children[i]`.
    pub(super) fn means_of(&self, i: usize, stride: usize) -> &[f64] {
        &self.means[i * stride..(i + 1) * stride]
    }
}

/// Per-shard buffers for the new means and the planarity test, so the expansion allocates
/// nothing per child.
struct Scratch {
    edge_mean: Vec<f64>,
    /// A vertex's new statistics: its means, then the geometry's state (docs/model.md 8.10).
    vertex_mean: Vec<f64>,
    faces: Faces,
}

/// A contiguous run of leaves with what expanding it needs, kept from step to step so that
/// large steps reuse their buffers rather than fault in fresh memory.
pub(super) struct Shard {
    cursor: Cursor,
    scratch: Scratch,
    pub(super) batch: ChildBatch,
}

impl Shard {
    /// Bytes the shard holds on the heap.
    pub(super) fn heap_bytes(&self) -> usize {
        use crate::arena::heap_bytes;
        let b = &self.batch;
        let spare: usize = b.spare.iter().map(|(_, m)| heap_bytes(m)).sum();
        self.cursor.heap_bytes()
            + heap_bytes(&self.scratch.edge_mean)
            + heap_bytes(&self.scratch.vertex_mean)
            + self.scratch.faces.heap_bytes()
            + heap_bytes(&b.children)
            + heap_bytes(&b.means)
            + heap_bytes(&b.scores)
            + heap_bytes(&b.spare)
            + spare
    }

    fn new(tree: &Tree, d_e: usize, width: usize) -> Self {
        Shard {
            cursor: Cursor::new(tree),
            scratch: Scratch {
                edge_mean: vec![0.0; d_e],
                vertex_mean: vec![0.0; width],
                faces: Faces::default(),
            },
            batch: ChildBatch::new(),
        }
    }
}

/// What a tracker runs with but is not its state: the thread pool and the shards' buffers.
/// A clone shares the pool and starts with fresh buffers.
#[derive(Default)]
pub(crate) struct Workers {
    pool: OnceLock<Arc<rayon::ThreadPool>>,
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

/// One step's expansion: what every shard reads; shared by every thread.
struct Expansion<'a> {
    tree: &'a Tree,
    options: &'a Options,
    model: &'a StepModel,
    /// Odometry and junction shape (docs/model.md 8.10, 8.11), when either is on.
    geometry: Option<&'a StepGeometry<'a>>,
    /// A new vertex's statistics: `z_v`, then the geometry's state.
    fresh_vertex: &'a [f64],
    tests: &'a Tests,
    inputs: &'a Inputs<'a>,
    leaves: &'a [NodeId],
    /// The shards' shared bound of the normaliser ([`ChildBatch::weigh`]).
    floor: Floor,
}

/// A leaf's departure by an unexplored slot.
struct Departure {
    /// The leaf's vertex.
    v: u32,
    /// The departure's global slot.
    slot: u32,
    /// The leaf's log-likelihood and arrival log-prior, and the departure's log-probability.
    log_lik: f64,
    log_arrival: f64,
    ln_p: f64,
    extent: Extent,
}

/// Where one leaf's children go. Every child the expansion makes is counted by
/// [`Sink::made`] and passes through [`Sink::reject`] or [`Sink::offer`], which count
/// what the tests removed and route each child by its verdict.
struct Sink<'b, 'a> {
    batch: &'b mut ChildBatch,
    expansion: &'b Expansion<'a>,
    parent: NodeId,
    pos: u64,
}

impl Sink<'_, '_> {
    fn spec(
        &self,
        vertex: u32,
        arrival: u32,
        extent: Extent,
        (log_lik, log_arrival): (f64, f64),
        change: Change,
    ) -> ChildSpec {
        ChildSpec {
            parent: self.parent,
            vertex,
            arrival,
            extent,
            log_lik,
            log_arrival,
            change,
        }
    }

    /// Algorithm 1 made `n` children, whatever the tests say of them.
    fn made(&mut self, n: u64) {
        self.batch.report.created += n;
    }

    /// `n` children removed for good (by a certain test, or by the gate when revival is
    /// off): counted, never made in full.
    fn reject(&mut self, verdict: Verdict, n: u64) {
        self.batch.report.count(verdict, n);
    }

    /// A child made in full, with the verdict of the degree, gate and planarity tests
    /// (kept, or removed by the gate). A kept child is scored for the normaliser and kept
    /// unless the posterior test is sure to remove it: the normaliser is at least the sum
    /// of the exponentials of the scores so far, which bounds its log-posterior
    /// ([`ChildBatch::weigh`]). A removed child is counted,
    /// and kept spare when revival may keep it. Inlined, so that at each call site the
    /// match on a known verdict folds away (the hot path's instructions are ~1% fewer).
    #[inline(always)]
    fn offer(&mut self, verdict: Verdict, spec: ChildSpec, em: &[f64], vm: &[f64]) {
        let score = self
            .expansion
            .model
            .score(spec.log_lik, spec.log_arrival, spec.extent);
        let b = &mut *self.batch;
        let verdict = match verdict {
            Verdict::Kept => {
                b.scores.push(score);
                let bound = b.weigh(score, &self.expansion.floor);
                self.expansion.tests.posterior(bound)
            }
            removed => removed,
        };
        let child = Child {
            spec,
            score,
            pos: self.pos,
        };
        self.pos += 1;
        if verdict == Verdict::Kept {
            b.children.push(child);
            b.means.extend_from_slice(em);
            b.means.extend_from_slice(vm);
            return;
        }
        b.report.count(verdict, 1);
        if verdict.revivable() {
            self.spare(child, em, vm);
        }
    }

    fn spare(&mut self, child: Child, em: &[f64], vm: &[f64]) {
        let Some(budget) = self.expansion.options.revival else {
            return;
        };
        let b = &mut *self.batch;
        b.spare.push((child, [em, vm].concat()));
        // Cut when the list has doubled since the last cut, so that cutting costs
        // `n log n` in all even when ties keep many.
        if b.spare.len() >= budget.saturating_mul(2).max(b.spare_cut) {
            cut_spares(&mut b.spare, budget);
            b.spare_cut = b.spare.len().saturating_mul(2);
        }
    }
}

/// Cut a shard's spares (in position order) to those the dormant set could keep: the best
/// `budget` by the rank of their score, and every one within two ranks below the last of
/// those. The dormant set ranks by the log-posterior instead (`admit`), on a 2^-30 grid the
/// normaliser shifts: scores in neighbouring ranks can share a rank there and be ordered by
/// position, but a spare three ranks below `budget` others is below each of them there too.
/// That holds while the rounding of `(score - max) - ln_sum` stays far below a rank, for
/// log-posteriors and score differences under 2^22 (4e6 nats, beyond any walk's).
fn cut_spares(spare: &mut Vec<(Child, Vec<f64>)>, budget: usize) {
    spare.sort_by(|a, b| {
        dormant_rank(b.0.score)
            .total_cmp(&dormant_rank(a.0.score))
            .then(a.0.pos.cmp(&b.0.pos))
    });
    if budget == 0 {
        spare.clear();
    } else if spare.len() > budget {
        // In the sort's own order, so that a NaN cannot empty the list.
        let least = dormant_rank(spare[budget - 1].0.score) - 2.0;
        let near = |(c, _): &(Child, Vec<f64>)| dormant_rank(c.score).total_cmp(&least).is_ge();
        let keep = budget + spare[budget..].partition_point(near);
        spare.truncate(keep);
    }
    spare.sort_by_key(|(c, _)| c.pos);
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
        cursor.reset();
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
            self.expand_leaf(cursor, leaf, scratch, &mut sink);
        }
        true
    }

    /// Algorithm 1 for one leaf (the cursor at its parent) and each of its departures.
    fn expand_leaf(
        &self,
        cursor: &mut Cursor,
        leaf: NodeId,
        scratch: &mut Scratch,
        sink: &mut Sink<'_, '_>,
    ) {
        let node = self.tree.node(leaf);
        let (v, ll, ext) = (node.vertex, (node.log_lik, node.log_arrival), node.extent);
        // Most leaves only move: look the departures up without writing the leaf into the
        // map.
        let view = cursor.view(self.tree, leaf);
        let here = view.vertex(v);
        let (degree, offset) = (here.degree, here.offset);
        let (slots, n) = self.departures(degree, offset, node.arrival);
        let departures = &slots[..n];
        if departures
            .iter()
            .all(|&(s, _)| view.slot(s).0 != UNEXPLORED)
        {
            for &(s, ln_p) in departures {
                self.moved(&view, s, ln_p, (ll, ext), scratch, sink);
            }
            return;
        }
        // An unexplored departure needs the whole map.
        cursor.apply_leaf(self.tree, leaf);
        for &(s, ln_p) in departures {
            let view = cursor.plain_view();
            if view.slot(s).0 != UNEXPLORED {
                self.moved(&view, s, ln_p, (ll, ext), scratch, sink);
                continue;
            }
            let at = Departure {
                v,
                slot: s,
                log_lik: ll.0,
                log_arrival: ll.1,
                ln_p,
                extent: ext,
            };
            self.closures(cursor.map(), &at, scratch, sink);
        }
    }

    /// The distinct global slots a leaf at a vertex of `degree` slots from `offset`, arrived
    /// by local slot `alpha`, departs by, with their log-probabilities. Returns them and how
    /// many there are.
    fn departures(&self, degree: u32, offset: u32, alpha: u32) -> ([(u32, f64); 3], usize) {
        let mut out = [(0, 0.0); 3];
        let d = i64::from(degree);
        // Reduce `u` first: `alpha + u` could overflow for extreme offsets.
        let beta = (i64::from(alpha) + self.inputs.u.rem_euclid(d)) % d;
        let departures = self.model.departures(degree);
        for (o, &(shift, ln_p)) in out.iter_mut().zip(departures) {
            *o = (offset + (beta + shift).rem_euclid(d) as u32, ln_p);
        }
        (out, departures.len())
    }

    /// The one child of a departure by the explored global slot `s`: moved along its edge.
    fn moved(
        &self,
        view: &View<'_>,
        s: u32,
        ln_p: f64,
        ((ll, log_arrival), ext): ((f64, f64), Extent),
        scratch: &mut Scratch,
        sink: &mut Sink<'_, '_>,
    ) {
        let (opts, inp, tests) = (self.options, self.inputs, self.tests);
        sink.made(1);
        let (t, e) = view.slot(s);
        let w = view.owner(t);
        let there = view.vertex(w);
        if !tests.degree_fits(there.degree) {
            sink.reject(Verdict::Degree, 1);
            return;
        }
        let edge = view.edge(e);
        let d2e = opts.edge_noise.d2(inp.z_e, edge.mean, edge.count);
        let d2v = opts.vertex_noise.d2(inp.z_v, there.mean, there.count);
        let mut verdict = tests.gate(d2e).then(tests.gate(d2v));
        let mut log_lik = ll
            + self.model.revisit_edge(d2e, edge.count)
            + self.model.revisit_vertex(d2v, there.count);
        if let Some(g) = self.geometry {
            let arrival = t - there.offset;
            let (stats, count, degree) = (there.mean, there.count, there.degree);
            let revisit = Revisit::at(g, stats, count, degree, arrival, None);
            revisit.apply(tests, &mut verdict, &mut log_lik);
            revisit.write(g, &mut scratch.vertex_mean);
        }
        if !tests.worth_making(verdict) {
            sink.reject(verdict, 1);
            return;
        }
        updated_mean(&mut scratch.edge_mean, edge.mean, inp.z_e, edge.count + 1);
        updated_mean(
            &mut scratch.vertex_mean,
            there.mean,
            inp.z_v,
            there.count + 1,
        );
        let log_lik = log_lik + ln_p;
        let change = Change::Move {
            edge: e,
            edge_count: edge.count + 1,
            vertex_count: there.count + 1,
        };
        let spec = sink.spec(w, t - there.offset, ext, (log_lik, log_arrival), change);
        sink.offer(verdict, spec, &scratch.edge_mean, &scratch.vertex_mean);
    }

    /// The children of an unexplored departure (the leaf written into `map`): a new vertex,
    /// then a loop closure onto every other unexplored slot (at the leaf's own vertex only
    /// with self-loops).
    fn closures(&self, map: &Map, at: &Departure, scratch: &mut Scratch, sink: &mut Sink<'_, '_>) {
        let (inp, model, ext) = (self.inputs, self.model, at.extent);
        // The arrival prior's decision (docs/model.md 8.7): counted only when it is on.
        let (ln_new, ln_close) = if matches!(self.options.prior, Prior::Arrival { .. }) {
            let compatible = self.compatible_closures(map, at);
            model
                .prior
                .arrival(ext, compatible)
                .expect("the arrival prior is on")
        } else {
            (0.0, 0.0)
        };
        let spec = sink.spec(
            ext.vertices,
            0,
            Extent {
                vertices: ext.vertices + 1,
                edges: ext.edges + 1,
                slots: ext.slots + inp.degree,
            },
            (
                self.new_vertex_log_lik(map, at) + at.ln_p,
                at.log_arrival + ln_new,
            ),
            Change::NewVertex {
                slot: at.slot,
                degree: inp.degree,
            },
        );
        // The departure corner's face, traced when the face test or the first closure needs
        // it. A new vertex closes a face only as a dead end.
        let mut faces_ready = false;
        let short = match self.tests.min_face {
            // Shorter than 3 only at the root's first edge (2), so `m <= 2` never drops one.
            Some(m) if inp.degree == 1 && m > 2 => {
                scratch.faces.mark_corner(map, at.slot, true);
                faces_ready = true;
                scratch.faces.dead_end_short(map, at.slot, 1, m)
            }
            _ => false,
        };
        if short {
            sink.reject(Verdict::Planarity, 1);
        } else {
            sink.offer(Verdict::Kept, spec, inp.z_e, self.fresh_vertex);
        }
        let unexplored_v = u64::from(map.unexplored_at(at.v));
        let others_at_v = if self.options.allow_self_loops {
            unexplored_v - 1
        } else {
            0
        };
        let candidates = u64::from(map.num_unexplored()) - unexplored_v + others_at_v;
        sink.made(1 + candidates);
        // No unexplored slot elsewhere: no closure, and no need to look at every vertex.
        let made = if candidates == 0 {
            0
        } else {
            let log_arrival = at.log_arrival + ln_close;
            self.closures_onto(map, at, log_arrival, faces_ready, scratch, sink)
        };
        // Test 1 removes a vertex of another degree whole, without looking at its slots:
        // its closures are the candidates not made.
        sink.reject(Verdict::Degree, candidates - made);
    }

    /// A new vertex child's log-likelihood before its departure's: the new edge's and
    /// vertex's increments, then the geometry's over the leaf's vertices (`map`).
    fn new_vertex_log_lik(&self, map: &Map, at: &Departure) -> f64 {
        let ll = at.log_lik + self.model.new_edge() + self.model.new_vertex();
        match self.geometry {
            None => ll,
            Some(g) => g.new_vertex(ll, (0..at.extent.vertices).map(|x| map.vertex_mean(x))),
        }
    }

    /// The loop closures Algorithm 1 enumerates for a departure and the degree test keeps:
    /// the arrival prior's compatible open slots.
    fn compatible_closures(&self, map: &Map, at: &Departure) -> u64 {
        let mut n = 0;
        for x in map.open_vertices(self.closure_degree()) {
            if x == at.v && !self.options.allow_self_loops {
                continue;
            }
            let (dx, off) = (map.degree(x), map.offset(x));
            n += (off..off + dx)
                .filter(|&sa| sa != at.slot && map.twin(sa) == UNEXPLORED)
                .count() as u64;
        }
        n
    }

    /// The degree a closure's vertex must have: the measured one when test 1 is on.
    fn closure_degree(&self) -> Option<u32> {
        self.options.degree_test.then_some(self.inputs.degree)
    }

    /// The loop closures of a departure onto the unexplored slots of every vertex of the
    /// measured degree, in vertex order (only vertices with unexplored slots are looked
    /// at); returns how many it made.
    fn closures_onto(
        &self,
        map: &Map,
        at: &Departure,
        log_arrival: f64,
        mut faces_ready: bool,
        scratch: &mut Scratch,
        sink: &mut Sink<'_, '_>,
    ) -> u64 {
        let (opts, inp, tests) = (self.options, self.inputs, self.tests);
        let (v, s, ln_p) = (at.v, at.slot, at.ln_p);
        let extent = Extent {
            edges: at.extent.edges + 1,
            ..at.extent
        };
        let closure_ll = at.log_lik + self.model.new_edge();
        let mut made = 0u64;
        for x in map.open_vertices(self.closure_degree()) {
            if x == v && !opts.allow_self_loops {
                continue;
            }
            let (dx, off) = (map.degree(x), map.offset(x));
            debug_assert!(tests.degree_fits(dx));
            // The vertex's fit and new mean are shared by all its slots.
            let vc = map.vertex_count(x);
            let mut fit: Option<f64> = None;
            let mut odometry: Option<(f64, f64)> = None;
            let mut next = NextExplored::default();
            for sa in off..off + dx {
                if sa == s || map.twin(sa) != UNEXPLORED {
                    continue;
                }
                made += 1;
                let d2v = *fit.get_or_insert_with(|| {
                    let mean = map.vertex_mean(x);
                    updated_mean(&mut scratch.vertex_mean, mean, inp.z_v, vc + 1);
                    opts.vertex_noise.d2(inp.z_v, mean, vc)
                });
                let mut verdict = tests.gate(d2v);
                let mut log_lik = closure_ll + self.model.revisit_vertex(d2v, vc);
                if let Some(g) = self.geometry {
                    let stats = map.vertex_mean(x);
                    let revisit = Revisit::at(g, stats, vc, dx, sa - off, odometry);
                    odometry = revisit.odometry;
                    revisit.apply(tests, &mut verdict, &mut log_lik);
                    revisit.write(g, &mut scratch.vertex_mean);
                }
                if !tests.worth_making(verdict) {
                    sink.reject(verdict, 1);
                    continue;
                }
                if tests.planarity {
                    if !faces_ready {
                        scratch.faces.mark_corner(map, s, tests.min_face.is_some());
                        faces_ready = true;
                    }
                    let planar = match scratch.faces.join(map, sa, &mut next) {
                        None => false,
                        Some(after) => !tests
                            .min_face
                            .is_some_and(|m| scratch.faces.closes_short(map, s, sa, after, m)),
                    };
                    if !planar {
                        sink.reject(verdict.then(Verdict::Planarity), 1);
                        continue;
                    }
                }
                let change = Change::Closure {
                    slot: s,
                    twin: sa,
                    vertex_count: vc + 1,
                };
                let log_lik = log_lik + ln_p;
                let spec = sink.spec(x, sa - off, extent, (log_lik, log_arrival), change);
                sink.offer(verdict, spec, inp.z_e, &scratch.vertex_mean);
            }
        }
        made
    }
}

/// The geometry of one revisit (docs/model.md 8.10, 8.11, 8.13): `(d^2, increment)` of
/// the odometry, of the junction shape and of the heading, each when its option is on, and
/// the vertex's new junction means and heading state.
struct Revisit {
    odometry: Option<(f64, f64)>,
    junction: Option<(f64, f64)>,
    heading: Option<(f64, f64)>,
    means: [f64; JUNCTION_DEGREE_LIMIT as usize],
    direction: [f64; 2],
}

impl Revisit {
    /// Arriving by local slot `arrival` at a vertex of `degree` slots whose statistics are
    /// `stats` (`count` measurements); `odometry` is the vertex's odometry term when it is
    /// known already (a closure onto another of its slots).
    #[inline]
    fn at(
        g: &StepGeometry<'_>,
        stats: &[f64],
        count: u32,
        degree: u32,
        arrival: u32,
        odometry: Option<(f64, f64)>,
    ) -> Revisit {
        let layout = g.layout();
        let odometry = odometry.or_else(|| layout.last_visit(stats).map(|j| g.revisit(j)));
        let mut means = [0.0; JUNCTION_DEGREE_LIMIT as usize];
        let junction = layout
            .junction
            .then(|| g.junction(stats, count, arrival, degree, &mut means));
        let mut direction = [0.0; 2];
        let heading = layout
            .heading
            .then(|| g.heading(stats, arrival, degree, &mut direction));
        Revisit {
            odometry,
            junction,
            heading,
            means,
            direction,
        }
    }

    /// The gate on each `d^2` (scaled with outliers, as the edge's and vertex's,
    /// docs/model.md 8.12), and the increments added in order: odometry, junction, heading.
    #[inline]
    fn apply(&self, tests: &Tests, verdict: &mut Verdict, log_lik: &mut f64) {
        let terms = self
            .odometry
            .iter()
            .chain(&self.junction)
            .chain(&self.heading);
        for (d2, inc) in terms {
            *verdict = verdict.then(tests.gate(*d2));
            *log_lik += inc;
        }
    }

    /// The vertex's new state after its means in `stats`: visited now, its junction means
    /// and heading state.
    #[inline]
    fn write(&self, g: &StepGeometry<'_>, stats: &mut [f64]) {
        g.stamp(stats);
        if self.junction.is_some() {
            g.junction_part(stats).copy_from_slice(&self.means);
        }
        if self.heading.is_some() {
            g.heading_part(stats).copy_from_slice(&self.direction);
        }
    }
}

impl Tracker {
    /// Expand every leaf into `shards`: on this thread for small steps, else in contiguous
    /// shards on the thread pool while this thread watches `interrupted`.
    pub(super) fn expand_all(
        &self,
        shards: &mut Vec<Shard>,
        (model, geometry): (&StepModel, Option<&StepGeometry<'_>>),
        tests: &Tests,
        inputs: &Inputs<'_>,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<()> {
        let n = self.leaves.len();
        // Asked only of a step large enough to share out: the system's count of cores is
        // read from files (cgroup limits) on every call: 15% of the instructions of the
        // small steps of benches/instructions.py's voronoi walks, and 19 system calls.
        let threads = if n < PARALLEL_MIN_LEAVES {
            1
        } else {
            self.threads()
        };
        let fresh_vertex = match geometry {
            Some(g) => [inputs.z_v, g.fresh_tail()].concat(),
            None => Vec::new(),
        };
        let expansion = Expansion {
            tree: &self.tree,
            options: &self.options,
            model,
            geometry,
            fresh_vertex: if geometry.is_some() {
                &fresh_vertex
            } else {
                inputs.z_v
            },
            tests,
            inputs,
            leaves: &self.leaves,
            floor: Floor::new(),
        };
        let count = if threads <= 1 {
            1
        } else {
            (threads * 4).min(n / (PARALLEL_MIN_LEAVES / 4))
        };
        shards.truncate(count);
        while shards.len() < count {
            shards.push(Shard::new(
                &self.tree,
                inputs.z_e.len(),
                self.layout().width(),
            ));
        }
        let done = if count == 1 {
            expansion.expand_shard(&mut shards[0], 0..n, &mut || interrupted())
        } else {
            self.expand_parallel(&expansion, shards, threads, interrupted)
        };
        done.then_some(())
            .ok_or(Error::Interrupted { step: self.k + 1 })
    }

    /// Expand the shards on the thread pool; false when `interrupted` said stop.
    fn expand_parallel(
        &self,
        expansion: &Expansion<'_>,
        shards: &mut [Shard],
        threads: usize,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> bool {
        let (n, count) = (self.leaves.len(), shards.len());
        let bounds = |r: usize| r * n / count..(r + 1) * n / count;
        let pool = self.workers.pool.get_or_init(|| {
            Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("a thread pool can be built"),
            )
        });
        let stop = &AtomicBool::new(false);
        let (tx, rx) = mpsc::channel();
        // The pool works while this thread watches `interrupted`, which may only be asked
        // here (it may need the caller's thread, as Python's signal check does).
        std::thread::scope(|s| {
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
                    // A stop asked for after the last shard's last check is still a stop:
                    // the caller's interruption was seen (and, for Python, consumed).
                    Ok(done) => break done && !stop.load(Ordering::Relaxed),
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
        })
    }

    /// Turn every shard's scores into their terms of the normaliser, `exp(score - max)` with
    /// `max` the largest score, on the thread pool when the expansion ran there (the terms
    /// are summed in order afterwards, so the sum does not depend on the thread count).
    /// Returns `max`, or `None` when every score is `-inf` (or there is none).
    pub(super) fn exponentiate(&self, shards: &mut [Shard]) -> Option<f64> {
        let max = shards
            .iter()
            .map(|s| s.batch.best)
            .fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY {
            return None;
        }
        let exponentiate = |s: &mut Shard| s.batch.exponentiate(max);
        match self.workers.pool.get() {
            Some(pool) if shards.len() > 1 => {
                use rayon::prelude::*;
                pool.install(|| shards.par_iter_mut().for_each(exponentiate));
            }
            _ => shards.iter_mut().for_each(exponentiate),
        }
        Some(max)
    }

    /// Threads a large step's expansion uses.
    fn threads(&self) -> usize {
        match self.options.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }
}

/// `mu + (z - mu) / count`, the running mean after the `count`-th measurement.
#[inline]
fn updated_mean(out: &mut [f64], mu: &[f64], z: &[f64], count: u32) {
    let c = f64::from(count);
    for ((o, m), x) in out.iter_mut().zip(mu).zip(z) {
        *o = m + (x - m) / c;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scoring::Normaliser;
    use crate::test_rng::Lcg;

    #[test]
    fn exp_below_is_within_seven_percent_below_exp() {
        for i in 0..20_000 {
            let x = -(i as f64) * 0.037;
            let (lower, exact) = (exp_below(x), x.exp());
            assert!(lower <= exact, "{x}: {lower} > {exact}");
            assert!(
                exact < 1e-300 || lower * 1.07 >= exact,
                "{x}: {lower} vs {exact}"
            );
        }
        assert!(exp_below(0.0) <= 1.0 && exp_below(-1021.0 / std::f64::consts::LOG2_E) > 0.0);
        assert_eq!(exp_below(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp_below(f64::NAN), 0.0);
    }

    /// The bound `weigh` gives a child is never below the log-posterior the child gets once
    /// every score of the step (this shard's and others') is in the normaliser, whatever the
    /// order, spread and size of the scores; and the mass of the scores below the best
    /// often makes it lower than `score - best` by 3 nats.
    #[test]
    fn a_weighed_bound_is_never_below_the_final_log_posterior() {
        let mut rng = Lcg::new(7);
        let mut uniform = || rng.uniform();
        let mut tighter = 0;
        for case in 0..300 {
            let n = 1 + case * 7 % 2000;
            let spread = [0.5, 5.0, 30.0, 300.0][case % 4];
            // Far from 0 the scores' last places are larger than the margin.
            let offset = [0.0, -1e12][case % 2];
            // Scores rising now and then, so that the best changes during the run too.
            let scores: Vec<f64> = (0..n)
                .map(|i| offset - spread * uniform() + (i as f64) * 0.01 * (case % 3) as f64)
                .collect();
            let others: Vec<f64> = (0..case % 50)
                .map(|_| offset - spread * uniform())
                .collect();
            // Another shard's bound, shared, as the expansion's threads share theirs.
            let (mut batch, mut other) = (ChildBatch::new(), ChildBatch::new());
            let shared = Floor::new();
            for &s in &others[..others.len() / 2] {
                other.weigh(s, &shared);
            }
            let bounds: Vec<f64> = scores.iter().map(|&s| batch.weigh(s, &shared)).collect();
            let all = || scores.iter().chain(&others).copied();
            let normaliser = Normaliser::of(all).unwrap();
            let mut best = f64::NEG_INFINITY;
            for (i, (&s, &bound)) in scores.iter().zip(&bounds).enumerate() {
                let post = normaliser.log_posterior(s);
                assert!(
                    bound >= post,
                    "case {case}, child {i}: bound {bound} < {post}"
                );
                best = best.max(s);
                assert!(bound <= s - best);
                // Counted where the best rarely changes: there only the mass of the
                // scores below it tightens the bound.
                tighter += usize::from(case % 3 == 0 && bound < s - best - 3.0);
            }
        }
        assert!(
            tighter > 20_000,
            "the bound was tighter by 3 nats {tighter} times"
        );
    }

    /// Whatever the normaliser, the spares a shard keeps hold every one of them the dormant
    /// set would keep of all its removed children: the best `budget` by the rank of the
    /// log-posterior, ties by position, even when scores in neighbouring ranks of the
    /// score share a rank of the log-posterior.
    #[test]
    fn cut_spares_keep_every_spare_the_dormant_set_could_keep() {
        let mut rng = Lcg::new(11);
        let mut uniform = || rng.uniform();
        let unit = (-30f64).exp2();
        let child = |score: f64, pos: u64| Child {
            spec: ChildSpec {
                parent: NodeId::new(0),
                vertex: 0,
                arrival: 0,
                extent: Extent {
                    vertices: 1,
                    edges: 0,
                    slots: 1,
                },
                log_lik: score,
                log_arrival: 0.0,
                change: Change::NewVertex { slot: 0, degree: 1 },
            },
            score,
            pos,
        };
        for case in 0..400 {
            let budget = case % 9;
            // Scores a few ranks apart, near the edges of their ranks; now and then some
            // of zero likelihood, and (as a bound that is NaN can be) some NaN.
            let scores: Vec<f64> = (0..60)
                .map(|i| match (case % 5, i % 7) {
                    (0, 0) => f64::NEG_INFINITY,
                    (1, 0) => f64::NAN,
                    _ => -3.0 + ((uniform() * 6.0).floor() + (uniform() - 0.5) * 0.2) * unit,
                })
                .collect();
            let (mut spare, mut cut_at) = (Vec::new(), 0);
            for (pos, &s) in scores.iter().enumerate() {
                spare.push((child(s, pos as u64), Vec::new()));
                if spare.len() >= (2 * budget).max(cut_at) {
                    cut_spares(&mut spare, budget);
                    cut_at = 2 * spare.len();
                }
            }
            let kept: Vec<u64> = spare.iter().map(|(c, _)| c.pos).collect();
            for _ in 0..20 {
                let (max, ln_sum) = (-uniform(), 10.0 * uniform());
                let mut order: Vec<usize> = (0..scores.len()).collect();
                let rank = |i: usize| dormant_rank((scores[i] - max) - ln_sum);
                order.sort_by(|&a, &b| rank(b).total_cmp(&rank(a)));
                for &i in &order[..budget] {
                    assert!(kept.contains(&(i as u64)), "case {case}: spare {i} cut");
                }
            }
        }
    }

    /// Far from 0 a score's last place is larger than the margin: the bound allows for the
    /// rounding of `best + ln(mass)` (a case where it did not, by 4e-5 nats).
    #[test]
    fn a_bound_far_from_zero_allows_for_the_rounding() {
        let scores = [-1e12 - 9.4, -1e12, -1e12 - 20.0];
        let (mut batch, shared) = (ChildBatch::new(), Floor::new());
        let bounds: Vec<f64> = scores.iter().map(|&s| batch.weigh(s, &shared)).collect();
        let normaliser = Normaliser::of(|| scores.iter().copied()).unwrap();
        for (&s, &bound) in scores.iter().zip(&bounds) {
            let post = normaliser.log_posterior(s);
            assert!(bound >= post, "{s}: bound {bound} < {post}");
        }
    }
}
