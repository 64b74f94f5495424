//! `TopoSlam`: the tracker.

use std::path::{Path, PathBuf};

use numpy::PyArray1;
use pyo3::exceptions::{PyRuntimeWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use topo_slam_core as core;

use crate::convert::{self, Given};
use crate::detached;
use crate::hypothesis::Hypothesis;
use crate::options::{self, Keywords};
use crate::report::StepReport;

/// Multi-hypothesis topological SLAM on edge-ordered graphs (Tully et al., IROS 2009).
///
/// ``TopoSlam(initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise,
/// ...)`` starts at a place with ``initial_degree`` corridors. A noise is a variance, a
/// diagonal or a covariance matrix; every other keyword has the default of
/// ``TopoSlam.default_options()`` (the paper's tests), and ``TopoSlam.options`` gives
/// them all back.
#[pyclass(module = "topo_slam", name = "TopoSlam")]
pub struct TopoSlam {
    tracker: core::Tracker,
}

impl TopoSlam {
    fn from_checkpoint(py: Python<'_>, bytes: &[u8], threads: usize) -> PyResult<Self> {
        let tracker = detached(py, |_| core::Tracker::from_bytes(bytes, threads))?;
        Ok(TopoSlam { tracker })
    }

    /// Materialising leaves is heavy (their maps), so it runs with the GIL released.
    fn leaves(&self, py: Python<'_>, top: Option<usize>) -> Vec<Hypothesis> {
        let tracker = &self.tracker;
        let (d_e, d_v) = (tracker.edge_dim().unwrap_or(0), tracker.vertex_dim());
        py.detach(|| tracker.hypotheses(top))
            .into_iter()
            .map(|h| Hypothesis::new(h, d_e, d_v))
            .collect()
    }
}

#[pymethods]
impl TopoSlam {
    // `Given::Default` has no Python form, so the text signature spells the defaults out;
    // tests/test_binding_options.py checks them against `default_options()`, the core's.
    #[new]
    #[pyo3(signature = (initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise,
                        gate = Given::Default, posterior_threshold = Given::Default,
                        degree_test = Given::Default, allow_self_loops = Given::Default,
                        planarity = Given::Default, min_face = Given::Default,
                        max_hypotheses = Given::Default,
                        on_limit = Given::Default, p_slip = Given::Default,
                        likelihood = Given::Default, edge_prior = Given::Default,
                        vertex_prior = Given::Default, revival = Given::Default,
                        collapse = Given::Default, prior = Given::Default,
                        new_place = Given::Default, prune_mass = Given::Default,
                        outlier_rate = Given::Default, outlier_scale = Given::Default,
                        threads = Given::Default, odometry_drift = Given::Default,
                        layout_radius = Given::Default, junction_sd = Given::Default,
                        heading = Given::Default, initial_odometry = None, initial_distance = None,
                        initial_junction_angles = None),
           text_signature = "(initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise, gate=16.0, posterior_threshold=1e-06, degree_test=True, allow_self_loops=False, planarity=True, min_face=None, max_hypotheses=None, on_limit='keep_best', p_slip=0.0, likelihood='paper', edge_prior=None, vertex_prior=None, revival=None, collapse=None, prior='bic', new_place=(1.0, 1.0), prune_mass=0.0, outlier_rate=0.0, outlier_scale=10.0, threads=None, odometry_drift=None, layout_radius=None, junction_sd=None, heading=False, initial_odometry=None, initial_distance=None, initial_junction_angles=None)")]
    #[allow(clippy::too_many_arguments)]
    fn new<'py>(
        initial_degree: &Bound<'py, PyAny>,
        initial_vertex_measurement: &Bound<'py, PyAny>,
        edge_noise: Bound<'py, PyAny>,
        vertex_noise: Bound<'py, PyAny>,
        gate: Given<'py>,
        posterior_threshold: Given<'py>,
        degree_test: Given<'py>,
        allow_self_loops: Given<'py>,
        planarity: Given<'py>,
        min_face: Given<'py>,
        max_hypotheses: Given<'py>,
        on_limit: Given<'py>,
        p_slip: Given<'py>,
        likelihood: Given<'py>,
        edge_prior: Given<'py>,
        vertex_prior: Given<'py>,
        revival: Given<'py>,
        collapse: Given<'py>,
        prior: Given<'py>,
        new_place: Given<'py>,
        prune_mass: Given<'py>,
        outlier_rate: Given<'py>,
        outlier_scale: Given<'py>,
        threads: Given<'py>,
        odometry_drift: Given<'py>,
        layout_radius: Given<'py>,
        junction_sd: Given<'py>,
        heading: Given<'py>,
        initial_odometry: Option<&Bound<'py, PyAny>>,
        initial_distance: Option<&Bound<'py, PyAny>>,
        initial_junction_angles: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Self> {
        let initial_degree = convert::int(initial_degree, "initial_degree")?;
        let z_v0 = convert::vector(initial_vertex_measurement, "initial_vertex_measurement")?;
        let options = Keywords {
            edge_noise,
            vertex_noise,
            gate,
            posterior_threshold,
            degree_test,
            allow_self_loops,
            planarity,
            min_face,
            max_hypotheses,
            on_limit,
            p_slip,
            likelihood,
            edge_prior,
            vertex_prior,
            revival,
            collapse,
            prior,
            new_place,
            prune_mass,
            outlier_rate,
            outlier_scale,
            threads,
            odometry_drift,
            layout_radius,
            junction_sd,
            heading,
        }
        .options()?;
        let names = [
            "initial_odometry",
            "initial_distance",
            "initial_junction_angles",
        ];
        let start = Sensed::of(
            [initial_odometry, initial_distance, initial_junction_angles],
            names,
        )?;
        let tracker = core::Tracker::with_start(initial_degree, &z_v0, &start.borrow(), options)
            .map_err(crate::to_py)?;
        Ok(TopoSlam { tracker })
    }

    /// One step: leave by offset ``u``, arrive at a place of ``degree`` corridors.
    ///
    /// ``u`` counts slots from the one the robot arrived by; the edge and the place are
    /// measured on the way. ``odometry`` ``(x, y, theta)`` and ``distance`` on arrival are
    /// read with ``odometry_drift``, ``junction_angles`` (``degree`` of them,
    /// counter-clockwise from the corridor arrived by) with ``junction_sd``.
    #[pyo3(signature = (u, degree, edge_measurement, vertex_measurement, *, odometry = None,
                        distance = None, junction_angles = None))]
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        u: &Bound<'_, PyAny>,
        degree: &Bound<'_, PyAny>,
        edge_measurement: &Bound<'_, PyAny>,
        vertex_measurement: &Bound<'_, PyAny>,
        odometry: Option<&Bound<'_, PyAny>>,
        distance: Option<&Bound<'_, PyAny>>,
        junction_angles: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<StepReport> {
        let u = convert::int(u, "u")?;
        let degree = convert::int(degree, "degree")?;
        let z_e = convert::vector(edge_measurement, "edge_measurement")?;
        let z_v = convert::vector(vertex_measurement, "vertex_measurement")?;
        let names = ["odometry", "distance", "junction_angles"];
        let sensed = Sensed::of([odometry, distance, junction_angles], names)?;
        let tracker = &mut self.tracker;
        let report = detached(py, |interrupted| {
            tracker.step_sensed(u, degree, &z_e, &z_v, &sensed.borrow(), interrupted)
        })?;
        warn_if_cut(py, std::slice::from_ref(&report))?;
        Ok(report.into())
    }

    /// Whole sequences, one row per step, in one call with the GIL released.
    ///
    /// Every row is checked first. Ctrl-C stops the run within a step, leaving the tracker
    /// at the last completed step. When a step fails (or Ctrl-C stops the run), the
    /// exception's ``reports`` attribute holds the reports of the steps that completed.
    /// ``odometry`` ``(K, 3)``, ``distance`` ``(K,)`` and ``junction_angles`` (every step's,
    /// one after another) are as in ``step``.
    #[pyo3(signature = (us, degrees, edge_measurements, vertex_measurements, *, odometry = None,
                        distance = None, junction_angles = None))]
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        py: Python<'_>,
        us: &Bound<'_, PyAny>,
        degrees: &Bound<'_, PyAny>,
        edge_measurements: &Bound<'_, PyAny>,
        vertex_measurements: &Bound<'_, PyAny>,
        odometry: Option<&Bound<'_, PyAny>>,
        distance: Option<&Bound<'_, PyAny>>,
        junction_angles: Option<&Bound<'_, PyAny>>,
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
        let odometry = odometry
            .filter(|o| !o.is_none())
            .map(|o| sequence(o, "odometry", Some(3)))
            .transpose()?;
        let distance = distance
            .filter(|o| !o.is_none())
            .map(|o| sequence(o, "distance", None))
            .transpose()?;
        let junction_angles = junction_angles
            .filter(|o| !o.is_none())
            .map(|o| convert::vector(o, "junction_angles"))
            .transpose()?;
        let rows = core::SensedRows {
            odometry: odometry.as_ref().map(|(_, v)| &v[..]),
            distance: distance.as_ref().map(|(_, v)| &v[..]),
            junction_angles: junction_angles.as_deref(),
        };
        let tracker = &mut self.tracker;
        let mut done = Vec::new();
        let result = detached(py, |interrupted| {
            tracker.run_sensed(&us, &degrees, &z_e, &z_v, &rows, interrupted, &mut done)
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

    /// Save the whole tracker (tree, options, step count) to ``path``.
    ///
    /// The format is the versioned checkpoint of docs/checkpoint-format.md. The file is
    /// written beside its destination and renamed over it, so a failed save never leaves
    /// half a file in place of a good one.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let tracker = &self.tracker;
        py.detach(|| write_atomically(&path, &tracker.to_bytes()))
            .map_err(PyErr::from)
    }

    /// A tracker saved by ``save``.
    ///
    /// A truncated, damaged or newer-version file raises ``ValueError``. ``threads`` is
    /// as in the constructor (checkpoints do not record it: it never changes results).
    #[staticmethod]
    #[pyo3(signature = (path, *, threads = None))]
    fn load(py: Python<'_>, path: PathBuf, threads: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let threads = convert::threads(threads)?;
        let bytes = py.detach(|| std::fs::read(&path))?;
        Self::from_checkpoint(py, &bytes, threads)
    }

    /// Pickling and ``copy.deepcopy`` go through the checkpoint format.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let py = slf.py();
        let bytes = PyBytes::new(py, &slf.borrow().tracker.to_bytes());
        Ok((slf.get_type().getattr("_from_checkpoint")?, (bytes,)))
    }

    /// A tracker from checkpoint bytes (what unpickling calls).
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

    /// Leaves, most probable first; ``top`` keeps only the first ``top``.
    ///
    /// Ties are in tree order, the order Algorithm 1 creates them: earlier parents first,
    /// a new vertex before loop closures, closures by vertex then slot.
    #[pyo3(signature = (top = None))]
    fn hypotheses(
        &self,
        py: Python<'_>,
        top: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Vec<Hypothesis>> {
        let top = match top {
            Some(t) if !t.is_none() => Some(convert::count(
                t,
                "top",
                "must be >= 0 (or None for every leaf)",
            )?),
            _ => None,
        };
        Ok(self.leaves(py, top))
    }

    /// The leaves' log-posteriors, most probable first.
    ///
    /// They are those of ``hypotheses()``, in its order, without building the leaves' maps,
    /// so they are cheap for every leaf of a large tree.
    fn log_posteriors<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let tracker = &self.tracker;
        let lp = py.detach(|| tracker.log_posteriors());
        PyArray1::from_vec(py, lp)
    }

    /// The most probable leaf.
    fn best(&self, py: Python<'_>) -> Hypothesis {
        self.leaves(py, Some(1))
            .pop()
            .expect("a tracker always holds at least one leaf")
    }

    /// Nodes alive in the tree: the leaves, the dormant branches and their ancestors.
    #[getter]
    fn num_nodes(&self) -> usize {
        self.tracker.num_nodes()
    }

    /// The tracker's memory: its tree's nodes and bytes, and every byte it holds.
    ///
    /// ``nodes`` are the tree's nodes alive, ``live_bytes`` what they use and
    /// ``allocated_bytes`` what is allocated for the tree, reuse margins included;
    /// ``held_bytes`` is everything the tracker holds: the tree, the buffers it keeps from
    /// step to step, its leaves, dormant set and measurement history.
    fn memory<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.tracker.memory();
        let d = PyDict::new(py);
        d.set_item("nodes", m.nodes)?;
        d.set_item("live_bytes", m.live_bytes)?;
        d.set_item("allocated_bytes", m.allocated_bytes)?;
        d.set_item("held_bytes", m.held_bytes)?;
        Ok(d)
    }

    /// Every constructor keyword with this tracker's value, as a new dict.
    ///
    /// ``TopoSlam(initial_degree, initial_vertex_measurement, **slam.options)`` builds a
    /// tracker with the same options. A noise comes back as its variance (a float) or its
    /// covariance matrix (a diagonal one too), a prior as ``(mean, covariance)`` with the
    /// mean an array, an unset option as ``None``.
    #[getter]
    fn options<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = options::to_dict(py, self.tracker.options())?;
        let t = &self.tracker;
        options::add_start(&d, t.initial_odometry(), t.initial_junction_angles())?;
        Ok(d)
    }

    /// The constructor's defaults: every keyword of ``options`` but the two noises.
    ///
    /// A new dict on every call; the noises have no default.
    #[staticmethod]
    fn default_options(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
        options::defaults(py)
    }

    /// The gate on squared Mahalanobis distances, or ``None`` when disabled.
    #[getter]
    fn gate(&self) -> Option<f64> {
        self.tracker.options().gate
    }
    /// The posterior threshold (``0`` when disabled).
    #[getter]
    fn posterior_threshold(&self) -> f64 {
        self.tracker.options().posterior_threshold
    }
    /// Whether the degree test is on.
    #[getter]
    fn degree_test(&self) -> bool {
        self.tracker.options().degree_test
    }
    /// Whether loop closures onto the current vertex are made.
    #[getter]
    fn allow_self_loops(&self) -> bool {
        self.tracker.options().allow_self_loops
    }
    /// Whether the edge-ordered planarity test is on.
    #[getter]
    fn planarity(&self) -> bool {
        self.tracker.options().planarity
    }
    /// The face test's shortest face, or ``None`` when the test is off.
    #[getter]
    fn min_face(&self) -> Option<u32> {
        self.tracker.options().min_face
    }
    /// At most this many leaves after a step, or ``None``.
    #[getter]
    fn max_hypotheses(&self) -> Option<usize> {
        self.tracker.options().max_hypotheses
    }
    /// Probability of a wrong turn (leaving by a neighbouring slot).
    #[getter]
    fn p_slip(&self) -> f64 {
        self.tracker.options().p_slip
    }
    /// The map prior: ``"bic"``, ``"none"`` or ``"arrival"``.
    #[getter]
    fn prior(&self) -> &'static str {
        options::prior_name(&self.tracker.options().prior)
    }
    /// The arrival prior's chance of a new place: ``p``, or ``(a, b)`` Beta pseudo-counts.
    #[getter]
    fn new_place<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        options::new_place_value(py, &self.tracker.options().prior)
    }
    /// Leaves dropped per step while their posterior mass stays at most this (0: off).
    #[getter]
    fn prune_mass(&self) -> f64 {
        self.tracker.options().prune_mass
    }
    /// Probability that a revisited element is measured as an outlier (0: off).
    #[getter]
    fn outlier_rate(&self) -> f64 {
        self.tracker.options().outlier_rate
    }
    /// The outliers' spread: their covariance is ``outlier_scale**2`` times the inliers'.
    #[getter]
    fn outlier_scale(&self) -> f64 {
        self.tracker.options().outlier_scale
    }
    /// The likelihood model.
    #[getter]
    fn likelihood(&self) -> &'static str {
        options::likelihood_name(&self.tracker.options().likelihood)
    }
    /// Dropped branches kept for revival, or ``None`` when revival is off.
    #[getter]
    fn revival(&self) -> Option<usize> {
        self.tracker.options().revival
    }
    /// Revive also when the best leaf's log-likelihood gain in a step is below ``-collapse``.
    ///
    /// ``None`` when off.
    #[getter]
    fn collapse(&self) -> Option<f64> {
        self.tracker.options().collapse
    }
    /// Dormant branches kept for revival now.
    #[getter]
    fn num_dormant(&self) -> usize {
        self.tracker.num_dormant()
    }
    /// Threads a large step uses (``None``: one per core); results do not depend on it.
    #[getter]
    fn threads(&self) -> Option<usize> {
        options::threads_value(self.tracker.options().threads)
    }
    /// What a step that would exceed ``max_hypotheses`` does.
    #[getter]
    fn on_limit(&self) -> &'static str {
        options::on_limit_name(self.tracker.options().on_limit)
    }
    /// ``(translation, heading)`` odometry drift per square root metre, or ``None`` (off).
    #[getter]
    fn odometry_drift(&self) -> Option<(f64, f64)> {
        self.tracker.options().odometry_drift
    }
    /// The layout term's radius in metres, or ``None`` (off).
    #[getter]
    fn layout_radius(&self) -> Option<f64> {
        self.tracker.options().layout_radius
    }
    /// The sd of a measured corridor direction in radians, or ``None`` (off).
    #[getter]
    fn junction_sd(&self) -> Option<f64> {
        self.tracker.options().junction_sd
    }
    /// Whether a revisit scores the heading of the place's slot 0 (docs/model.md 8.13).
    #[getter]
    fn heading(&self) -> bool {
        self.tracker.options().heading
    }
    /// The start's odometry pose ``(x, y, theta)``, or ``None`` without ``odometry_drift``.
    #[getter]
    fn initial_odometry<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.tracker
            .initial_odometry()
            .map(|(pose, _)| PyArray1::from_slice(py, pose))
    }
    /// The start's distance counter, or ``None`` without ``odometry_drift``.
    #[getter]
    fn initial_distance(&self) -> Option<f64> {
        self.tracker.initial_odometry().map(|(_, s)| s)
    }
    /// The start's junction angles, or ``None`` without ``junction_sd``.
    #[getter]
    fn initial_junction_angles<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.tracker
            .initial_junction_angles()
            .map(|a| PyArray1::from_slice(py, a))
    }
    /// Dimension of edge measurements (``None`` until a noise, prior or first step fixes it).
    #[getter]
    fn edge_dim(&self) -> Option<usize> {
        self.tracker.edge_dim()
    }
    /// Dimension of vertex measurements.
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

