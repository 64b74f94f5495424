//! The constructor's keywords: into `core::Options` (`Keywords::options`) and back
//! (`to_dict`, behind `TopoSlam.options`). The defaults are the core's (`Options::new`),
//! read by both directions, so `TopoSlam.default_options()` cannot disagree with what the
//! constructor does when a keyword is left out.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use topo_slam_core as core;

use crate::convert::{self, Given};

/// The keywords of `TopoSlam(...)`, as given.
pub struct Keywords<'py> {
    pub edge_noise: Bound<'py, PyAny>,
    pub vertex_noise: Bound<'py, PyAny>,
    pub gate: Given<'py>,
    pub posterior_threshold: Given<'py>,
    pub degree_test: Given<'py>,
    pub allow_self_loops: Given<'py>,
    pub planarity: Given<'py>,
    pub min_face: Given<'py>,
    pub max_hypotheses: Given<'py>,
    pub on_limit: Given<'py>,
    pub p_slip: Given<'py>,
    pub likelihood: Given<'py>,
    pub edge_prior: Given<'py>,
    pub vertex_prior: Given<'py>,
    pub revival: Given<'py>,
    pub collapse: Given<'py>,
    pub prior: Given<'py>,
    pub new_place: Given<'py>,
    pub prune_mass: Given<'py>,
    pub outlier_rate: Given<'py>,
    pub outlier_scale: Given<'py>,
    pub threads: Given<'py>,
    pub odometry_drift: Given<'py>,
    pub layout_radius: Given<'py>,
    pub junction_sd: Given<'py>,
    pub heading: Given<'py>,
}

impl Keywords<'_> {
    /// The options these keywords ask for, converted in signature order (the first bad
    /// one is reported); the core checks the values later, in `Tracker::new`.
    pub fn options(self) -> PyResult<core::Options> {
        let paper = core::Options::new(
            convert::noise(&self.edge_noise, "edge_noise")?,
            convert::noise(&self.vertex_noise, "vertex_noise")?,
        );
        let switch =
            |g: Given<'_>, name: &str, default: bool| g.or(default, |v| convert::switch(v, name));
        let gate = self.gate.or(paper.gate, |v| {
            // `None` disables the gate, which is on by default.
            if v.is_none() {
                Ok(None)
            } else {
                convert::real(v, "gate").map(Some)
            }
        })?;
        let posterior_threshold = self
            .posterior_threshold
            .or(paper.posterior_threshold, |v| {
                convert::real(v, "posterior_threshold")
            })?;
        let degree_test = switch(self.degree_test, "degree_test", paper.degree_test)?;
        let allow_self_loops = switch(
            self.allow_self_loops,
            "allow_self_loops",
            paper.allow_self_loops,
        )?;
        let planarity = switch(self.planarity, "planarity", paper.planarity)?;
        let min_face = self.min_face.optional(|v| {
            let message = "is the length of the world's shortest face, an integer from 1 to 4294967295 (or None to disable the face test)";
            let n = convert::count(v, "min_face", message)?;
            u32::try_from(n).map_err(|_| PyValueError::new_err(format!("min_face {message}")))
        })?;
        let max_hypotheses = self.max_hypotheses.optional(|v| {
            convert::count(v, "max_hypotheses", "must be >= 1 (or None for no limit)")
        })?;
        let on_limit = self.on_limit.or(paper.on_limit, convert::on_limit)?;
        let p_slip = self
            .p_slip
            .or(paper.p_slip, |v| convert::real(v, "p_slip"))?;
        let predictive = matches!(paper.likelihood, core::Likelihood::Predictive { .. });
        let likelihood = likelihood(
            self.likelihood.or(predictive, convert::likelihood)?,
            self.edge_prior
                .optional(|v| convert::prior(v, "edge_prior"))?,
            self.vertex_prior
                .optional(|v| convert::prior(v, "vertex_prior"))?,
        )?;
        let revival = self.revival.optional(|v| {
            let message = "is the number of dropped branches kept and must be >= 1 (or None to disable revival)";
            convert::count(v, "revival", message)
        })?;
        let collapse = self.collapse.optional(|v| convert::real(v, "collapse"))?;
        let prior = prior_model(
            self.prior
                .or(prior_name(&paper.prior), convert::prior_name)?,
            self.new_place.optional(convert::new_place)?,
        )?;
        let prune_mass = self
            .prune_mass
            .or(paper.prune_mass, |v| convert::real(v, "prune_mass"))?;
        let outlier_rate = self
            .outlier_rate
            .or(paper.outlier_rate, |v| convert::real(v, "outlier_rate"))?;
        let outlier_scale = self
            .outlier_scale
            .or(paper.outlier_scale, |v| convert::real(v, "outlier_scale"))?;
        let threads = self
            .threads
            .or(paper.threads, |v| convert::threads(Some(v)))?;
        let odometry_drift = self.odometry_drift.optional(drift)?;
        let layout_radius = self
            .layout_radius
            .optional(|v| convert::real(v, "layout_radius"))?;
        let junction_sd = self
            .junction_sd
            .optional(|v| convert::real(v, "junction_sd"))?;
        let heading = switch(self.heading, "heading", paper.heading)?;
        Ok(core::Options {
            edge_noise: paper.edge_noise,
            vertex_noise: paper.vertex_noise,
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
            revival,
            collapse,
            prior,
            prune_mass,
            outlier_rate,
            outlier_scale,
            threads,
            odometry_drift,
            layout_radius,
            junction_sd,
            heading,
        })
    }
}

