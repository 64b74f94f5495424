//! What configures a tracker, and every rule on what it accepts: the options' own rules
//! ([`Options::validate`]), how they fix the measurements' dimensions, and the checks of a
//! measurement and a degree that a step, a sequence and a checkpoint share.

use crate::error::{Error, Result};
use crate::noise::Noise;
use crate::scoring::{Gaussian, Likelihood, NewPlace, Prior};

/// Largest degree accepted for a vertex: corridors meeting at one place, not an allocation
/// request.
pub const MAX_DEGREE: i64 = 1 << 16;

/// Everything that configures a tracker; the defaults reproduce the paper.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    pub edge_noise: Noise,
    pub vertex_noise: Noise,
    /// `None` disables the gate (MODEL.md 4.2).
    pub gate: Option<f64>,
    /// `0` disables the posterior test (4.4).
    pub posterior_threshold: f64,
    pub degree_test: bool,
    pub allow_self_loops: bool,
    /// Edge-ordered planarity (4.3).
    pub planarity: bool,
    /// The face test (docs/model.md 8.14): no face of the map without an unexplored corner
    /// may be shorter than this; `None`: off. Needs `planarity`.
    pub min_face: Option<u32>,
    /// At most this many leaves after a step; `None` for no limit.
    pub max_hypotheses: Option<usize>,
    /// What a step that would exceed `max_hypotheses` does.
    pub on_limit: OnLimit,
    /// Probability of leaving by a neighbouring slot (wrong turns); 0 as in the paper.
    pub p_slip: f64,
    pub likelihood: Likelihood,
    /// Dropped branches kept for revival; `None` disables revival.
    pub revival: Option<usize>,
    /// Also revive when the best leaf's log-likelihood gain in a step is below `-collapse`.
    pub collapse: Option<f64>,
    /// The prior over maps; BIC as in the paper.
    pub prior: Prior,
    /// Drop the least probable leaves while the posterior mass dropped in a step stays at
    /// most this; 0 disables it.
    pub prune_mass: f64,
    /// Probability that a revisited element is measured as an outlier (docs/model.md
    /// 8.12); 0 as in the paper.
    pub outlier_rate: f64,
    /// The outliers' spread: their covariance is `outlier_scale^2` times the inliers'.
    pub outlier_scale: f64,
    /// Threads a large step's expansion uses; 0 for one per core. Results do not depend
    /// on it, so checkpoints do not record it.
    pub threads: usize,
    /// `(sigma_t, sigma_theta)`: the odometry's translation and heading drift per square
    /// root metre, scoring revisits by the odometry (docs/model.md 8.10); `None`: off.
    pub odometry_drift: Option<(f64, f64)>,
    /// `rho`: the layout term of new places (8.10; needs `odometry_drift`); `None`: off.
    pub layout_radius: Option<f64>,
    /// The sd of a measured corridor direction, scoring junction shape (8.11); `None`: off.
    pub junction_sd: Option<f64>,
    /// Score the heading of a place's slot 0 at every revisit (8.13; needs `odometry_drift`
    /// with a heading drift > 0 and `junction_sd`).
    pub heading: bool,
}

/// What a step does when it would leave more than `max_hypotheses` leaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnLimit {
    /// Keep the most probable (ties in tree order), count the rest in
    /// `StepReport::pruned_limit` and renormalise.
    KeepBest,
    /// Fail with [`Error::LimitExceeded`], leaving the tracker as it was.
    Raise,
}

