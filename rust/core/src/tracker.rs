//! The tracker: per step, expand every leaf (Algorithm 1, MODEL.md section 3), score the
//! children (section 5) and prune them (section 4); with the options of
//! docs/beyond-the-paper.md, wrong turns, the predictive likelihood and revival.
//!
//! A step runs in two phases. The expansion reads the tree only: the leaves are split into
//! contiguous runs, each expanded by its own [`Cursor`] (on several threads when the step
//! is large), giving the children that passed the degree, gate and planarity tests as
//! specifications with their scores. Then, on one thread and in leaf order, the scores are
//! normalised, the posterior test and the limit applied, and only the survivors (and the
//! dormant branches revival keeps) are written into the tree. Nothing a thread decides
//! depends on how the leaves were split, so results are the same for any thread count.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, OnceLock};
use std::time::Duration;

use crate::error::{Error, Result};
use crate::map::{Extent, Snapshot, UNEXPLORED};
use crate::options::{check_degree, check_vector};
pub use crate::options::{OnLimit, Options, MAX_DEGREE};
use crate::planarity::Faces;
use crate::scoring::{score, Moments, Normaliser, StepModel};
use crate::tree::{Change, ChildSpec, Cursor, Memory, NodeId, Tree, View};

/// How many leaves an expansion handles between two looks at its interrupt flag.
const INTERRUPT_EVERY: usize = 512;

/// Steps with fewer leaves than this are expanded on the calling thread.
const PARALLEL_MIN_LEAVES: usize = 8192;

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
    /// Dormant branches revived during the step.
    pub revivals: u64,
    /// Steps re-run from revived branches (each revival replays from the step after the one
    /// its branch was dropped at, through this step).
    pub replayed: u64,
}

impl StepReport {
    fn add_counts(&mut self, other: &StepReport) {
        self.created += other.created;
        self.pruned_degree += other.pruned_degree;
        self.pruned_gate += other.pruned_gate;
        self.pruned_planarity += other.pruned_planarity;
    }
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
#[derive(Clone, Copy)]
struct Inputs<'a> {
    u: i64,
    degree: u32,
    z_e: &'a [f64],
    z_v: &'a [f64],
}

/// Every step's measurements, for replays after a revival and for fitted priors.
#[derive(Debug, Clone, Default)]
pub(crate) struct History {
    pub(crate) z_v0: Vec<f64>,
    pub(crate) us: Vec<i64>,
    pub(crate) degrees: Vec<u32>,
    /// Row-major, one row per step.
    pub(crate) z_e: Vec<f64>,
    pub(crate) z_v: Vec<f64>,
    /// `edge_moments[k]`: of `z_e` of steps `1..=k`; `vertex_moments[k]`: of `z_v0` and
    /// `z_v` of steps `1..=k`. Kept only when a prior is fitted.
    pub(crate) edge_moments: Vec<Moments>,
    pub(crate) vertex_moments: Vec<Moments>,
}

impl History {
    /// The history before the first step.
    pub(crate) fn new(z_v0: &[f64], fit: bool) -> Self {
        let mut history = History {
            z_v0: z_v0.to_vec(),
            ..History::default()
        };
        if fit {
            history
                .vertex_moments
                .push(Moments::new(z_v0.len()).with(z_v0));
        }
        history
    }

    pub(crate) fn len(&self) -> usize {
        self.us.len()
    }

    /// Rebuild the moments of fitted priors from the rows (checkpoints do not hold them).
    pub(crate) fn refit(&mut self, d_e: usize, d_v: usize) {
        let fresh = History::new(&self.z_v0, true);
        let rows = std::mem::replace(self, fresh);
        for i in 1..=rows.len() {
            self.push(&rows.inputs(i, d_e, d_v), true);
        }
    }

