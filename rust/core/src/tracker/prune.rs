//! The tests that prune children (MODEL.md section 4) and what becomes of a child they
//! remove. Each test gives a [`Verdict`]; [`StepReport::count`] is the one place a verdict
//! is counted, and [`Verdict::revivable`] the one rule of which removed children revival
//! may keep. The expansion meets the degree, gate and planarity tests as it makes children
//! ([`Tests`]); the posterior test and the limit need the whole step (`select`).

use super::StepReport;
use crate::options::Options;

/// What the tests say of one child: kept, or the first test that removed it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Verdict {
    Kept,
    /// Its vertex has another degree than measured (4.1).
    Degree,
    /// A measurement lies outside the gate (4.2).
    Gate,
    /// The map is not planar with its edge order (4.3), or has a closed face shorter than
    /// `min_face` (docs/model.md 8.14).
    Planarity,
    /// Its posterior is below the threshold (4.4).
    Posterior,
    /// It is among the least probable leaves whose mass bounded-mass pruning drops (8.8).
    Mass,
    /// It is not among the `max_hypotheses` most probable.
    Limit,
}

impl Verdict {
    /// The verdict of a child that had `self` from the tests so far and `next` from the
    /// next one: the first test it failed names it.
    #[inline]
    pub(super) fn then(self, next: Verdict) -> Verdict {
        if self == Verdict::Kept {
            next
        } else {
            self
        }
    }

    /// Whether revival may keep a child this verdict removed: the risky tests' (gate,
    /// posterior, limit) may be wrong, the certain ones (degree, planarity) are not. A
    /// child the gate removed is kept only if the certain tests pass it too.
    #[inline]
    pub(super) fn revivable(self) -> bool {
        matches!(
            self,
            Verdict::Gate | Verdict::Posterior | Verdict::Mass | Verdict::Limit
        )
    }
}

impl StepReport {
    /// Count `n` children with this verdict.
    pub(super) fn count(&mut self, verdict: Verdict, n: u64) {
        let counter = match verdict {
            Verdict::Kept => return,
            Verdict::Degree => &mut self.pruned_degree,
            Verdict::Gate => &mut self.pruned_gate,
            Verdict::Planarity => &mut self.pruned_planarity,
            Verdict::Posterior => &mut self.pruned_posterior,
            Verdict::Mass => &mut self.pruned_mass,
            Verdict::Limit => &mut self.pruned_limit,
        };
        *counter += n;
    }
}

/// The tests of one step.
pub(super) struct Tests {
    /// The measured degree, when the degree test is on.
    degree: Option<u32>,
    gate: Option<f64>,
    pub planarity: bool,
    /// The face test's shortest face (docs/model.md 8.14), with planarity.
    pub min_face: Option<u32>,
    /// Whether revival is on, so that a child a risky test removed is worth making in full.
    pub revival: bool,
    /// `log tau`; `-inf` when the posterior test is off.
    ln_tau: f64,
    /// The posterior mass a step may drop from its least probable leaves (0: off).
    pub prune_mass: f64,
}

impl Tests {
    /// The tests of a step that measured a vertex of `degree` slots.
    pub fn new(options: &Options, degree: u32) -> Self {
        let tau = options.posterior_threshold;
        Tests {
            degree: options.degree_test.then_some(degree),
            // With outliers the gate tests their wider component (docs/model.md 8.12),
            // for the odometry and junction terms as for edges and vertices.
            gate: options.gate.map(|g| {
                if options.outlier_rate > 0.0 {
                    g * (options.outlier_scale * options.outlier_scale)
                } else {
                    g
                }
            }),
            planarity: options.planarity,
            min_face: options.min_face,
            revival: options.revival.is_some(),
            ln_tau: if tau > 0.0 {
                tau.ln()
            } else {
                f64::NEG_INFINITY
            },
            prune_mass: options.prune_mass,
        }
    }

    /// Test 1 (4.1): whether a vertex of `degree` slots may be the one measured.
    #[inline]
    pub fn degree_fits(&self, degree: u32) -> bool {
        self.degree.is_none_or(|d| d == degree)
    }

    /// Test 2 (4.2) of one squared Mahalanobis distance: an edge's, a vertex's, or an
    /// odometry or junction `d^2` (docs/model.md 8.10, 8.11).
    #[inline]
    pub fn gate(&self, d2: f64) -> Verdict {
        if self.gate.is_some_and(|g| d2 > g) {
            Verdict::Gate
        } else {
            Verdict::Kept
        }
    }

    /// Test 4 (4.4) of a child's log-posterior, or of a bound it cannot exceed (which fails
    /// it for sure when the bound fails). With the test off every child passes, even one
    /// whose bound is `-inf - -inf` (NaN) because no finite score has been seen yet.
    #[inline]
    pub fn posterior(&self, log_post: f64) -> Verdict {
        if self.ln_tau == f64::NEG_INFINITY || log_post >= self.ln_tau {
            Verdict::Kept
        } else {
            Verdict::Posterior
        }
    }

    /// Whether a child with this verdict so far is worth making in full (scored, its means
    /// computed, the rest of its tests run): a kept one, or one revival may keep.
    #[inline]
    pub fn worth_making(&self, verdict: Verdict) -> bool {
        verdict == Verdict::Kept || (self.revival && verdict.revivable())
    }
}
