//! `Hypothesis`: one leaf of the tree, as a snapshot.

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use topo_slam_core as core;

/// One leaf of the tree: a map, the robot's place in it and its scores.
///
/// A snapshot: it does not change when the tracker steps on.
#[pyclass(module = "topo_slam", frozen)]
pub struct Hypothesis {
    h: core::Hypothesis,
    /// Measurement dimensions, to shape the means (a map with no edge has no edge row).
    d_e: usize,
    d_v: usize,
}

impl Hypothesis {
    pub(crate) fn new(h: core::Hypothesis, d_e: usize, d_v: usize) -> Self {
        Hypothesis { h, d_e, d_v }
    }
}

#[pymethods]
impl Hypothesis {
    /// The vertex the robot is at.
    #[getter]
    fn vertex(&self) -> u32 {
        self.h.vertex
    }
    /// The slot of ``vertex`` the robot arrived by.
    #[getter]
    fn arrival_edge(&self) -> u32 {
        self.h.arrival_edge
    }
    /// Log-likelihood of the measurements under this map (docs/model.md section 5).
    #[getter]
    fn log_likelihood(&self) -> f64 {
        self.h.log_likelihood
    }
    /// Log-prior of this map (docs/model.md sections 5.4 and 8.7).
    ///
    /// ``-N log k`` under BIC, 0 under ``prior="none"``, the sum over the map's decisions
    /// under ``prior="arrival"``.
    #[getter]
    fn log_prior(&self) -> f64 {
        self.h.log_prior
    }
    /// Normalised log-posterior among the current leaves.
    #[getter]
    fn log_posterior(&self) -> f64 {
        self.h.log_posterior
    }
    /// ``exp(log_posterior)``.
    #[getter]
    fn posterior(&self) -> f64 {
        self.h.log_posterior.exp()
    }
    /// Vertices of the map.
    #[getter]
    fn num_vertices(&self) -> usize {
        self.h.map.slots.len()
    }
    /// Edges of the map.
    #[getter]
    fn num_edges(&self) -> usize {
        self.h.map.edges.len()
    }
    /// Per vertex, per slot: ``None`` (unexplored) or the twin ``(vertex, slot)``.
    ///
    /// A vertex's slots are numbered counter-clockwise from slot 0.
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
    /// Per edge in creation order: ``(x, s, w, t)``, first departed by slot ``s`` of ``x``.
    #[getter]
    fn edges<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.h.map.edges.iter().copied())
    }
    /// Degree (number of slots) of every vertex.
    #[getter]
    fn degrees<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.h.map.slots.iter().map(Vec::len))
    }
    /// ``(num_vertices, d_v)`` running means of the vertex measurements.
    #[getter]
    fn vertex_means<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix(py, &self.h.map.vertex_means, self.d_v)
    }
    /// ``(num_vertices,)`` numbers of measurements of every vertex.
    #[getter]
    fn vertex_counts<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_slice(py, &self.h.map.vertex_counts)
    }
    /// ``(num_edges, d_e)`` running means of the edge measurements, in creation order.
    #[getter]
    fn edge_means<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix(py, &self.h.map.edge_means, self.d_e)
    }
    /// ``(num_edges,)`` numbers of measurements of every edge, in creation order.
    #[getter]
    fn edge_counts<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_slice(py, &self.h.map.edge_counts)
    }
    /// ``(num_vertices,)`` the step of every vertex's last visit (0: the start).
    ///
    /// ``None`` without ``odometry_drift`` (docs/model.md 8.10).
    #[getter]
    fn last_visits<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<usize>>> {
        self.h
            .last_visits
            .as_ref()
            .map(|v| PyArray1::from_slice(py, v))
    }
    /// Per vertex, its mean junction angles in the frame of its slot 0, one per slot.
    ///
    /// ``None`` without ``junction_sd`` (docs/model.md 8.11).
    #[getter]
    fn junction_means<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyTuple>>> {
        self.h
            .junction_means
            .as_ref()
            .map(|rows| PyTuple::new(py, rows.iter().map(|r| PyArray1::from_slice(py, r))))
            .transpose()
    }
    /// ``(num_vertices, 2)``: per vertex, the direction of its slot 0 and its variance.
    ///
    /// The direction is in the odometry frame (rad, in ``[-pi, pi)``); the variance is
    /// ``inf`` until the start is revisited.
    ///
    /// ``None`` without ``heading`` (docs/model.md 8.13).
    #[getter]
    fn headings<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        self.h
            .headings
            .as_ref()
            .map(|rows| matrix(py, rows.as_flattened(), 2))
            .transpose()
    }
    /// ``(slots, vertex, arrival_edge)``: the identity of map and state, hashable.
    fn key<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let me = slf.get();
        PyTuple::new(
            py,
            [
                me.slots(py)?.into_any(),
                me.h.vertex.into_pyobject(py)?.into_any(),
                me.h.arrival_edge.into_pyobject(py)?.into_any(),
            ],
        )
    }
    /// The map as a ``networkx.MultiGraph`` (see ``topo_slam.export.to_networkx``).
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

/// `data` as rows of `cols` (no rows when empty).
fn matrix<'py>(py: Python<'py>, data: &[f64], cols: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let rows = data.len().checked_div(cols).unwrap_or(0);
    PyArray1::from_slice(py, data).reshape([rows, cols])
}