/// `odometry_drift`: `(translation, heading)`, two real numbers.
fn drift(v: &Bound<'_, PyAny>) -> PyResult<(f64, f64)> {
    let name = "odometry_drift";
    match convert::vector(v, name)?.as_slice() {
        &[t, h] => Ok((t, h)),
        other => Err(PyValueError::new_err(format!(
            "{name} must be (translation, heading) drift per square root metre, e.g. (0.02, 0.005); got {} numbers",
            other.len()
        ))),
    }
}

/// The map prior: `new_place` only makes sense for the arrival prior (its default is
/// accepted with any prior, so that `TopoSlam(..., **slam.options)` always works).
fn prior_model(name: &str, new_place: Option<core::NewPlace>) -> PyResult<core::Prior> {
    let new_place = new_place.unwrap_or_default();
    match name {
        "arrival" => Ok(core::Prior::Arrival { new_place }),
        _ if new_place != core::NewPlace::default() => Err(PyValueError::new_err(
            "new_place is used only with prior=\"arrival\"; pass it too, or drop new_place",
        )),
        "bic" => Ok(core::Prior::Bic),
        _ => Ok(core::Prior::None),
    }
}

/// The likelihood model: priors only make sense for the predictive one.
fn likelihood(
    predictive: bool,
    edge_prior: Option<core::Gaussian>,
    vertex_prior: Option<core::Gaussian>,
) -> PyResult<core::Likelihood> {
    if predictive {
        Ok(core::Likelihood::Predictive {
            edge_prior,
            vertex_prior,
        })
    } else if edge_prior.is_some() || vertex_prior.is_some() {
        Err(PyValueError::new_err(
            "edge_prior and vertex_prior are used only with likelihood=\"predictive\"; pass it too, or drop the priors",
        ))
    } else {
        Ok(core::Likelihood::Paper)
    }
}

/// Every keyword of the constructor with its value in `options`, in signature order, in a
/// form the constructor takes back: `TopoSlam(degree, z_v0, **to_dict(o))` is configured
/// by `o` again.
pub fn to_dict<'py>(py: Python<'py>, options: &core::Options) -> PyResult<Bound<'py, PyDict>> {
    // Destructured without `..`: a new option fails to compile until it is listed here.
    let core::Options {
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
        revival,
        collapse,
        prior: map_prior,
        prune_mass,
        outlier_rate,
        outlier_scale,
        threads,
        odometry_drift,
        layout_radius,
        junction_sd,
        heading,
    } = options;
    let (edge_prior, vertex_prior) = match likelihood {
        core::Likelihood::Paper => (None, None),
        core::Likelihood::Predictive {
            edge_prior,
            vertex_prior,
        } => (edge_prior.as_ref(), vertex_prior.as_ref()),
    };
    let d = PyDict::new(py);
    d.set_item("edge_noise", noise(py, edge_noise)?)?;
    d.set_item("vertex_noise", noise(py, vertex_noise)?)?;
    d.set_item("gate", gate)?;
    d.set_item("posterior_threshold", posterior_threshold)?;
    d.set_item("degree_test", degree_test)?;
    d.set_item("allow_self_loops", allow_self_loops)?;
    d.set_item("planarity", planarity)?;
    d.set_item("min_face", min_face)?;
    d.set_item("max_hypotheses", max_hypotheses)?;
    d.set_item("on_limit", on_limit_name(*on_limit))?;
    d.set_item("p_slip", p_slip)?;
    d.set_item("likelihood", likelihood_name(likelihood))?;
    d.set_item("edge_prior", edge_prior.map(|g| prior(py, g)).transpose()?)?;
    d.set_item(
        "vertex_prior",
        vertex_prior.map(|g| prior(py, g)).transpose()?,
    )?;
    d.set_item("revival", revival)?;
    d.set_item("collapse", collapse)?;
    d.set_item("prior", prior_name(map_prior))?;
    d.set_item("new_place", new_place_value(py, map_prior)?)?;
    d.set_item("prune_mass", prune_mass)?;
    d.set_item("outlier_rate", outlier_rate)?;
    d.set_item("outlier_scale", outlier_scale)?;
    d.set_item("threads", threads_value(*threads))?;
    d.set_item("odometry_drift", odometry_drift)?;
    d.set_item("layout_radius", layout_radius)?;
    d.set_item("junction_sd", junction_sd)?;
    d.set_item("heading", heading)?;
    Ok(d)
}

