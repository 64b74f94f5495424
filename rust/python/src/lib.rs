//! Python bindings of `topo_slam_core`: the `topo_slam._core` extension module.
//!
//! Conversion of Python arguments and of core errors happens here and nowhere else, so
//! every bad input reaches Python as a `ValueError` or `TypeError` that names its argument.

use std::time::{Duration, Instant};

mod convert;

use convert::Given;
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use topo_slam_core as core;

create_exception!(
    topo_slam,
    TrackingLost,
    PyRuntimeError,
    "No hypothesis survived a step; the tracker is left at its last completed step."
);
create_exception!(
    topo_slam,
    HypothesisLimitExceeded,
    PyRuntimeError,
    "A step would exceed max_hypotheses with on_limit='raise'; the tracker is left at its last completed step."
);

/// The one place where core errors become Python exceptions.
pub(crate) fn to_py(err: core::Error) -> PyErr {
    match err {
        e @ core::Error::InvalidArgument { .. } => PyValueError::new_err(e.to_string()),
        e @ core::Error::TrackingLost { .. } => TrackingLost::new_err(e.to_string()),
        e @ core::Error::LimitExceeded { .. } => HypothesisLimitExceeded::new_err(e.to_string()),
        e @ core::Error::Interrupted { .. } => PyKeyboardInterrupt::new_err(e.to_string()),
    }
}

/// What one step did.
#[pyclass(module = "topo_slam", frozen, get_all, eq, skip_from_py_object)]
#[derive(Clone, PartialEq)]
pub struct StepReport {
    /// The step number (1 for the first step).
    step: usize,
    /// Children made by expansion, before any test.
    created: u64,
    pruned_degree: u64,
    pruned_gate: u64,
    pruned_planarity: u64,
    pruned_posterior: u64,
    /// Leaves cut by `max_hypotheses` (the least probable).
    pruned_limit: u64,
    /// Leaves after the step.
    leaves: u64,
    /// Dormant branches revived during the step (`revival`).
    revivals: u64,
    /// Steps re-run from revived branches.
    replayed: u64,
}

impl From<core::StepReport> for StepReport {
    fn from(r: core::StepReport) -> Self {
        StepReport {
            step: r.step,
            created: r.created,
            pruned_degree: r.pruned_degree,
            pruned_gate: r.pruned_gate,
            pruned_planarity: r.pruned_planarity,
            pruned_posterior: r.pruned_posterior,
            pruned_limit: r.pruned_limit,
            leaves: r.leaves,
            revivals: r.revivals,
            replayed: r.replayed,
        }
    }
}

#[pymethods]
impl StepReport {
    fn __repr__(&self) -> String {
        format!(
            "StepReport(step={}, created={}, pruned_degree={}, pruned_gate={}, pruned_planarity={}, pruned_posterior={}, pruned_limit={}, leaves={}, revivals={}, replayed={})",
            self.step,
            self.created,
            self.pruned_degree,
            self.pruned_gate,
            self.pruned_planarity,
            self.pruned_posterior,
            self.pruned_limit,
            self.leaves,
            self.revivals,
            self.replayed
        )
    }
}

/// One leaf of the tree: a map, the robot's place in it, and its scores. A snapshot: it
/// does not change when the tracker steps on.
#[pyclass(module = "topo_slam", frozen)]
pub struct Hypothesis {
    h: core::Hypothesis,
    d_e: usize,
    d_v: usize,
}

