//! The tracker: per step, expand every leaf (Algorithm 1, MODEL.md section 3), score the
//! children (section 5) and prune them (section 4); with the options of
//! docs/beyond-the-paper.md, wrong turns, the predictive likelihood and revival.
//!
//! A step runs in two phases. The expansion (`expand`) reads the tree only: the leaves are
//! split into contiguous shards, each expanded by its own cursor (on several threads when
//! the step is large), giving the children that passed the degree, gate and planarity
//! tests (`prune`) as specifications with their scores. Then, on one thread and in leaf
//! order, the scores are normalised, the posterior test and the limit applied (`select`),
//! and only the survivors (and the dormant branches revival keeps, `revival`) are written
//! into the tree. Nothing a thread decides depends on how the leaves were split, so
//! results are the same for any thread count. `history` keeps every step's measurements.

mod expand;
mod history;
mod prune;
mod revival;
mod select;

use crate::error::{Error, Result};
use crate::geometry::{self, Layout, Sensed, StepGeometry};
use crate::map::Snapshot;
use crate::options::{check_degree, check_vector};
pub use crate::options::{OnLimit, Options, MAX_DEGREE};
use crate::scoring::{MapPrior, StepModel};
use crate::tree::{Cursor, Memory, NodeId, Tree};

use expand::ChildBatch;
pub(crate) use expand::Workers;
pub(crate) use history::History;
use history::Inputs;
use prune::Tests;
pub(crate) use revival::Dormant;

/// Children a shard keeps room for between steps: small steps reuse their buffers, a
/// large step's are given back rather than held through the steps after it.
const KEEP_CHILDREN: usize = 1 << 14;

/// Bytes of children's buffers a parallel step must give back for the allocator's free
/// memory to be returned to the system (which costs about a walk over the heap).
const TRIM_AFTER: usize = 16 << 20;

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
    /// Leaves dropped by bounded-mass pruning (`prune_mass`).
    pub pruned_mass: u64,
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
    /// Add the children another part of the step made and what each test removed.
    fn add_counts(&mut self, other: &StepReport) {
        self.created += other.created;
        self.pruned_degree += other.pruned_degree;
        self.pruned_gate += other.pruned_gate;
        self.pruned_planarity += other.pruned_planarity;
        self.pruned_posterior += other.pruned_posterior;
        self.pruned_mass += other.pruned_mass;
        self.pruned_limit += other.pruned_limit;
    }
}

/// A leaf with its whole map materialised.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    pub vertex: u32,
    pub arrival_edge: u32,
    pub log_likelihood: f64,
    /// `log p(G)` at the current step (docs/model.md 5.4, 8.7).
    pub log_prior: f64,
    pub log_posterior: f64,
    /// The map, its vertex means those of the vertex measurements alone.
    pub map: Snapshot,
    /// Per vertex, the step of its last visit (0: the start); with `odometry_drift` only.
    pub last_visits: Option<Vec<usize>>,
    /// Per vertex, its mean junction angles in the frame of its slot 0 (one per slot);
    /// with `junction_sd` only.
    pub junction_means: Option<Vec<Vec<f64>>>,
    /// Per vertex, `[direction of slot 0 in the odometry frame, its variance]` (the
    /// variance infinite until the start is revisited); with `heading` only.
    pub headings: Option<Vec<[f64; 2]>>,
}

/// The odometry and junction angles of a sequence of steps ([`Tracker::run_sensed`]), each
/// `None` or one row per step: poses `K x 3` and distances `K` row-major, junction angles
/// of every step one after another.
#[derive(Debug, Clone, Copy, Default)]
pub struct SensedRows<'a> {
    pub odometry: Option<&'a [f64]>,
    pub distance: Option<&'a [f64]>,
    pub junction_angles: Option<&'a [f64]>,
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

/// The multi-hypothesis filter: the tree of hypotheses, its leaves and their posteriors,
/// the dormant branches revival keeps, and every measurement so far.
///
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

