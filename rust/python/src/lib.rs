//! Python bindings of `topo_slam_core`: the `topo_slam._core` extension module.
//!
//! Python arguments become Rust values in `convert` (and the constructor's keywords in
//! `options`); core errors become Python exceptions in `to_py` below and nowhere else, so
//! every bad input reaches Python as a `ValueError` or `TypeError` that names its argument.
//! The docstrings here are the runtime half of `python/topo_slam/_core.pyi`:
//! `tests/test_stubs.py` fails when the two differ.

use std::time::{Duration, Instant};

use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use topo_slam_core as core;

mod convert;
mod hypothesis;
mod options;
mod report;
mod tracker;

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
    "A step would leave more than ``max_hypotheses`` leaves, with ``on_limit=\"raise\"``.\n\nThe tracker is left at its last completed step."
);

/// The one place where core errors become Python exceptions.
fn to_py(err: core::Error) -> PyErr {
    match err {
        e @ core::Error::InvalidArgument { .. } => PyValueError::new_err(e.to_string()),
        e @ core::Error::TrackingLost { .. } => TrackingLost::new_err(e.to_string()),
        e @ core::Error::LimitExceeded { .. } => HypothesisLimitExceeded::new_err(e.to_string()),
        e @ core::Error::Interrupted { .. } => PyKeyboardInterrupt::new_err(e.to_string()),
    }
}

/// How often heavy work looks for Ctrl-C.
const SIGNAL_CHECK: Duration = Duration::from_millis(50);

/// Run core work with the GIL released, looking for Ctrl-C (and other signals) about every
/// `SIGNAL_CHECK` when the work asks, and turn its errors into Python exceptions. A signal
/// handler's exception (KeyboardInterrupt) is raised as it is; the work stops where the
/// core says.
fn detached<T: Send>(
    py: Python<'_>,
    work: impl FnOnce(&mut dyn FnMut() -> bool) -> core::Result<T> + Send,
) -> PyResult<T> {
    let mut signal: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut last = Instant::now();
        let mut interrupted = || {
            // Once seen, a signal stays seen: checking again would consume nothing and
            // forget it (a Ctrl-C lost when a step finished just as it was seen).
            if signal.is_some() {
                return true;
            }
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

/// Genus of a rotation system in the ``Hypothesis.slots`` form: 0 iff edge-ordered planar.
///
/// Summed over its connected components; unexplored slots are stubs.
#[pyfunction]
fn genus(slots: &Bound<'_, PyAny>) -> PyResult<u32> {
    core::planarity::genus(&convert::rotation(slots)?).map_err(to_py)
}

/// Whether a rotation system in the ``Hypothesis.slots`` form is planar with its order.
#[pyfunction]
fn is_planar(slots: &Bound<'_, PyAny>) -> PyResult<bool> {
    genus(slots).map(|g| g == 0)
}

/// Multi-hypothesis topological SLAM on edge-ordered graphs: the Rust engine.
#[pymodule]
mod _core {
    #[pymodule_export]
    use super::{
        genus, hypothesis::Hypothesis, is_planar, report::StepReport, tracker::TopoSlam,
        HypothesisLimitExceeded, TrackingLost,
    };
}
