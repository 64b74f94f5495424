//! Python bindings of `topo_slam_core`: the `topo_slam._core` extension module.
//!
//! Conversion of Python arguments and of core errors happens here and nowhere else, so
//! every bad input reaches Python as a `ValueError` or `TypeError` that names its argument.

use std::time::{Duration, Instant};

use numpy::{
    AllowTypeChange, PyArray1, PyArray2, PyArrayLikeDyn, PyArrayMethods, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyString, PyTuple};
use topo_slam_core as core;

create_exception!(
    topo_slam,
    TrackingLost,
    PyRuntimeError,
    "No hypothesis survived a step; the tracker is left at its last completed step."
);

/// The one place where core errors become Python exceptions.
fn to_py(err: core::Error) -> PyErr {
    match err {
        e @ core::Error::InvalidArgument { .. } => PyValueError::new_err(e.to_string()),
        e @ core::Error::TrackingLost { .. } => TrackingLost::new_err(e.to_string()),
    }
}

/// A float array of any shape from a number, a sequence or an ndarray.
fn floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let type_error = || {
        let ty = obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "?".into());
        PyTypeError::new_err(format!(
            "{name} must be a number or an array of numbers, not {ty}"
        ))
    };
    if obj.is_instance_of::<PyBool>() || obj.is_instance_of::<PyString>() {
        return Err(type_error());
    }
    let arr: PyArrayLikeDyn<'_, f64, AllowTypeChange> =
        obj.extract().map_err(|_| type_error())?;
    let view = arr.as_array();
    Ok((view.shape().to_vec(), view.iter().copied().collect()))
}

/// A measurement: a number or a 1-D array.
fn vector(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let (shape, data) = floats(obj, name)?;
    if shape.len() > 1 {
        return Err(PyValueError::new_err(format!(
            "{name} must be a number or a 1-D array, got shape {shape:?}"
        )));
    }
    Ok(data)
}