impl Tracker {
    pub fn new(
        initial_degree: i64,
        initial_vertex_measurement: &[f64],
        options: Options,
    ) -> Result<Self> {
        Self::with_start(
            initial_degree,
            initial_vertex_measurement,
            &Sensed::default(),
            options,
        )
    }

    /// [`Tracker::new`] with what the start sensed for odometry and junction shape
    /// (docs/model.md 8.10, 8.11), read when their options are on.
    pub fn with_start(
        initial_degree: i64,
        initial_vertex_measurement: &[f64],
        start: &Sensed<'_>,
        options: Options,
    ) -> Result<Self> {
        let degree = check_degree("initial_degree", initial_degree)?;
        let z_v0 = initial_vertex_measurement;
        check_vector("initial_vertex_measurement", z_v0, None)?;
        options.vertex_dim_fits(z_v0.len())?;
        options.validate()?;
        let d_e = options.edge_dim()?;
        let mut history = History::new(z_v0, options.fits_priors());
        history.initial_degree = degree;
        history
            .track
            .push(&options, degree, start, geometry::START)?;
        let layout = Layout::of(&options, z_v0.len());
        let track = &history.track;
        let angles = layout.junction.then(|| track.angles_at(0));
        let root = layout.fresh(z_v0, 0, angles, track.poses.first().map(|p| p[2]));
        let tree = Tree::new(degree, &root, d_e.unwrap_or(0));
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

    /// Where a vertex's statistics hold what (the tree's vertex "means").
    pub(crate) fn layout(&self) -> Layout {
        Layout::of(&self.options, self.d_v)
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
        self.step_sensed(u, degree, z_e, z_v, &Sensed::default(), interrupted)
    }

    /// [`Tracker::step_interruptible`] with what the robot sensed for odometry and junction
    /// shape (docs/model.md 8.10, 8.11), read when their options are on.
    pub fn step_sensed(
        &mut self,
        u: i64,
        degree: i64,
        z_e: &[f64],
        z_v: &[f64],
        sensed: &Sensed<'_>,
        interrupted: &mut dyn FnMut() -> bool,
    ) -> Result<StepReport> {
        self.check_step(degree, z_e, z_v)?;
        self.history
            .track
            .push(&self.options, degree as u32, sensed, geometry::STEP)?;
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
        self.shrink();
        if result.is_err() {
            self.history.pop(z_e.len(), self.d_v);
            if fixing_dim {
                self.workers.shards.clear();
                self.d_e = None;
                self.tree.set_edge_dim(0);
            }
        }
        result
    }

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
        let rows = SensedRows::default();
        self.run_sensed(us, degrees, z_e, z_v, &rows, interrupted, reports)
    }

    /// [`Tracker::run`] with what every step sensed for odometry and junction shape, each
    /// row checked before the first step too.
    #[allow(clippy::too_many_arguments)]
    pub fn run_sensed(
        &mut self,
        us: &[i64],
        degrees: &[i64],
        z_e: &[f64],
        z_v: &[f64],
        sensed: &SensedRows<'_>,
        interrupted: &mut dyn FnMut() -> bool,
        reports: &mut Vec<StepReport>,
    ) -> Result<()> {
        let k = us.len();
        let checked = self.check_rows(us, degrees, z_e, z_v)?;
        // Inputs no option reads are ignored, as by `step_sensed`.
        let (odometry, junctions) = (
            self.options.odometry_drift.is_some(),
            self.options.junction_sd.is_some(),
        );
        let sensed = SensedRows {
            odometry: sensed.odometry.filter(|_| odometry),
            distance: sensed.distance.filter(|_| odometry),
            junction_angles: sensed.junction_angles.filter(|_| junctions),
        };
        let rows = self.sensed_rows(degrees, &sensed)?;
        let Some((d_e, d_v)) = checked else {
            return Ok(());
        };
        reports.reserve(k);
        for (i, row) in rows.iter().enumerate() {
            if interrupted() {
                return Err(Error::Interrupted { step: self.k + 1 });
            }
            let r = self.step_sensed(
                us[i],
                degrees[i],
                &z_e[i * d_e..(i + 1) * d_e],
                &z_v[i * d_v..(i + 1) * d_v],
                row,
                interrupted,
            )?;
            reports.push(r);
        }
        Ok(())
    }

