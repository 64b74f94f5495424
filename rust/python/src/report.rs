//! `StepReport`: what one step did.

use pyo3::prelude::*;
use topo_slam_core as core;

/// What one step did: counts of children, before and after each test.
#[pyclass(module = "topo_slam", frozen, get_all, eq, skip_from_py_object)]
#[derive(Clone, PartialEq)]
pub struct StepReport {
    /// The step number (1 for the first step).
    step: usize,
    /// Children made by expansion, before any test.
    created: u64,
    /// Children dropped by the degree test.
    pruned_degree: u64,
    /// Children dropped by the Mahalanobis gate.
    pruned_gate: u64,
    /// Children dropped by the edge-ordered planarity test and the face test.
    pruned_planarity: u64,
    /// Children dropped by the posterior threshold.
    pruned_posterior: u64,
    /// Leaves dropped by bounded-mass pruning (``prune_mass``).
    pruned_mass: u64,
    /// Leaves cut by ``max_hypotheses`` (the least probable).
    pruned_limit: u64,
    /// Leaves after the step.
    leaves: u64,
    /// Dormant branches revived during the step (``revival``).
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
            pruned_mass: r.pruned_mass,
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
        let StepReport {
            step,
            created,
            pruned_degree,
            pruned_gate,
            pruned_planarity,
            pruned_posterior,
            pruned_mass,
            pruned_limit,
            leaves,
            revivals,
            replayed,
        } = self;
        format!(
            "StepReport(step={step}, created={created}, pruned_degree={pruned_degree}, pruned_gate={pruned_gate}, pruned_planarity={pruned_planarity}, pruned_posterior={pruned_posterior}, pruned_mass={pruned_mass}, pruned_limit={pruned_limit}, leaves={leaves}, revivals={revivals}, replayed={replayed})"
        )
    }
}