/// The start's sensed geometry as the constructor takes it (`None` where not recorded,
/// which is wherever its option is off), appended to `d` in signature order.
pub fn add_start<'py>(
    d: &Bound<'py, PyDict>,
    start: Option<(&[f64; 3], f64)>,
    angles: Option<&[f64]>,
) -> PyResult<()> {
    let py = d.py();
    d.set_item(
        "initial_odometry",
        start.map(|(pose, _)| PyArray1::from_slice(py, pose)),
    )?;
    d.set_item("initial_distance", start.map(|(_, s)| s))?;
    d.set_item(
        "initial_junction_angles",
        angles.map(|a| PyArray1::from_slice(py, a)),
    )?;
    Ok(())
}

/// `to_dict` of the defaults, without the noises (which have none).
pub fn defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let unit = core::Noise::Isotropic { variance: 1.0 };
    let d = to_dict(py, &core::Options::new(unit.clone(), unit))?;
    d.del_item("edge_noise")?;
    d.del_item("vertex_noise")?;
    add_start(&d, None, None)?;
    Ok(d)
}

/// A noise as the constructor takes it: the variance, or the `(d, d)` covariance.
fn noise<'py>(py: Python<'py>, noise: &core::Noise) -> PyResult<Bound<'py, PyAny>> {
    match noise {
        core::Noise::Isotropic { variance } => Ok(variance.into_pyobject(py)?.into_any()),
        core::Noise::Full {
            dim, covariance, ..
        } => Ok(PyArray1::from_slice(py, covariance)
            .reshape([*dim, *dim])?
            .into_any()),
    }
}

/// A prior as the constructor takes it: `(mean, covariance)`.
fn prior<'py>(py: Python<'py>, g: &core::Gaussian) -> PyResult<Bound<'py, PyTuple>> {
    PyTuple::new(
        py,
        [
            PyArray1::from_slice(py, &g.mean).into_any(),
            noise(py, &g.covariance)?,
        ],
    )
}

pub fn on_limit_name(on_limit: core::OnLimit) -> &'static str {
    match on_limit {
        core::OnLimit::KeepBest => "keep_best",
        core::OnLimit::Raise => "raise",
    }
}

/// `new_place` as the constructor takes it: `p` or `(a, b)` (the default for another prior).
pub fn new_place_value<'py>(py: Python<'py>, prior: &core::Prior) -> PyResult<Bound<'py, PyAny>> {
    let new_place = match prior {
        core::Prior::Arrival { new_place } => *new_place,
        _ => core::NewPlace::default(),
    };
    Ok(match new_place {
        core::NewPlace::Fixed(p) => p.into_pyobject(py)?.into_any(),
        core::NewPlace::Learned { a, b } => (a, b).into_pyobject(py)?.into_any(),
    })
}

pub fn prior_name(prior: &core::Prior) -> &'static str {
    match prior {
        core::Prior::Bic => "bic",
        core::Prior::None => "none",
        core::Prior::Arrival { .. } => "arrival",
    }
}

pub fn likelihood_name(likelihood: &core::Likelihood) -> &'static str {
    match likelihood {
        core::Likelihood::Paper => "paper",
        core::Likelihood::Predictive { .. } => "predictive",
    }
}

/// `threads` as the constructor takes it: the core's 0 (one per core) is `None`.
pub fn threads_value(threads: usize) -> Option<usize> {
    (threads != 0).then_some(threads)
}