    /// Split a sequence's sensed geometry into one [`Sensed`] per step, each checked as
    /// its step will check it (on a copy of the track), so a bad row changes nothing.
    fn sensed_rows<'a>(&self, degrees: &[i64], rows: &SensedRows<'a>) -> Result<Vec<Sensed<'a>>> {
        let k = degrees.len();
        let SensedRows {
            odometry,
            distance,
            junction_angles,
        } = *rows;
        for (name, given, per_row) in [("odometry", odometry, 3), ("distance", distance, 1)] {
            if let Some(values) = given {
                if values.len() != k * per_row {
                    return Err(Error::invalid(
                        name,
                        format!(
                            "must have one row per step ({k} rows of {per_row}), got {} values",
                            values.len()
                        ),
                    ));
                }
            }
        }
        let needed: i64 = degrees.iter().sum();
        if let Some(angles) = junction_angles {
            if angles.len() as i64 != needed {
                return Err(Error::invalid(
                    "junction_angles",
                    format!("must hold every step's angles one after another ({needed}, the sum of degrees), got {}", angles.len()),
                ));
            }
        }
        let mut track = self.history.track.clone();
        let mut out = Vec::with_capacity(k);
        let mut at = 0;
        for (i, &degree) in degrees.iter().enumerate() {
            let n = degree as usize;
            let sensed = Sensed {
                odometry: odometry.map(|o| [o[3 * i], o[3 * i + 1], o[3 * i + 2]]),
                distance: distance.map(|d| d[i]),
                junction_angles: junction_angles.map(|a| &a[at..at + n]),
            };
            at += n;
            track
                .push(&self.options, degree as u32, &sensed, geometry::STEP)
                .map_err(|e| at_row(e, i))?;
            out.push(sensed);
        }
        Ok(out)
    }

    /// After a step, give back what a large step left: the children's buffers beyond
    /// [`KEEP_CHILDREN`] per shard (the tree holds the survivors) and spare room in the
    /// tree's tables. What stays is what [`Tracker::memory`] counts.
    fn shrink(&mut self) {
        let stride = self.d_e.unwrap_or(0) + self.layout().width();
        let mut given_back = 0;
        for shard in &mut self.workers.shards {
            let before = shard.heap_bytes();
            shard.batch.release(KEEP_CHILDREN, stride);
            given_back += before - shard.heap_bytes();
        }
        // The allocator keeps what is freed, resident though unused: the worker threads'
        // arenas all of it, the main one all but its top (on one thread at 2.5e5 leaves of
        // 59-place maps, 0.88 of the resident size was what `memory()` counts).
        if given_back >= TRIM_AFTER {
            crate::arena::trim_allocator();
        }
        self.tree.shrink();
        crate::arena::shrink_slack(&mut self.leaves);
        crate::arena::shrink_slack(&mut self.log_post);
    }

    /// Check every row of a sequence for [`Tracker::run`]; its measurements' dimensions,
    /// or `None` when it is empty.
    fn check_rows(
        &self,
        us: &[i64],
        degrees: &[i64],
        z_e: &[f64],
        z_v: &[f64],
    ) -> Result<Option<(usize, usize)>> {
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
            return Ok(None);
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
        Ok(Some((d_e, d_v)))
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
        let geometry = StepGeometry::new(&self.options, &self.history.track, self.d_v, k);
        let tests = Tests::new(&self.options, inputs.degree);
        let mut shards = std::mem::take(&mut self.workers.shards);
        let result = self
            .expand_all(
                &mut shards,
                (&model, geometry.as_ref()),
                &tests,
                &inputs,
                interrupted,
            )
            .map_err(Failure::Error)
            .and_then(|()| {
                let max = self.exponentiate(&mut shards);
                let batches: Vec<&ChildBatch> = shards.iter().map(|s| &s.batch).collect();
                self.settle(k, &tests, &batches, max)
            });
        self.workers.shards = shards;
        result
    }

    /// Leaf indices, most probable first; ties keep tree (Algorithm 1) order.
    pub fn ranking(&self) -> Vec<usize> {
        select::ranked(&self.log_post)
    }

    /// The leaves' log-posteriors, most probable first (the order of
    /// [`Tracker::hypotheses`]), without materialising their maps.
    pub fn log_posteriors(&self) -> Vec<f64> {
        self.ranking()
            .into_iter()
            .map(|i| self.log_post[i])
            .collect()
    }

    /// The `top` most probable leaves (all when `None`) with their maps, most probable first.
    pub fn hypotheses(&self, top: Option<usize>) -> Vec<Hypothesis> {
        let order = select::ranked_top(&self.log_post, top.unwrap_or(self.log_post.len()));
        let n = order.len();
        let mut chosen: Vec<(usize, usize)> =
            order.iter().enumerate().map(|(r, &i)| (i, r)).collect();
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
        let mut map = cursor.map().snapshot();
        let layout = self.layout();
        let (mut last_visits, mut junction_means, mut headings) = (None, None, None);
        if layout.width() > self.d_v {
            // The statistics beyond the measurement means are the geometry's state.
            let stats = std::mem::take(&mut map.vertex_means);
            let rows = stats.chunks(layout.width());
            map.vertex_means = rows.clone().flat_map(|r| &r[..self.d_v]).copied().collect();
            last_visits = layout.visit.then(|| {
                rows.clone()
                    .filter_map(|r| layout.recorded_visit(r))
                    .collect()
            });
            headings = layout.heading.then(|| {
                rows.clone()
                    .filter_map(|r| layout.heading_state(r).map(|h| [h[0], h[1]]))
                    .collect()
            });
            junction_means = layout.junction.then(|| {
                rows.zip(&map.slots)
                    .map(|(r, slots)| {
                        let means = layout.junction_means(r).unwrap_or(&[]);
                        means[..slots.len().min(means.len())].to_vec()
                    })
                    .collect()
            });
        }
        Hypothesis {
            vertex: node.vertex,
            arrival_edge: node.arrival,
            log_likelihood: node.log_lik,
            // Before the first step only the root exists: `log 1 = 0`, not `-N log 0`.
            log_prior: MapPrior::new(self.options.prior, self.k.max(1))
                .log_prior(node.extent.vertices, node.log_arrival),
            log_posterior,
            map,
            last_visits,
            junction_means,
            headings,
        }
    }

    pub fn options(&self) -> &Options {
        &self.options
    }

    /// The start's odometry pose and distance counter (with `odometry_drift` only).
    pub fn initial_odometry(&self) -> Option<(&[f64; 3], f64)> {
        let track = &self.history.track;
        track.poses.first().zip(track.distances.first().copied())
    }

    /// The start's junction angles, in the frame of slot 0 (with `junction_sd` only).
    pub fn initial_junction_angles(&self) -> Option<&[f64]> {
        let track = &self.history.track;
        self.options
            .junction_sd
            .is_some()
            .then(|| track.angles_at(0))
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

    /// Memory the tracker holds: the hypothesis tree's, and in `held_bytes` everything.
    pub fn memory(&self) -> Memory {
        use crate::arena::heap_bytes;
        let mut m = self.tree.memory();
        let h = &self.history;
        let moments: usize = h
            .edge_moments
            .iter()
            .chain(&h.vertex_moments)
            .map(|m| heap_bytes(&m.mean) + heap_bytes(&m.m2))
            .sum();
        let history = heap_bytes(&h.z_v0)
            + heap_bytes(&h.us)
            + heap_bytes(&h.degrees)
            + heap_bytes(&h.z_e)
            + heap_bytes(&h.z_v)
            + heap_bytes(&h.edge_moments)
            + heap_bytes(&h.vertex_moments)
            + moments
            + h.track.heap_bytes();
        let shards: usize = self.workers.shards.iter().map(|s| s.heap_bytes()).sum();
        m.held_bytes += heap_bytes(&self.leaves)
            + heap_bytes(&self.log_post)
            + heap_bytes(&self.dormant)
            + history
            + heap_bytes(&self.workers.shards)
            + shards;
        m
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