/// A noise: a scalar variance, a 1-D diagonal or a 2-D covariance matrix.
fn noise(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<core::Noise> {
    let (shape, data) = floats(obj, name)?;
    match shape.as_slice() {
        [] => core::Noise::isotropic(name, data[0]),
        [_] => core::Noise::diagonal(name, &data),
        [r, c] if r == c => core::Noise::matrix(name, *r, &data),
        _ => {
            return Err(PyValueError::new_err(format!(
                "{name} must be a variance, a 1-D diagonal or a square matrix, got shape {shape:?}"
            )))
        }
    }
    .map_err(to_py)
}

/// A row per step: `(K,)` for one-component measurements or `(K, d)`.
fn rows(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(usize, Vec<f64>)> {
    let (shape, data) = floats(obj, name)?;
    match shape.as_slice() {
        [k] => Ok((*k, data)),
        [k, _] => Ok((*k, data)),
        _ => Err(PyValueError::new_err(format!(
            "{name} must be 1-D (one value per step) or 2-D (one row per step), got shape {shape:?}"
        ))),
    }
}

/// Integers from an integer ndarray or a sequence of ints; floats are refused, not truncated.
fn ints(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<i64>> {
    if let Ok(kind) = obj.getattr("dtype").and_then(|d| d.getattr("kind")) {
        let kind: String = kind.extract()?;
        if kind != "i" && kind != "u" {
            return Err(PyTypeError::new_err(format!(
                "{name} must hold integers, got an array of dtype kind '{kind}'"
            )));
        }
        let arr: PyArrayLikeDyn<'_, i64, AllowTypeChange> = obj.extract()?;
        if arr.ndim() != 1 {
            return Err(PyValueError::new_err(format!(
                "{name} must be 1-D, got shape {:?}",
                arr.shape()
            )));
        }
        return Ok(arr.as_array().iter().copied().collect());
    }
    if obj.is_instance_of::<PyString>() {
        return Err(PyTypeError::new_err(format!(
            "{name} must be a sequence of integers, not str"
        )));
    }
    obj.extract::<Vec<i64>>()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a sequence of integers")))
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
    pruned_posterior: u64,
    /// Leaves after the step.
    leaves: u64,
}

impl From<core::StepReport> for StepReport {
    fn from(r: core::StepReport) -> Self {
        StepReport {
            step: r.step,
            created: r.created,
            pruned_degree: r.pruned_degree,
            pruned_gate: r.pruned_gate,
            pruned_posterior: r.pruned_posterior,
            leaves: r.leaves,
        }
    }
}

#[pymethods]
impl StepReport {
    fn __repr__(&self) -> String {
        format!(
            "StepReport(step={}, created={}, pruned_degree={}, pruned_gate={}, pruned_posterior={}, leaves={})",
            self.step, self.created, self.pruned_degree, self.pruned_gate, self.pruned_posterior, self.leaves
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
            .map(|row| PyTuple::new(py, row.iter().map(|t| *t)))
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
    let rows = if cols == 0 { 0 } else { data.len() / cols };
    PyArray1::from_slice(py, data).reshape([rows, cols])
}

/// Multi-hypothesis topological SLAM on edge-ordered graphs (Tully et al., IROS 2009).
#[pyclass(module = "topo_slam", name = "TopoSlam")]
pub struct TopoSlam {
    tracker: core::Tracker,
}

/// How often a long `run` looks for Ctrl-C.
const SIGNAL_CHECK: Duration = Duration::from_millis(50);

#[pymethods]
impl TopoSlam {
    #[new]
    #[pyo3(signature = (initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise,
                        gate = Some(16.0), posterior_threshold = 1e-6, degree_test = true,
                        allow_self_loops = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        initial_degree: i64,
        initial_vertex_measurement: &Bound<'_, PyAny>,
        edge_noise: &Bound<'_, PyAny>,
        vertex_noise: &Bound<'_, PyAny>,
        gate: Option<f64>,
        posterior_threshold: f64,
        degree_test: bool,
        allow_self_loops: bool,
    ) -> PyResult<Self> {
        let z_v0 = vector(initial_vertex_measurement, "initial_vertex_measurement")?;
        let options = core::Options {
            edge_noise: noise(edge_noise, "edge_noise")?,
            vertex_noise: noise(vertex_noise, "vertex_noise")?,
            gate,
            posterior_threshold,
            degree_test,
            allow_self_loops,
        };
        let tracker = core::Tracker::new(initial_degree, &z_v0, options).map_err(to_py)?;
        Ok(TopoSlam { tracker })
    }

    /// One step: leave by offset `u` from the arrival slot, arrive at a place of `degree`
    /// corridors, having measured the edge and the place.
    fn step(
        &mut self,
        py: Python<'_>,
        u: i64,
        degree: i64,
        edge_measurement: &Bound<'_, PyAny>,
        vertex_measurement: &Bound<'_, PyAny>,
    ) -> PyResult<StepReport> {
        let z_e = vector(edge_measurement, "edge_measurement")?;
        let z_v = vector(vertex_measurement, "vertex_measurement")?;
        let tracker = &mut self.tracker;
        py.detach(|| tracker.step(u, degree, &z_e, &z_v))
            .map(StepReport::from)
            .map_err(to_py)
    }

    /// Whole sequences, one row per step, in one call with the GIL released. Every row is
    /// checked first. Ctrl-C stops it within a step, leaving the tracker at the last
    /// completed step.
    fn run(
        &mut self,
        py: Python<'_>,
        us: &Bound<'_, PyAny>,
        degrees: &Bound<'_, PyAny>,
        edge_measurements: &Bound<'_, PyAny>,
        vertex_measurements: &Bound<'_, PyAny>,
    ) -> PyResult<Vec<StepReport>> {
        let us = ints(us, "us")?;
        let degrees = ints(degrees, "degrees")?;
        let (ke, z_e) = rows(edge_measurements, "edge_measurements")?;
        let (kv, z_v) = rows(vertex_measurements, "vertex_measurements")?;
        for (name, n) in [("edge_measurements", ke), ("vertex_measurements", kv)] {
            if n != us.len() {
                return Err(PyValueError::new_err(format!(
                    "{name} has {n} rows but us has {} entries; pass one per step",
                    us.len()
                )));
            }
        }
        let tracker = &mut self.tracker;
        let mut interrupt: Option<PyErr> = None;
        let result = py.detach(|| {
            let mut last = Instant::now();
            tracker.run(&us, &degrees, &z_e, &z_v, |_| {
                if last.elapsed() < SIGNAL_CHECK {
                    return true;
                }
                last = Instant::now();
                interrupt = Python::attach(|py| py.check_signals().err());
                interrupt.is_none()
            })
        });
        if let Some(e) = interrupt {
            return Err(e);
        }
        result
            .map(|r| r.into_iter().map(StepReport::from).collect())
            .map_err(to_py)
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
    fn hypotheses(&mut self, top: Option<usize>) -> Vec<Hypothesis> {
        let (d_e, d_v) = (self.tracker.edge_dim().unwrap_or(0), self.tracker.vertex_dim());
        self.tracker
            .hypotheses(top)
            .into_iter()
            .map(|h| Hypothesis { h, d_e, d_v })
            .collect()
    }

    /// The most probable leaf.
    fn best(&mut self) -> Hypothesis {
        self.hypotheses(Some(1))
            .pop()
            .expect("a tracker always holds at least one leaf")
    }

    /// Nodes alive in the hypothesis tree: the leaves and their branching ancestors.
    #[getter]
    fn num_nodes(&self) -> usize {
        self.tracker.num_nodes()
    }

    /// Bytes the hypothesis tree holds.
    #[getter]
    fn tree_bytes(&self) -> usize {
        self.tracker.tree_bytes()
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

#[pymodule]
mod _core {
    #[pymodule_export]
    use super::{Hypothesis, StepReport, TopoSlam, TrackingLost};
}