/// One time's sensed geometry as given: pose, distance, junction angles.
struct Sensed {
    odometry: Option<[f64; 3]>,
    distance: Option<f64>,
    junction_angles: Option<Vec<f64>>,
}

impl Sensed {
    /// From the Python values (each `None` when not given) of the arguments `names`.
    fn of(values: [Option<&Bound<'_, PyAny>>; 3], names: [&str; 3]) -> PyResult<Sensed> {
        let [odometry, distance, angles] = values.map(|v| v.filter(|v| !v.is_none()));
        let odometry = odometry
            .map(|o| match convert::vector(o, names[0])?.as_slice() {
                &[x, y, theta] => Ok([x, y, theta]),
                other => Err(PyValueError::new_err(format!(
                    "{} must be a pose (x, y, theta), 3 numbers; got {}",
                    names[0],
                    other.len()
                ))),
            })
            .transpose()?;
        Ok(Sensed {
            odometry,
            distance: distance.map(|d| convert::real(d, names[1])).transpose()?,
            junction_angles: angles.map(|a| convert::vector(a, names[2])).transpose()?,
        })
    }

    fn borrow(&self) -> core::Sensed<'_> {
        core::Sensed {
            odometry: self.odometry,
            distance: self.distance,
            junction_angles: self.junction_angles.as_deref(),
        }
    }
}

/// One row per step, `(K,)`, or `(K, width)` when `width` is given; returns `K`.
fn sequence(
    obj: &Bound<'_, PyAny>,
    name: &str,
    width: Option<usize>,
) -> PyResult<(usize, Vec<f64>)> {
    let (shape, data) = convert::floats(obj, name)?;
    match (shape.as_slice(), width) {
        (&[k], None) => Ok((k, data)),
        (&[k, w], Some(width)) if w == width => Ok((k, data)),
        (_, None) => Err(PyValueError::new_err(format!(
            "{name} must be 1-D, one value per step; got shape {shape:?}"
        ))),
        (_, Some(width)) => Err(PyValueError::new_err(format!(
            "{name} must have shape (K, {width}), one row per step; got shape {shape:?}"
        ))),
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
    let category = py.get_type::<PyRuntimeWarning>();
    PyErr::warn(py, &category, &std::ffi::CString::new(msg)?, 1)
}

/// Write `bytes` to a temporary file beside `path`, then rename it over `path`.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "path names no file")
    })?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}