#[pymethods]
impl Hypothesis {
    #[getter]
    fn vertex(&self) -> u32 {
        self.h.vertex
    }
    /// The slot of `vertex` the robot arrived by.
    #[getter]
    fn arrival_edge(&self) -> u32 {
        self.h.arrival_edge
    }
    #[getter]
    fn log_likelihood(&self) -> f64 {
        self.h.log_likelihood
    }
    #[getter]
    fn log_posterior(&self) -> f64 {
        self.h.log_posterior
    }
    #[getter]
    fn posterior(&self) -> f64 {
        self.h.log_posterior.exp()
    }
    #[getter]
    fn num_vertices(&self) -> usize {
        self.h.map.slots.len()
    }
    #[getter]
    fn num_edges(&self) -> usize {
        self.h.map.edges.len()
    }
    /// Per vertex, per slot (counter-clockwise from slot 0): `None` (unexplored) or the twin
    /// `(vertex, slot)`.
    #[getter]
    fn slots<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let rows = self
            .h
            .map
            .slots
            .iter()
            .map(|row| PyTuple::new(py, row.iter().copied()))
            .collect::<PyResult<Vec<_>>>()?;
        PyTuple::new(py, rows)
    }
    /// Per edge in creation order: `(x, s, w, t)`, first departed by slot `s` of `x`.
    #[getter]
    fn edges<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.h.map.edges.iter().copied())
    }
    #[getter]
    fn degrees<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.h.map.slots.iter().map(Vec::len))
    }
    /// `(num_vertices, d_v)` running means of the vertex measurements.
    #[getter]
    fn vertex_means<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix(py, &self.h.map.vertex_means, self.d_v)
    }
    #[getter]
    fn vertex_counts<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_slice(py, &self.h.map.vertex_counts)
    }
    /// `(num_edges, d_e)` running means of the edge measurements, edges in creation order.
    #[getter]
    fn edge_means<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix(py, &self.h.map.edge_means, self.d_e)
    }
    #[getter]
    fn edge_counts<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_slice(py, &self.h.map.edge_counts)
    }
    /// `(slots, vertex, arrival_edge)`: the identity of map and state, hashable.
    fn key<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let me = slf.get();
        let slots = me.slots(slf.py())?;
        PyTuple::new(
            slf.py(),
            [
                slots.into_any(),
                me.h.vertex.into_pyobject(slf.py())?.into_any(),
                me.h.arrival_edge.into_pyobject(slf.py())?.into_any(),
            ],
        )
    }
    /// The map as a `networkx.MultiGraph` (see `topo_slam.export.to_networkx`).
    fn to_networkx<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        slf.py()
            .import("topo_slam.export")?
            .call_method1("to_networkx", (slf,))
    }
    fn __repr__(&self) -> String {
        format!(
            "Hypothesis(num_vertices={}, num_edges={}, vertex={}, arrival_edge={}, posterior={:.6e})",
            self.h.map.slots.len(),
            self.h.map.edges.len(),
            self.h.vertex,
            self.h.arrival_edge,
            self.h.log_posterior.exp()
        )
    }
}

fn matrix<'py>(py: Python<'py>, data: &[f64], cols: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let rows = data.len().checked_div(cols).unwrap_or(0);
    PyArray1::from_slice(py, data).reshape([rows, cols])
}

/// Multi-hypothesis topological SLAM on edge-ordered graphs (Tully et al., IROS 2009).
#[pyclass(module = "topo_slam", name = "TopoSlam")]
pub struct TopoSlam {
    tracker: core::Tracker,
}

impl TopoSlam {
    fn from_checkpoint(py: Python<'_>, bytes: &[u8], threads: usize) -> PyResult<Self> {
        py.detach(|| core::Tracker::from_bytes(bytes, threads))
            .map(|tracker| TopoSlam { tracker })
            .map_err(to_py)
    }

    /// Materialising leaves is heavy (their maps), so it runs with the GIL released.
    fn leaves(&mut self, py: Python<'_>, top: Option<usize>) -> Vec<Hypothesis> {
        let (d_e, d_v) = (
            self.tracker.edge_dim().unwrap_or(0),
            self.tracker.vertex_dim(),
        );
        let tracker = &self.tracker;
        py.detach(|| tracker.hypotheses(top))
            .into_iter()
            .map(|h| Hypothesis { h, d_e, d_v })
            .collect()
    }
}

/// Cutting hypotheses to `max_hypotheses` may drop the truth: never silently. The step has
/// completed when this warns, so where warnings are errors, the error comes after it.
fn warn_if_cut(py: Python<'_>, reports: &[core::StepReport]) -> PyResult<()> {
    let cut: u64 = reports.iter().map(|r| r.pruned_limit).sum();
    if cut == 0 {
        return Ok(());
    }
    let steps = reports.iter().filter(|r| r.pruned_limit > 0).count();
    let msg = format!(
        "max_hypotheses cut {cut} hypotheses in {steps} step(s); see StepReport.pruned_limit"
    );
    let category = py.get_type::<pyo3::exceptions::PyRuntimeWarning>();
    PyErr::warn(py, &category, &std::ffi::CString::new(msg)?, 1)
}