    /// Inputs of step `k` (1-based).
    fn inputs(&self, k: usize, d_e: usize, d_v: usize) -> Inputs<'_> {
        let i = k - 1;
        Inputs {
            u: self.us[i],
            degree: self.degrees[i],
            z_e: &self.z_e[i * d_e..(i + 1) * d_e],
            z_v: &self.z_v[i * d_v..(i + 1) * d_v],
        }
    }

    fn push(&mut self, inp: &Inputs<'_>, fit: bool) {
        self.us.push(inp.u);
        self.degrees.push(inp.degree);
        self.z_e.extend_from_slice(inp.z_e);
        self.z_v.extend_from_slice(inp.z_v);
        if fit {
            if self.edge_moments.is_empty() {
                self.edge_moments.push(Moments::new(inp.z_e.len()));
            }
            let e = self
                .edge_moments
                .last()
                .expect("pushed above")
                .with(inp.z_e);
            let v = self
                .vertex_moments
                .last()
                .expect("starts with z_v0")
                .with(inp.z_v);
            self.edge_moments.push(e);
            self.vertex_moments.push(v);
        }
    }

    fn pop(&mut self, d_e: usize, d_v: usize) {
        self.us.pop();
        self.degrees.pop();
        self.z_e.truncate(self.z_e.len() - d_e);
        self.z_v.truncate(self.z_v.len() - d_v);
        self.vertex_moments.truncate(self.us.len() + 1);
        self.edge_moments.truncate(self.us.len() + 1);
        if self.us.is_empty() {
            self.edge_moments.clear();
        }
    }
}

/// A branch a risky test dropped, kept for revival.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dormant {
    pub(crate) node: NodeId,
    /// The step it was dropped at (the node is a child of that step).
    pub(crate) step: usize,
    /// Its log-posterior, normalised with its step's normaliser.
    pub(crate) score: f64,
}

/// The filter's state is crate-visible for the checkpoint codec (crate::checkpoint), which
/// writes and reads all of it.
#[derive(Clone)]
pub struct Tracker {
    pub(crate) options: Options,
    /// Fixed by the edge noise or prior, or by the first step.
    pub(crate) d_e: Option<usize>,
    pub(crate) d_v: usize,
    pub(crate) k: usize,
    pub(crate) tree: Tree,
    /// Leaves in tree (Algorithm 1) order, with their normalised log-posteriors.
    pub(crate) leaves: Vec<NodeId>,
    pub(crate) log_post: Vec<f64>,
    /// Best first (score, then the order they were dropped in).
    pub(crate) dormant: Vec<Dormant>,
    pub(crate) history: History,
    pub(crate) workers: Workers,
}

/// What a tracker runs with but is not its state: the thread pool and the buffers of the
/// expansion's runs. A clone shares the pool and starts with fresh buffers.
#[derive(Default)]
pub(crate) struct Workers {
    pool: OnceLock<Arc<rayon::ThreadPool>>,
    runs: Vec<Run>,
}