impl Options {
    /// The paper's tests with the given noise.
    pub fn new(edge_noise: Noise, vertex_noise: Noise) -> Self {
        Options {
            edge_noise,
            vertex_noise,
            gate: Some(16.0),
            posterior_threshold: 1e-6,
            degree_test: true,
            allow_self_loops: false,
            planarity: true,
            min_face: None,
            max_hypotheses: None,
            on_limit: OnLimit::KeepBest,
            p_slip: 0.0,
            likelihood: Likelihood::Paper,
            revival: None,
            collapse: None,
            prior: Prior::Bic,
            prune_mass: 0.0,
            outlier_rate: 0.0,
            outlier_scale: 10.0,
            threads: 0,
            odometry_drift: None,
            layout_radius: None,
            junction_sd: None,
            heading: false,
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        if let Some(g) = self.gate {
            if g.is_nan() || g < 0.0 {
                return Err(Error::invalid(
                    "gate",
                    format!("must be a squared Mahalanobis distance >= 0 (16 is the paper's 4 sigma), or None to disable; got {g}"),
                ));
            }
        }
        if self.max_hypotheses == Some(0) {
            return Err(Error::invalid(
                "max_hypotheses",
                "must be >= 1 (or None for no limit)",
            ));
        }
        if self.revival == Some(0) {
            return Err(Error::invalid(
                "revival",
                "is the number of dropped branches kept and must be >= 1 (or None to disable revival)",
            ));
        }
        let t = self.posterior_threshold;
        if !(0.0..1.0).contains(&t) {
            return Err(Error::invalid(
                "posterior_threshold",
                format!("must be in [0, 1) (0 disables the test); got {t}"),
            ));
        }
        for (name, prior) in [
            ("edge_prior", self.edge_prior()),
            ("vertex_prior", self.vertex_prior()),
        ] {
            if let Some(g) = prior {
                check_vector(name, &g.mean, g.covariance.dim())?;
            }
        }
        if let Some(c) = self.collapse {
            if self.revival.is_none() || !c.is_finite() || c <= 0.0 {
                return Err(Error::invalid(
                    "collapse",
                    format!("is a log-likelihood drop, finite and > 0, and needs revival (the dormant branches it revives); got {c}{}", if self.revival.is_none() { " without revival" } else { "" }),
                ));
            }
        }
        if let Some(f) = self.min_face {
            if f == 0 || !self.planarity {
                return Err(Error::invalid(
                    "min_face",
                    format!("is the length of the world's shortest face, >= 1, and needs planarity=True (the test reads the faces planarity traces), or None to disable; got {f}{}", if self.planarity { "" } else { " with planarity off" }),
                ));
            }
        }
        let m = self.prune_mass;
        if !(0.0..1.0).contains(&m) {
            return Err(Error::invalid(
                "prune_mass",
                format!("is the posterior mass a step may drop and must be in [0, 1) (0 disables it); got {m}"),
            ));
        }
        if let Prior::Arrival { new_place } = self.prior {
            let ok = match new_place {
                NewPlace::Fixed(p) => p > 0.0 && p < 1.0,
                NewPlace::Learned { a, b } => a > 0.0 && b > 0.0 && a.is_finite() && b.is_finite(),
            };
            if !ok {
                return Err(Error::invalid(
                    "new_place",
                    format!("is a probability in (0, 1), or (a, b) Beta pseudo-counts, finite and > 0; got {new_place:?}"),
                ));
            }
        }
        let w = self.outlier_rate;
        if !(0.0..1.0).contains(&w) {
            return Err(Error::invalid(
                "outlier_rate",
                format!("is the probability of an outlier and must be in [0, 1) (0 disables the mixture); got {w}"),
            ));
        }
        let s = self.outlier_scale;
        if !s.is_finite() || s <= 1.0 {
            return Err(Error::invalid(
                "outlier_scale",
                format!("is the outliers' spread in units of the noise and must be finite and > 1; got {s}"),
            ));
        }
        let p = self.p_slip;
        if !(0.0..1.0).contains(&p) {
            return Err(Error::invalid(
                "p_slip",
                format!("is a probability of a wrong turn and must be in [0, 1); got {p}"),
            ));
        }
        self.validate_geometry()
    }

    /// The rules of docs/model.md 8.10, 8.11 and 8.13.
    fn validate_geometry(&self) -> Result<()> {
        if let Some((t, h)) = self.odometry_drift {
            if !(t.is_finite() && t > 0.0 && h.is_finite() && h >= 0.0) {
                return Err(Error::invalid(
                    "odometry_drift",
                    format!("is (translation, heading) drift per square root metre, the translation finite and > 0 (0.02 for 2 %), the heading finite and >= 0; got ({t}, {h})"),
                ));
            }
        }
        if let Some(r) = self.layout_radius {
            if !(r.is_finite() && r > 0.0) || self.odometry_drift.is_none() {
                return Err(Error::invalid(
                    "layout_radius",
                    format!("is a radius in metres, finite and > 0, and needs odometry_drift (the positions it compares); got {r}{}", if self.odometry_drift.is_none() { " without odometry_drift" } else { "" }),
                ));
            }
        }
        if let Some(s) = self.junction_sd {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::invalid(
                    "junction_sd",
                    format!("is the sd of a measured corridor direction in radians, finite and > 0; got {s}"),
                ));
            }
        }
        // The filter's process noise is sigma_theta^2: one that underflows would make a
        // perfect revisit 0/0 (found in review).
        let turns = self
            .odometry_drift
            .is_some_and(|(_, h)| (h * h).is_normal());
        if self.heading && !(turns && self.junction_sd.is_some()) {
            return Err(Error::invalid(
                "heading",
                "needs odometry_drift with a heading drift > 0 (the headings it compares) and junction_sd (the directions of the slots): pass both, or heading=False",
            ));
        }
        Ok(())
    }

    pub(crate) fn edge_prior(&self) -> Option<&Gaussian> {
        match &self.likelihood {
            Likelihood::Predictive { edge_prior, .. } => edge_prior.as_ref(),
            Likelihood::Paper => None,
        }
    }

    pub(crate) fn vertex_prior(&self) -> Option<&Gaussian> {
        match &self.likelihood {
            Likelihood::Predictive { vertex_prior, .. } => vertex_prior.as_ref(),
            Likelihood::Paper => None,
        }
    }

    /// Whether the vertex noise and prior fit measurements of `d` components (those of
    /// `initial_vertex_measurement`).
    pub(crate) fn vertex_dim_fits(&self, d: usize) -> Result<()> {
        if let Some(n) = self.vertex_noise.dim() {
            if n != d {
                return Err(Error::invalid(
                    "vertex_noise",
                    format!("is {n}x{n} but initial_vertex_measurement has {d} components"),
                ));
            }
        }
        if let Some(g) = self.vertex_prior() {
            if g.mean.len() != d {
                return Err(Error::invalid(
                    "vertex_prior",
                    format!(
                        "has {} components but initial_vertex_measurement has {d}",
                        g.mean.len()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The edge dimension the edge noise and prior fix (`None`: the first step fixes it),
    /// or an error when they disagree.
    pub(crate) fn edge_dim(&self) -> Result<Option<usize>> {
        joint_dim(
            &self.edge_noise,
            self.edge_prior(),
            "edge_prior",
            "edge_noise",
        )
    }

    /// Whether some prior is fitted to the measurements, which then need their moments.
    pub(crate) fn fits_priors(&self) -> bool {
        matches!(self.likelihood, Likelihood::Predictive { ref edge_prior, ref vertex_prior }
            if edge_prior.is_none() || vertex_prior.is_none())
    }
}

pub(crate) fn check_vector(name: &'static str, z: &[f64], dim: Option<usize>) -> Result<()> {
    if z.is_empty() {
        return Err(Error::invalid(
            name,
            "a measurement needs at least one component",
        ));
    }
    if let Some(d) = dim {
        if z.len() != d {
            return Err(Error::invalid(
                name,
                format!(
                    "has {} components but the tracker's measurements have {d}",
                    z.len()
                ),
            ));
        }
    }
    if let Some(bad) = z.iter().find(|x| !x.is_finite()) {
        return Err(Error::invalid(name, format!("must be finite, got {bad}")));
    }
    Ok(())
}

pub(crate) fn check_degree(name: &'static str, degree: i64) -> Result<u32> {
    if !(1..=MAX_DEGREE).contains(&degree) {
        return Err(Error::invalid(
            name,
            format!("a degree counts the corridors leaving a place and must be in 1..={MAX_DEGREE}; got {degree}"),
        ));
    }
    Ok(degree as u32)
}

/// The dimension both a noise and a prior fix, or an error naming the prior.
fn joint_dim(
    noise: &Noise,
    prior: Option<&Gaussian>,
    prior_name: &'static str,
    noise_name: &str,
) -> Result<Option<usize>> {
    let from_prior = prior.map(|g| g.mean.len());
    match (noise.dim(), from_prior) {
        (Some(a), Some(b)) if a != b => Err(Error::invalid(
            prior_name,
            format!("has {b} components but {noise_name} is {a}x{a}"),
        )),
        (a, b) => Ok(a.or(b)),
    }
}