/// How often heavy work looks for Ctrl-C.
const SIGNAL_CHECK: Duration = Duration::from_millis(50);

/// Run core work with the GIL released, looking for Ctrl-C (and other signals) about every
/// `SIGNAL_CHECK`, and turn its errors into Python exceptions. A signal handler's
/// exception (KeyboardInterrupt) is raised as it is; the work stops where the core says.
fn detached<T: Send>(
    py: Python<'_>,
    work: impl FnOnce(&mut dyn FnMut() -> bool) -> core::Result<T> + Send,
) -> PyResult<T> {
    let mut signal: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut last = Instant::now();
        let mut interrupted = || {
            if last.elapsed() < SIGNAL_CHECK {
                return false;
            }
            last = Instant::now();
            signal = Python::attach(|py| py.check_signals().err());
            signal.is_some()
        };
        work(&mut interrupted)
    });
    match (result, signal) {
        (Err(core::Error::Interrupted { .. }), Some(e)) => Err(e),
        (result, _) => result.map_err(to_py),
    }
}

#[pymethods]
impl TopoSlam {
    #[new]
    #[pyo3(signature = (initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise,
                        gate = Given::Default, posterior_threshold = Given::Default,
                        degree_test = Given::Default, allow_self_loops = Given::Default,
                        planarity = Given::Default, max_hypotheses = Given::Default,
                        on_limit = Given::Default, p_slip = Given::Default,
                        likelihood = Given::Default, edge_prior = Given::Default,
                        vertex_prior = Given::Default, revival = Given::Default,
                        collapse = Given::Default, threads = Given::Default),
           text_signature = "(initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise, gate=16.0, posterior_threshold=1e-06, degree_test=True, allow_self_loops=False, planarity=True, max_hypotheses=None, on_limit='keep_best', p_slip=0.0, likelihood='paper', edge_prior=None, vertex_prior=None, revival=None, collapse=None, threads=None)")]
    #[allow(clippy::too_many_arguments)]
    fn new(
        initial_degree: &Bound<'_, PyAny>,
        initial_vertex_measurement: &Bound<'_, PyAny>,
        edge_noise: &Bound<'_, PyAny>,
        vertex_noise: &Bound<'_, PyAny>,
        gate: Given<'_>,
        posterior_threshold: Given<'_>,
        degree_test: Given<'_>,
        allow_self_loops: Given<'_>,
        planarity: Given<'_>,
        max_hypotheses: Given<'_>,
        on_limit: Given<'_>,
        p_slip: Given<'_>,
        likelihood: Given<'_>,
        edge_prior: Given<'_>,
        vertex_prior: Given<'_>,
        revival: Given<'_>,
        collapse: Given<'_>,
        threads: Given<'_>,
    ) -> PyResult<Self> {
        let defaults = core::Options::new(
            core::Noise::isotropic("edge_noise", 1.0).map_err(to_py)?,
            core::Noise::isotropic("vertex_noise", 1.0).map_err(to_py)?,
        );
        let switch = |g: Given<'_>, name: &str, default: bool| match g {
            Given::Default => Ok(default),
            Given::Value(v) => convert::switch(&v, name),
        };
        let initial_degree = convert::int(initial_degree, "initial_degree")?;
        let z_v0 = convert::vector(initial_vertex_measurement, "initial_vertex_measurement")?;
        let options = core::Options {
            edge_noise: convert::noise(edge_noise, "edge_noise")?,
            vertex_noise: convert::noise(vertex_noise, "vertex_noise")?,
            gate: match gate {
                Given::Default => defaults.gate,
                Given::Value(v) if v.is_none() => None,
                Given::Value(v) => Some(convert::real(&v, "gate")?),
            },
            posterior_threshold: match posterior_threshold {
                Given::Default => defaults.posterior_threshold,
                Given::Value(v) => convert::real(&v, "posterior_threshold")?,
            },
            degree_test: switch(degree_test, "degree_test", defaults.degree_test)?,
            allow_self_loops: switch(
                allow_self_loops,
                "allow_self_loops",
                defaults.allow_self_loops,
            )?,
            planarity: switch(planarity, "planarity", defaults.planarity)?,
            max_hypotheses: optional_count(
                max_hypotheses,
                "max_hypotheses",
                "must be >= 1 (or None for no limit)",
            )?,
            on_limit: match on_limit {
                Given::Default => defaults.on_limit,
                Given::Value(v) => convert::on_limit(&v)?,
            },
            p_slip: match p_slip {
                Given::Default => defaults.p_slip,
                Given::Value(v) => convert::real(&v, "p_slip")?,
            },
            likelihood: {
                let predictive = match likelihood {
                    Given::Default => false,
                    Given::Value(v) => convert::likelihood(&v)?,
                };
                let prior = |g: Given<'_>, name: &'static str| match g {
                    Given::Value(v) if !v.is_none() => convert::prior(&v, name).map(Some),
                    _ => Ok(None),
                };
                let (edge_prior, vertex_prior) = (
                    prior(edge_prior, "edge_prior")?,
                    prior(vertex_prior, "vertex_prior")?,
                );
                if predictive {
                    core::Likelihood::Predictive {
                        edge_prior,
                        vertex_prior,
                    }
                } else if edge_prior.is_some() || vertex_prior.is_some() {
                    return Err(PyValueError::new_err(
                        "edge_prior and vertex_prior are used only with likelihood=\"predictive\"; pass it too, or drop the priors",
                    ));
                } else {
                    core::Likelihood::Paper
                }
            },
            revival: optional_count(
                revival,
                "revival",
                "is the number of dropped branches kept and must be >= 1 (or None to disable revival)",
            )?,
            collapse: match collapse {
                Given::Value(v) if !v.is_none() => Some(convert::real(&v, "collapse")?),
                _ => defaults.collapse,
            },
            threads: match &threads {
                Given::Value(v) => threads_arg(Some(v))?,
                Given::Default => 0,
            },
        };
        let tracker = core::Tracker::new(initial_degree, &z_v0, options).map_err(to_py)?;
        Ok(TopoSlam { tracker })
    }

    /// One step: leave by offset `u` from the arrival slot, arrive at a place of `degree`
    /// corridors, having measured the edge and the place.
    fn step(
        &mut self,
        py: Python<'_>,
        u: &Bound<'_, PyAny>,
        degree: &Bound<'_, PyAny>,
        edge_measurement: &Bound<'_, PyAny>,
        vertex_measurement: &Bound<'_, PyAny>,
    ) -> PyResult<StepReport> {
        let u = convert::int(u, "u")?;
        let degree = convert::int(degree, "degree")?;
        let z_e = convert::vector(edge_measurement, "edge_measurement")?;
        let z_v = convert::vector(vertex_measurement, "vertex_measurement")?;
        let tracker = &mut self.tracker;
        let report = detached(py, |interrupted| {
            tracker.step_interruptible(u, degree, &z_e, &z_v, interrupted)
        })?;
        warn_if_cut(py, std::slice::from_ref(&report))?;
        Ok(report.into())
    }

    /// Whole sequences, one row per step, in one call with the GIL released. Every row is
    /// checked first. Ctrl-C stops it within a step, leaving the tracker at the last
    /// completed step. When a step fails (or Ctrl-C stops the run), the exception's
    /// `reports` attribute holds the reports of the steps that completed.
    fn run(
        &mut self,
        py: Python<'_>,
        us: &Bound<'_, PyAny>,
        degrees: &Bound<'_, PyAny>,
        edge_measurements: &Bound<'_, PyAny>,
        vertex_measurements: &Bound<'_, PyAny>,
    ) -> PyResult<Vec<StepReport>> {
        let us = convert::ints(us, "us")?;
        let degrees = convert::ints(degrees, "degrees")?;
        let (ke, z_e) = convert::rows(edge_measurements, "edge_measurements")?;
        let (kv, z_v) = convert::rows(vertex_measurements, "vertex_measurements")?;
        for (name, n) in [("edge_measurements", ke), ("vertex_measurements", kv)] {
            if n != us.len() {
                return Err(PyValueError::new_err(format!(
                    "{name} has {n} rows but us has {} entries; pass one per step",
                    us.len()
                )));
            }
        }
        let tracker = &mut self.tracker;
        let mut done = Vec::new();
        let result = detached(py, |interrupted| {
            tracker.run(&us, &degrees, &z_e, &z_v, interrupted, &mut done)
        });
        let reports: Vec<StepReport> = done.iter().copied().map(StepReport::from).collect();
        if let Err(e) = result {
            // The tracker moved on by the completed steps: say how far.
            e.value(py).setattr("reports", reports)?;
            return Err(e);
        }
        warn_if_cut(py, &done)?;
        Ok(reports)
    }

    /// Save the whole tracker (tree, options, step count) to `path` in the versioned
    /// checkpoint format (docs/checkpoint-format.md). The file is written beside its
    /// destination and renamed over it, so a failed save never leaves half a file in
    /// place of a good one.
    fn save(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let tracker = &self.tracker;
        py.detach(|| {
            let bytes = tracker.to_bytes();
            let name = path.file_name().ok_or_else(|| {
                std::io::Error::new(std::io::ErrorKind::InvalidInput, "path names no file")
            })?;
            let mut tmp_name = std::ffi::OsString::from(".");
            tmp_name.push(name);
            tmp_name.push(format!(".{}.tmp", std::process::id()));
            let tmp = path.with_file_name(tmp_name);
            let write = || -> std::io::Result<()> {
                use std::io::Write;
                let mut f = std::fs::File::create(&tmp)?;
                f.write_all(&bytes)?;
                f.sync_all()?;
                std::fs::rename(&tmp, &path)
            };
            write().inspect_err(|_| {
                let _ = std::fs::remove_file(&tmp);
            })
        })
        .map_err(PyErr::from)
    }

    /// A tracker saved by `save`. A truncated, damaged or newer-version file raises
    /// `ValueError`.
    /// `threads` as in the constructor (checkpoints do not record it: it never changes
    /// results).
    #[staticmethod]
    #[pyo3(signature = (path, *, threads = None))]
    fn load(
        py: Python<'_>,
        path: std::path::PathBuf,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let threads = threads_arg(threads)?;
        let bytes = py.detach(|| std::fs::read(&path))?;
        Self::from_checkpoint(py, &bytes, threads)
    }

    /// Pickling (and `copy.deepcopy`) use the checkpoint format.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let py = slf.py();
        let bytes = PyBytes::new(py, &slf.borrow().tracker.to_bytes());
        Ok((slf.get_type().getattr("_from_checkpoint")?, (bytes,)))
    }

    #[staticmethod]
    fn _from_checkpoint(py: Python<'_>, data: &[u8]) -> PyResult<Self> {
        Self::from_checkpoint(py, data, 0)
    }

    /// Steps taken.
    #[getter]
    fn k(&self) -> usize {
        self.tracker.k()
    }

    fn __len__(&self) -> usize {
        self.tracker.num_leaves()
    }

    /// Leaves, most probable first; ties in tree order (the order Algorithm 1 creates
    /// them: earlier parents first, a new vertex before loop closures, closures by vertex
    /// then slot). `top` keeps only the first `top`.
    #[pyo3(signature = (top = None))]
    fn hypotheses(
        &mut self,
        py: Python<'_>,
        top: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Vec<Hypothesis>> {
        let top = match top {
            Some(t) if !t.is_none() => {
                Some(usize::try_from(convert::int(t, "top")?).map_err(|_| {
                    PyValueError::new_err("top must be >= 0 (or None for every leaf)")
                })?)
            }
            _ => None,
        };
        Ok(self.leaves(py, top))
    }

    /// The most probable leaf.
    fn best(&mut self, py: Python<'_>) -> Hypothesis {
        self.leaves(py, Some(1))
            .pop()
            .expect("a tracker always holds at least one leaf")
    }

    /// Nodes alive in the hypothesis tree: the leaves and their ancestors (single-child ones
    /// are folded away when the next step, or a read of the leaves, walks past them).
    #[getter]
    fn num_nodes(&self) -> usize {
        self.tracker.num_nodes()
    }

    /// Memory the hypothesis tree holds: ``nodes`` (alive), ``live_bytes`` (what they use)
    /// and ``allocated_bytes`` (what is allocated for them, reuse margins included).
    fn memory<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.tracker.memory();
        let d = PyDict::new(py);
        d.set_item("nodes", m.nodes)?;
        d.set_item("live_bytes", m.live_bytes)?;
        d.set_item("allocated_bytes", m.allocated_bytes)?;
        Ok(d)
    }

    #[getter]
    fn gate(&self) -> Option<f64> {
        self.tracker.options().gate
    }
    #[getter]
    fn posterior_threshold(&self) -> f64 {
        self.tracker.options().posterior_threshold
    }
    #[getter]
    fn degree_test(&self) -> bool {
        self.tracker.options().degree_test
    }
    #[getter]
    fn allow_self_loops(&self) -> bool {
        self.tracker.options().allow_self_loops
    }
    #[getter]
    fn planarity(&self) -> bool {
        self.tracker.options().planarity
    }
    #[getter]
    fn max_hypotheses(&self) -> Option<usize> {
        self.tracker.options().max_hypotheses
    }
    #[getter]
    fn p_slip(&self) -> f64 {
        self.tracker.options().p_slip
    }
    #[getter]
    fn likelihood(&self) -> &'static str {
        match self.tracker.options().likelihood {
            core::Likelihood::Paper => "paper",
            core::Likelihood::Predictive { .. } => "predictive",
        }
    }
    #[getter]
    fn revival(&self) -> Option<usize> {
        self.tracker.options().revival
    }
    /// The log-likelihood drop of the best leaf in a step that also revives, or `None`.
    #[getter]
    fn collapse(&self) -> Option<f64> {
        self.tracker.options().collapse
    }
    /// Dormant branches kept for revival now.
    #[getter]
    fn num_dormant(&self) -> usize {
        self.tracker.num_dormant()
    }
    /// Threads a large step uses (`None`: one per core). Results do not depend on it.
    #[getter]
    fn threads(&self) -> Option<usize> {
        match self.tracker.options().threads {
            0 => None,
            n => Some(n),
        }
    }
    #[getter]
    fn on_limit(&self) -> &'static str {
        match self.tracker.options().on_limit {
            core::OnLimit::KeepBest => "keep_best",
            core::OnLimit::Raise => "raise",
        }
    }
    /// Dimension of edge measurements (`None` until the first step when the edge noise is a
    /// scalar).
    #[getter]
    fn edge_dim(&self) -> Option<usize> {
        self.tracker.edge_dim()
    }
    #[getter]
    fn vertex_dim(&self) -> usize {
        self.tracker.vertex_dim()
    }

    fn __repr__(&self) -> String {
        format!(
            "TopoSlam(k={}, leaves={})",
            self.tracker.k(),
            self.tracker.num_leaves()
        )
    }
}