impl Clone for Workers {
    fn clone(&self) -> Self {
        Workers {
            pool: self.pool.clone(),
            runs: Vec::new(),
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

impl Tracker {
    pub fn new(
        initial_degree: i64,
        initial_vertex_measurement: &[f64],
        options: Options,
    ) -> Result<Self> {
        let degree = check_degree("initial_degree", initial_degree)?;
        let z_v0 = initial_vertex_measurement;
        check_vector("initial_vertex_measurement", z_v0, None)?;
        options.vertex_dim_fits(z_v0.len())?;
        options.validate()?;
        let d_e = options.edge_dim()?;
        let tree = Tree::new(degree, z_v0, d_e.unwrap_or(0));
        let history = History::new(z_v0, options.fits_priors());
        Ok(Tracker {
            leaves: vec![tree.root()],
            log_post: vec![0.0],
            tree,
            options,
            d_e,
            d_v: z_v0.len(),
            k: 0,
            dormant: Vec::new(),
            history,
            workers: Workers::default(),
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
    /// Dormant branches kept for revival.
    pub fn num_dormant(&self) -> usize {
        self.dormant.len()
    }
    pub fn edge_dim(&self) -> Option<usize> {
        self.d_e
    }
    pub fn vertex_dim(&self) -> usize {
        self.d_v
    }
    /// Nodes alive in the tree: the leaves, the dormant branches and their ancestors.
    pub fn num_nodes(&self) -> usize {
        self.tree.num_nodes()
    }
    /// Memory the hypothesis tree holds.
    pub fn memory(&self) -> Memory {
        self.tree.memory()
    }

    fn threads(&self) -> usize {
        match self.options.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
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
        }
        let inputs = Inputs {
            u,
            degree: degree as u32,
            z_e,
            z_v,
        };
        let fit = self.options.fits_priors();
        self.history.push(&inputs, fit);
        let result = self.advance(interrupted);
        if result.is_err() {
            self.history.pop(z_e.len(), self.d_v);
            if fixing_dim {
                self.workers.runs.clear();
                self.d_e = None;
                self.tree.set_edge_dim(0);
            }
        }
        result
    }

    /// Step `k + 1`, whose inputs are the last of the history; revives when it leaves no
    /// leaf and revival is on.
    fn advance(&mut self, interrupted: &mut dyn FnMut() -> bool) -> Result<StepReport> {
        let target = self.k + 1;
        let lost = match self.pass(interrupted) {
            Ok(done) => return Ok(self.unless_collapsed(done, interrupted)),
            Err(Failure::Error(e)) => return Err(e),
            Err(Failure::Lost(lost)) => lost,
        };
        let Some(budget) = self.options.revival else {
            return Err(lost.error);
        };
        if self.dormant.is_empty() {
            return Err(lost.error);
        }
        // Revival changes the tree; a revival that finds nothing must leave it as it was.
        let before = self.clone();
        let result = self.revive(*lost, target, budget, interrupted);
        if result.is_err() {
            *self = before;
        }
        result
    }

    /// `report`'s step, completed, with the collapse revival when its best leaf's fit
    /// collapsed (docs/beyond-the-paper.md); abandoned (the step as it completed) when a
    /// replay pass fails otherwise than by losing its leaves.
    fn unless_collapsed(
        &mut self,
        Passed { report, best_gain }: Passed,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> StepReport {
        let Some(c) = self.options.collapse else {
            return report;
        };
        if self.dormant.is_empty() || best_gain >= -c {
            return report;
        }
        let before = self.clone();
        match self.revive_all(report, interrupted) {
            Ok(r) => r,
            Err(_) => {
                *self = before;
                report
            }
        }
    }

    /// Replay the whole dormant set to the current step and add its leaves to the step's.
    fn revive_all(
        &mut self,
        mut report: StepReport,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        let k = self.k;
        let dormant = std::mem::take(&mut self.dormant);
        let own = std::mem::take(&mut self.leaves);
        self.log_post.clear();
        let j0 = dormant.iter().map(|d| d.step).min().unwrap_or(k);
        let at = |i: usize| dormant.iter().filter(move |d| d.step == i).map(|d| d.node);
        let mut passes = 0u64;
        for i in j0..k {
            self.leaves.extend(at(i));
            if self.leaves.is_empty() {
                continue;
            }
            self.log_post = vec![0.0; self.leaves.len()];
            self.k = i;
            passes += 1;
            match self.pass(interrupted) {
                Ok(_) => {}
                Err(Failure::Lost(_)) => self.abandon_leaves(),
                Err(Failure::Error(e)) => return Err(e),
            }
        }
        self.k = k;
        let replayed: Vec<NodeId> = std::mem::take(&mut self.leaves)
            .into_iter()
            .chain(at(k))
            .collect();
        let mut leaves: Vec<NodeId> = own.into_iter().chain(replayed).collect();
        let ln_k = (k as f64).ln();
        let scores: Vec<f64> = leaves
            .iter()
            .map(|&l| {
                let n = self.tree.node(l);
                score(n.log_lik, n.extent.vertices, ln_k)
            })
            .collect();
        let mut posts = log_normalise_posts(&scores);
        if let Some(max) = self.options.max_hypotheses.filter(|&m| leaves.len() > m) {
            let keep = keep_best(&posts, max);
            let (mut kept, mut kept_posts) = (Vec::with_capacity(max), Vec::with_capacity(max));
            for (j, (&leaf, &p)) in leaves.iter().zip(&posts).enumerate() {
                if keep[j] {
                    kept.push(leaf);
                    kept_posts.push(p);
                } else {
                    self.tree.release(leaf, true);
                    report.pruned_limit += 1;
                }
            }
            leaves = kept;
            posts = log_normalise_posts(&kept_posts);
        }
        let tips: Vec<NodeId> = self.dormant.iter().map(|d| d.node).collect();
        self.tree.fold_chains(leaves.iter().copied().chain(tips));
        report.revivals += dormant.len() as u64;
        report.replayed += passes;
        report.leaves = leaves.len() as u64;
        self.leaves = leaves;
        self.log_post = posts;
        Ok(report)
    }

    /// Revive dormant branches and replay from them until step `target` has leaves.
    fn revive(
        &mut self,
        mut lost: Lost,
        target: usize,
        budget: usize,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        let mut revivals = 0u64;
        let mut replayed = 0u64;
        loop {
            let mut last = lost.report;
            self.abandon_leaves();
            if self.dormant.is_empty() || revivals == budget as u64 {
                return Err(lost.error);
            }
            let d = self.dormant.remove(0);
            revivals += 1;
            self.leaves = vec![d.node];
            self.log_post = vec![0.0];
            self.k = d.step;
            let mut failed = None;
            while self.k < target {
                replayed += 1;
                match self.pass(interrupted) {
                    Ok(done) => last = done.report,
                    Err(Failure::Error(e)) => return Err(e),
                    Err(Failure::Lost(again)) => {
                        failed = Some(again);
                        break;
                    }
                }
            }
            match failed {
                Some(again) => lost = *again,
                None => {
                    last.step = target;
                    last.revivals = revivals;
                    last.replayed = replayed;
                    last.leaves = self.leaves.len() as u64;
                    return Ok(last);
                }
            }
        }
    }

    /// Release the current leaves that have no live children: a revival replaces them.
    fn abandon_leaves(&mut self) {
        for &leaf in &self.leaves {
            if self.tree.node(leaf).live_children() == 0 {
                self.tree.release(leaf, true);
            }
        }
        self.leaves.clear();
        self.log_post.clear();
    }

    /// One pass of step `k + 1` (inputs from the history): expand, score, prune, commit.
    /// On failure nothing in the tree changed.
    fn pass(
        &mut self,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> std::result::Result<Passed, Failure> {
        let k = self.k + 1;
        let d_e = self.d_e.expect("fixed before the first pass");
        let inputs = self.history.inputs(k, d_e, self.d_v);
        let moments = (
            &self.history.edge_moments[..],
            &self.history.vertex_moments[..],
        );
        let model = StepModel::new(&self.options, k, inputs.z_e, inputs.z_v, moments);
        let mut runs = std::mem::take(&mut self.workers.runs);
        let result = self
            .expand_all(&mut runs, &model, &inputs, interrupted)
            .map_err(Failure::Error)
            .and_then(|()| {
                let broods: Vec<&Brood> = runs.iter().map(|r| &r.brood).collect();
                self.settle(k, &model, &broods)
            });
        self.workers.runs = runs;
        result
    }

    /// Expand every leaf: on this thread for small steps, else in contiguous runs of
    /// leaves on the thread pool while this thread watches `interrupted`.
    fn expand_all(
        &self,
        runs: &mut Vec<Run>,
        model: &StepModel,
        inputs: &Inputs<'_>,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<()> {
        let k = self.k + 1;
        let n = self.leaves.len();
        let threads = self.threads();
        let job = Job {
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
        runs.truncate(count);
        while runs.len() < count {
            runs.push(Run::new(&self.tree, inputs.z_e.len(), self.d_v));
        }
        let bounds = |r: usize| r * n / count..(r + 1) * n / count;
        if count == 1 {
            let mut check = || interrupted();
            return job
                .run(&mut runs[0], bounds(0), &mut check)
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
        let (job, stop) = (&job, &stop);
        // The pool works while this thread watches `interrupted`, which may only be asked
        // here (it may need the caller's thread, as Python's signal check does).
        let done = std::thread::scope(|s| {
            s.spawn(move || {
                use rayon::prelude::*;
                let done = pool.install(|| {
                    runs.par_iter_mut().enumerate().all(|(r, run)| {
                        let mut check = || stop.load(Ordering::Relaxed);
                        job.run(run, bounds(r), &mut check)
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

    /// The serial half of a pass: normalise, apply the posterior test and the limit, and
    /// write the survivors and the kept dormant branches into the tree.
    fn settle(
        &mut self,
        k: usize,
        model: &StepModel,
        broods: &[&Brood],
    ) -> std::result::Result<Passed, Failure> {
        let mut report = StepReport {
            step: k,
            ..StepReport::default()
        };
        for b in broods {
            report.add_counts(&b.report);
        }
        let stride = self.d_e.unwrap_or(0) + self.d_v;
        let revival = self.options.revival.is_some();
        let lost = |reason: &str| Error::TrackingLost {
            step: k,
            reason: reason.to_string(),
        };
        // Posterior (MODEL.md 5): log L - N log k, normalised over every child that passed
        // tests 1-3, including those already known to fail test 4; summed in leaf order.
        let scored: usize = broods.iter().map(|b| b.scores.len()).sum();
        // A failed pass keeps nothing: its children have no normaliser to be scored with.
        let failure = |error: Error, report| Failure::Lost(Box::new(Lost { error, report }));
        if scored == 0 {
            return Err(failure(
                lost("every child failed the degree, gate or planarity test"),
                report,
            ));
        }
        let Some(normaliser) =
            Normaliser::of(|| broods.iter().flat_map(|b| b.scores.iter().copied()))
        else {
            return Err(failure(
                lost("every hypothesis has zero likelihood"),
                report,
            ));
        };
        let normalise = |score: f64| normaliser.log_posterior(score);
        // Every child as (brood, index in it), survivors and candidates for dormancy.
        let mut survivors: Vec<(usize, usize)> = Vec::new();
        let mut posts = Vec::new();
        let mut candidates: Vec<Candidate> = Vec::new();
        for (bi, b) in broods.iter().enumerate() {
            for (i, kid) in b.kids.iter().enumerate() {
                let p = normalise(kid.score);
                if p >= model.ln_tau {
                    survivors.push((bi, i));
                    posts.push(p);
                } else if revival {
                    candidates.push(Candidate::from_kid(
                        kid,
                        &b.means[i * stride..(i + 1) * stride],
                        p,
                    ));
                }
            }
            if revival {
                for (kid, means) in &b.spare {
                    candidates.push(Candidate::from_kid(kid, means, normalise(kid.score)));
                }
            }
        }
        report.pruned_posterior = (scored - survivors.len()) as u64;
        if survivors.is_empty() {
            return Err(failure(
                lost("the posterior test removed every hypothesis"),
                report,
            ));
        }
        if let Some(max_h) = self.options.max_hypotheses.filter(|&m| survivors.len() > m) {
            if self.options.on_limit == OnLimit::Raise {
                return Err(Failure::Error(Error::LimitExceeded {
                    step: k,
                    leaves: survivors.len(),
                    max: max_h,
                }));
            }
            let keep = keep_best(&posts, max_h);
            let mut kept = Vec::with_capacity(max_h);
            let mut kept_posts = Vec::with_capacity(max_h);
            for (j, (&(bi, i), &p)) in survivors.iter().zip(&posts).enumerate() {
                if keep[j] {
                    kept.push((bi, i));
                    kept_posts.push(p);
                } else if revival {
                    let kid = &broods[bi].kids[i];
                    let means = &broods[bi].means[i * stride..(i + 1) * stride];
                    candidates.push(Candidate::from_kid(kid, means, p));
                }
            }
            report.pruned_limit = (survivors.len() - kept.len()) as u64;
            survivors = kept;
            posts = kept_posts;
            posts = log_normalise_posts(&posts);
        } else if report.pruned_posterior > 0 {
            posts = log_normalise_posts(&posts);
        }

        // Commit: nothing below can fail.
        let mut leaves = Vec::with_capacity(survivors.len());
        let mut best_gain = f64::NEG_INFINITY;
        for &(bi, i) in &survivors {
            let b = &broods[bi];
            let kid = &b.kids[i];
            let gain = kid.spec.log_lik - self.tree.node(kid.spec.parent).log_lik;
            best_gain = best_gain.max(gain);
            leaves.push(
                self.tree
                    .add_child(kid.spec.clone(), &b.means[i * stride..(i + 1) * stride]),
            );
        }
        candidates.sort_by_key(|c| c.pos);
        self.admit(candidates, k);
        for &old in &self.leaves {
            if self.tree.node(old).live_children() == 0 {
                self.tree.release(old, true);
            }
        }
        let dormant: Vec<NodeId> = self.dormant.iter().map(|d| d.node).collect();
        self.tree.fold_chains(leaves.iter().copied().chain(dormant));
        report.leaves = leaves.len() as u64;
        self.leaves = leaves;
        self.log_post = posts;
        self.k = k;
        Ok(Passed { report, best_gain })
    }

    /// Merge the candidates dropped at step `step` (in child order) into the dormant set,
    /// keep the best `revival` of all, and write the new ones that stay into the tree.
    fn admit(&mut self, candidates: Vec<Candidate>, step: usize) {
        let Some(budget) = self.options.revival else {
            return;
        };
        if candidates.is_empty() {
            return;
        }
        // Existing entries first: a stable sort then ranks ties by the order of dropping.
        let mut all: Vec<(f64, Option<Dormant>, Option<Candidate>)> = self
            .dormant
            .drain(..)
            .map(|d| (d.score, Some(d), None))
            .chain(candidates.into_iter().map(|c| (c.score, None, Some(c))))
            .collect();
        all.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut kept = Vec::with_capacity(budget.min(all.len()));
        let mut evicted = Vec::new();
        for (j, (score, old, new)) in all.into_iter().enumerate() {
            match (old, new, j < budget) {
                (Some(d), _, true) => kept.push(d),
                (Some(d), _, false) => evicted.push(d.node),
                (None, Some(c), true) => {
                    let node = self.tree.add_child(c.spec, &c.means);
                    kept.push(Dormant { node, step, score });
                }
                _ => {}
            }
        }
        for node in evicted {
            self.tree.release(node, true);
        }
        self.dormant = kept;
    }

    /// Leaf indices, most probable first; ties keep tree (Algorithm 1) order.
    pub fn ranking(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.leaves.len()).collect();
        order.sort_by(|&a, &b| self.log_post[b].total_cmp(&self.log_post[a]));
        order
    }

    /// The `top` most probable leaves (all when `None`) with their maps, most probable first.
    pub fn hypotheses(&self, top: Option<usize>) -> Vec<Hypothesis> {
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
        let mut cursor = Cursor::new(&self.tree);
        for (i, rank) in chosen {
            out[rank] = Some(self.materialise(&mut cursor, self.leaves[i], self.log_post[i]));
        }
        out.into_iter()
            .map(|h| h.expect("every rank is filled"))
            .collect()
    }

    pub(crate) fn materialise(
        &self,
        cursor: &mut Cursor,
        tip: NodeId,
        log_posterior: f64,
    ) -> Hypothesis {
        cursor.goto_parent(&self.tree, tip);
        cursor.apply_leaf(&self.tree, tip);
        let node = self.tree.node(tip);
        Hypothesis {
            vertex: node.vertex,
            arrival_edge: node.arrival,
            log_likelihood: node.log_lik,
            log_posterior,
            map: cursor.map().snapshot(),
        }
    }
}

/// A completed pass: its report, and its best leaf's log-likelihood gain (for `collapse`).
struct Passed {
    report: StepReport,
    best_gain: f64,
}

/// Why a pass failed: lost (revival may help) or anything else.
enum Failure {
    Lost(Box<Lost>),
    Error(Error),
}

struct Lost {
    error: Error,
    report: StepReport,
}

/// A child dropped by a risky test, with its score at the step it was dropped.
struct Candidate {
    spec: ChildSpec,
    means: Vec<f64>,
    score: f64,
    pos: u64,
}

impl Candidate {
    fn from_kid(kid: &Kid, means: &[f64], score: f64) -> Self {
        Candidate {
            spec: kid.spec.clone(),
            means: means.to_vec(),
            score,
            pos: kid.pos,
        }
    }
}

fn log_normalise_posts(posts: &[f64]) -> Vec<f64> {
    crate::scoring::log_normalise(posts).expect("the best survivor has a finite log")
}

/// Which of the leaves (tree order) are among the `max` most probable; ties rank in tree
/// order.
fn keep_best(posts: &[f64], max: usize) -> Vec<bool> {
    let mut order: Vec<usize> = (0..posts.len()).collect();
    order.sort_by(|&a, &b| posts[b].total_cmp(&posts[a]));
    let mut keep = vec![false; posts.len()];
    for &i in &order[..max] {
        keep[i] = true;
    }
    keep
}

/// A child that passed tests 1-3 (or, for revival, a dropped one), not yet in the tree.
struct Kid {
    spec: ChildSpec,
    score: f64,
    /// Position in the step's child order: leaf index, then order within the leaf.
    pos: u64,
}

/// The children of one run of leaves, in tree order.
struct Brood {
    /// Children built for the posterior test, with their new means (`stride` each).
    kids: Vec<Kid>,
    means: Vec<f64>,
    /// The score of every child that passed tests 1-3, built or not.
    scores: Vec<f64>,
    /// Revival candidates that are not kids: gated children that pass the certain tests,
    /// and children certain to fail the posterior test. The best `revival` are enough.
    spare: Vec<(Kid, Vec<f64>)>,
    report: StepReport,
    best: f64,
}

/// What one run of leaves needs, kept from step to step so that large steps reuse their
/// buffers rather than fault in fresh memory.
struct Run {
    cursor: Cursor,
    scratch: Scratch,
    brood: Brood,
}

impl Run {
    fn new(tree: &Tree, d_e: usize, d_v: usize) -> Self {
        Run {
            cursor: Cursor::new(tree),
            scratch: Scratch::new(d_e, d_v),
            brood: Brood {
                kids: Vec::new(),
                means: Vec::new(),
                scores: Vec::new(),
                spare: Vec::new(),
                report: StepReport::default(),
                best: f64::NEG_INFINITY,
            },
        }
    }
}

impl Brood {
    fn clear(&mut self) {
        self.kids.clear();
        self.means.clear();
        self.scores.clear();
        self.spare.clear();
        self.report = StepReport::default();
        self.best = f64::NEG_INFINITY;
    }
}

/// One step's expansion of a run of leaves; shared by every thread.
struct Job<'a> {
    tree: &'a Tree,
    options: &'a Options,
    model: &'a StepModel,
    inputs: &'a Inputs<'a>,
    leaves: &'a [NodeId],
}

impl Job<'_> {
    /// Expand `range` of the leaves; `None` when `stop` said so.
    /// Expand `range` of the leaves into `run.brood`; false when `stop` said so.
    fn run(
        &self,
        run: &mut Run,
        range: std::ops::Range<usize>,
        stop: &mut dyn FnMut() -> bool,
    ) -> bool {
        let Run {
            cursor,
            scratch,
            brood,
        } = run;
        brood.clear();
        cursor.reset(self.tree);
        for (n, i) in range.enumerate() {
            if n % INTERRUPT_EVERY == INTERRUPT_EVERY - 1 && stop() {
                return false;
            }
            let leaf = self.leaves[i];
            cursor.goto_parent(self.tree, leaf);
            let mut out = Offer {
                brood,
                job: self,
                parent: leaf,
                pos: (i as u64) << 32,
            };
            expand(self, cursor, leaf, scratch, &mut out);
        }
        true
    }
}

/// Where one leaf's children go.
struct Offer<'b, 'a> {
    brood: &'b mut Brood,
    job: &'b Job<'a>,
    parent: NodeId,
    pos: u64,
}

impl Offer<'_, '_> {
    fn score(&self, log_lik: f64, extent: Extent) -> f64 {
        self.job.model.score(log_lik, extent)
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
        let b = &mut *self.brood;
        b.best = b.best.max(score);
        b.scores.push(score);
        let ln_tau = self.job.model.ln_tau;
        // With the test off, build everything: `-inf - -inf` is NaN, which compares false.
        if ln_tau == f64::NEG_INFINITY || score - b.best >= ln_tau {
            b.kids.push(Kid { spec, score, pos });
            b.means.extend_from_slice(em);
            b.means.extend_from_slice(vm);
        } else {
            self.spare(Kid { spec, score, pos }, em, vm);
        }
    }

    /// A child the gate dropped that the certain tests keep: a revival candidate.
    fn gated(&mut self, spec: ChildSpec, em: &[f64], vm: &[f64]) {
        let pos = self.next_pos();
        let score = self.score(spec.log_lik, spec.extent);
        self.spare(Kid { spec, score, pos }, em, vm);
    }

    fn spare(&mut self, kid: Kid, em: &[f64], vm: &[f64]) {
        let Some(budget) = self.job.options.revival else {
            return;
        };
        let spare = &mut self.brood.spare;
        spare.push((kid, [em, vm].concat()));
        if spare.len() >= budget.saturating_mul(2) {
            // The best `budget` of a run hold every one of it the dormant set could keep.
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

/// Per-run buffers for the new means, so the expansion allocates nothing per child.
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

/// Algorithm 1 for one leaf and each of its departures, with the degree, gate and
/// planarity tests applied as children are made.
fn expand(
    job: &Job<'_>,
    cursor: &mut Cursor,
    leaf: NodeId,
    scratch: &mut Scratch,
    out: &mut Offer<'_, '_>,
) {
    let (opts, model, inp) = (job.options, job.model, job.inputs);
    let node = job.tree.node(leaf);
    let (v, alpha, ll, ext) = (node.vertex, node.arrival, node.log_lik, node.extent);

    // The departures, distinct slots with their log-probabilities. Most leaves only move:
    // look the departures up without writing the leaf into the map.
    let mut departures: [(u32, f64); 3] = [(0, 0.0); 3];
    let mut n_dep = 0;
    let view = cursor.view(job.tree, leaf);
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
            moved(job, &view, s, ln_p, base, scratch, out);
        }
        return;
    }
    // An unexplored departure needs the whole map.
    cursor.apply_leaf(job.tree, leaf);
    for &(s, ln_p) in departures {
        let view = cursor.plain_view();
        if view.slot(s).0 != UNEXPLORED {
            moved(job, &view, s, ln_p, base, scratch, out);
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
        closures(job, cursor, &at, scratch, out);
    }
}

/// The one child of a departure by the explored global slot `s`: moved along its edge.
fn moved(
    job: &Job<'_>,
    view: &View<'_>,
    s: u32,
    ln_p: f64,
    (ll, ext): (f64, Extent),
    scratch: &mut Scratch,
    out: &mut Offer<'_, '_>,
) {
    let (opts, model, inp) = (job.options, job.model, job.inputs);
    let gated = |d2: f64| opts.gate.is_some_and(|g| d2 > g);
    let (t, e) = view.slot(s);
    out.brood.report.created += 1;
    let w = view.owner(t);
    let there = view.vertex(w);
    if opts.degree_test && there.degree != inp.degree {
        out.brood.report.pruned_degree += 1;
        out.skip();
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
    let spec = out.spec(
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
        out.brood.report.pruned_gate += 1;
        if opts.revival.is_some() {
            out.gated(spec, &scratch.edge_mean, &scratch.vertex_mean);
        } else {
            out.skip();
        }
        return;
    }
    out.passed(spec, &scratch.edge_mean, &scratch.vertex_mean);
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
    job: &Job<'_>,
    cursor: &Cursor,
    at: &Departure,
    scratch: &mut Scratch,
    out: &mut Offer<'_, '_>,
) {
    let (v, deg_v, off_v, s) = (at.v, at.degree, at.offset, at.slot);
    let (ll, ln_p, ext) = (at.log_lik, at.ln_p, at.extent);
    let (opts, model, inp) = (job.options, job.model, job.inputs);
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
    out.brood.report.created += 1 + candidates;

    let spec = out.spec(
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
    out.passed(spec, inp.z_e, inp.z_v);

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
                out.brood.report.pruned_gate += 1;
                if !revival {
                    out.skip();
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
                        out.brood.report.pruned_planarity += 1;
                    }
                    out.skip();
                    continue;
                }
            }
            let spec = out.spec(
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
                out.gated(spec, inp.z_e, &scratch.vertex_mean);
            } else {
                out.passed(spec, inp.z_e, &scratch.vertex_mean);
            }
        }
    }
    out.brood.report.pruned_degree += candidates - tested;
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