/// An optional count (`None` or absent: `None`); negative ones are refused with `message`,
/// 0 by the core.
fn optional_count(given: Given<'_>, name: &str, message: &str) -> PyResult<Option<usize>> {
    match given {
        Given::Value(v) if !v.is_none() => {
            let n = convert::int(&v, name)?;
            usize::try_from(n)
                .map(Some)
                .map_err(|_| PyValueError::new_err(format!("{name} {message}")))
        }
        _ => Ok(None),
    }
}

/// `threads`: `None` (0: one per core) or a count >= 1.
fn threads_arg(threads: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
    match threads {
        Some(v) if !v.is_none() => {
            let n = convert::int(v, "threads")?;
            match usize::try_from(n) {
                Ok(n) if n >= 1 => Ok(n),
                _ => Err(PyValueError::new_err(format!(
                    "threads must be >= 1 (or None for one per core), got {n}"
                ))),
            }
        }
        _ => Ok(0),
    }
}

/// Genus of a rotation system (`Hypothesis.slots` form; unexplored slots are stubs), summed
/// over its connected components: 0 iff it is planar with its edge order.
#[pyfunction]
fn genus(slots: &Bound<'_, PyAny>) -> PyResult<u32> {
    core::planarity::genus(&convert::rotation(slots)?).map_err(to_py)
}

/// Whether a rotation system (`Hypothesis.slots` form) is planar with its edge order.
#[pyfunction]
fn is_planar(slots: &Bound<'_, PyAny>) -> PyResult<bool> {
    genus(slots).map(|g| g == 0)
}

#[pymodule]
mod _core {
    #[pymodule_export]
    use super::{
        genus, is_planar, Hypothesis, HypothesisLimitExceeded, StepReport, TopoSlam, TrackingLost,
    };
}
