//! Python arguments into Rust values. Every failure is a `TypeError` (wrong kind of value)
//! or `ValueError` (right kind, wrong value) whose message starts with the argument's name;
//! nothing is coerced silently (no bools as numbers, no floats truncated to ints, no
//! integers wrapped).

use numpy::PyReadonlyArrayDyn;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyInt, PyList, PyString, PyTuple};
use topo_slam_core as core;

/// An argument that may be left out: `Default` when it was, whatever it was otherwise. Its
/// extraction never fails, so the conversion below can name the argument in its error.
pub enum Given<'py> {
    Default,
    Value(Bound<'py, PyAny>),
}

impl<'a, 'py> FromPyObject<'a, 'py> for Given<'py> {
    type Error = PyErr;
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        Ok(Given::Value(obj.to_owned()))
    }
}

impl<'py> Given<'py> {
    /// `default` when left out, else the value through `convert`.
    pub fn or<T>(
        self,
        default: T,
        convert: impl FnOnce(&Bound<'py, PyAny>) -> PyResult<T>,
    ) -> PyResult<T> {
        match self {
            Given::Default => Ok(default),
            Given::Value(v) => convert(&v),
        }
    }

    /// `None` when left out or `None`, else the value through `convert`.
    pub fn optional<T>(
        self,
        convert: impl FnOnce(&Bound<'py, PyAny>) -> PyResult<T>,
    ) -> PyResult<Option<T>> {
        match self {
            Given::Value(v) if !v.is_none() => convert(&v).map(Some),
            _ => Ok(None),
        }
    }
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

fn type_error(name: &str, what: &str, obj: &Bound<'_, PyAny>) -> PyErr {
    PyTypeError::new_err(format!("{name} must be {what}, not {}", type_name(obj)))
}

/// A Python integer (or numpy integer) that fits in `i64`.
pub fn int(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<i64> {
    if obj.is_instance_of::<PyBool>() {
        return Err(type_error(name, "an integer", obj));
    }
    obj.extract::<i64>().map_err(|_| {
        let is_integer = obj
            .py()
            .import("operator")
            .and_then(|op| op.call_method1("index", (obj,)))
            .is_ok();
        if is_integer {
            PyValueError::new_err(format!(
                "{name} must fit in a signed 64-bit integer, got {}",
                obj.str().map(|s| s.to_string()).unwrap_or_default()
            ))
        } else {
            type_error(name, "an integer", obj)
        }
    })
}

/// Whether `obj` is a bool, Python's or numpy's.
fn is_bool(obj: &Bound<'_, PyAny>) -> bool {
    obj.is_instance_of::<PyBool>()
        || obj
            .py()
            .import("numpy")
            .and_then(|np| np.getattr("bool_"))
            .is_ok_and(|b| obj.is_instance(&b).unwrap_or(false))
}

/// A count >= 0; a negative one is refused with `message` (after the name).
pub fn count(obj: &Bound<'_, PyAny>, name: &str, message: &str) -> PyResult<usize> {
    let n = int(obj, name)?;
    usize::try_from(n).map_err(|_| PyValueError::new_err(format!("{name} {message}")))
}

/// `threads`: `None` (0: one per core) or a count >= 1.
pub fn threads(obj: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
    match obj {
        Some(v) if !v.is_none() => {
            let n = int(v, "threads")?;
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

/// A real number (not a bool).
pub fn real(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    if is_bool(obj) || obj.is_instance_of::<PyString>() {
        return Err(type_error(name, "a real number", obj));
    }
    obj.extract::<f64>().map_err(|_| {
        if obj.is_instance_of::<PyInt>() {
            PyValueError::new_err(format!("{name} is too large for a float"))
        } else {
            type_error(name, "a real number", obj)
        }
    })
}

/// `True` or `False` (Python's or numpy's).
pub fn switch(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
    obj.extract::<bool>()
        .map_err(|_| type_error(name, "True or False", obj))
}

/// Whether a (nested) list or tuple holds a bool anywhere.
fn holds_bool(obj: &Bound<'_, PyAny>) -> bool {
    if !(obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>()) {
        return false;
    }
    obj.try_iter().is_ok_and(|items| {
        items
            .flatten()
            .any(|item| item.is_instance_of::<PyBool>() || holds_bool(&item))
    })
}

/// An argument's array through `numpy.asarray`, with its dtype kind, refusing what numpy
/// would read as numbers by accident (strings, bytes, bools, `None`).
fn ndarray<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<(Bound<'py, PyAny>, char)> {
    let what = "a number or an array of numbers";
    if obj.is_none()
        || is_bool(obj)
        || obj.is_instance_of::<PyString>()
        || obj.is_instance_of::<PyBytes>()
    {
        return Err(type_error(name, what, obj));
    }
    // numpy reads `[True, 2]` as the integers `[1, 2]`: refuse bools inside sequences too.
    if holds_bool(obj) {
        return Err(PyTypeError::new_err(format!(
            "{name} must hold numbers, not bools"
        )));
    }
    let arr = obj
        .py()
        .import("numpy")?
        .call_method1("asarray", (obj,))
        .map_err(|e| {
            PyValueError::new_err(format!("{name} is not a regular array of numbers: {e}"))
        })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    Ok((arr, kind.chars().next().unwrap_or('?')))
}

/// A float array of any shape from a number, a sequence or an ndarray of reals.
pub fn floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let (arr, kind) = ndarray(obj, name)?;
    if !matches!(kind, 'i' | 'u' | 'f') {
        return Err(PyTypeError::new_err(format!(
            "{name} must hold real numbers, got an array of dtype {}",
            arr.getattr("dtype")?.str()?
        )));
    }
    let arr = arr.call_method1("astype", ("float64",))?;
    let arr: PyReadonlyArrayDyn<'_, f64> = arr.extract()?;
    let view = arr.as_array();
    Ok((view.shape().to_vec(), view.iter().copied().collect()))
}

/// Integers from an integer ndarray or a sequence of ints, 1-D.
pub fn ints(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<i64>> {
    let (arr, kind) = ndarray(obj, name)?;
    let size: usize = arr.getattr("size")?.extract()?;
    // `[]` comes out of numpy as float64; an empty sequence holds no wrong number.
    if !matches!(kind, 'i' | 'u') && size > 0 {
        return Err(PyTypeError::new_err(format!(
            "{name} must hold integers, got an array of dtype {}",
            arr.getattr("dtype")?.str()?
        )));
    }
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    if ndim != 1 {
        return Err(PyValueError::new_err(format!(
            "{name} must be 1-D (one entry per step), got shape {}",
            arr.getattr("shape")?.str()?
        )));
    }
    if kind == 'u' && size > 0 {
        // An unsigned array may hold values that an i64 cannot.
        let max: u64 = arr.call_method0("max")?.extract()?;
        if max > i64::MAX as u64 {
            return Err(PyValueError::new_err(format!(
                "{name} must fit in signed 64-bit integers, got {max}"
            )));
        }
    }
    let arr = arr.call_method1("astype", ("int64",))?;
    let arr: PyReadonlyArrayDyn<'_, i64> = arr.extract()?;
    Ok(arr.as_array().iter().copied().collect())
}

/// A measurement: a number or a 1-D array.
pub fn vector(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let (shape, data) = floats(obj, name)?;
    if shape.len() > 1 {
        return Err(PyValueError::new_err(format!(
            "{name} must be a number or a 1-D array, got shape {shape:?}"
        )));
    }
    Ok(data)
}

/// A noise: a scalar variance, a 1-D diagonal or a 2-D covariance matrix.
pub fn noise(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<core::Noise> {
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
    .map_err(crate::to_py)
}

/// A row per step: `(K,)` for one-component measurements or `(K, d)`; returns `K`.
pub fn rows(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(usize, Vec<f64>)> {
    let (shape, data) = floats(obj, name)?;
    match shape.as_slice() {
        [k] | [k, _] => Ok((*k, data)),
        _ => Err(PyValueError::new_err(format!(
            "{name} must be 1-D (one value per step) or 2-D (one row per step), got shape {shape:?}"
        ))),
    }
}

/// A rotation system in the `Hypothesis.slots` form.
pub fn rotation(slots: &Bound<'_, PyAny>) -> PyResult<core::Rotation> {
    let bad = || {
        PyTypeError::new_err(
            "slots must be a sequence, per vertex, of sequences, per slot, of None or a (vertex, slot) pair of non-negative ints",
        )
    };
    let not_a_sequence = |o: &Bound<'_, PyAny>| {
        o.is_instance_of::<PyString>()
            || o.is_instance_of::<PyBytes>()
            || o.is_instance_of::<PyDict>()
            || o.hasattr("__contains__").unwrap_or(false)
                && !o.hasattr("__getitem__").unwrap_or(true)
    };
    if not_a_sequence(slots) {
        return Err(bad());
    }
    let mut out = Vec::new();
    for row in slots.try_iter().map_err(|_| bad())? {
        let row = row?;
        if not_a_sequence(&row) {
            return Err(bad());
        }
        let mut r = Vec::new();
        for twin in row.try_iter().map_err(|_| bad())? {
            let twin = twin?;
            if twin.is_none() {
                r.push(None);
                continue;
            }
            let (w, t): (Bound<'_, PyAny>, Bound<'_, PyAny>) = twin.extract().map_err(|_| bad())?;
            let part = |o: &Bound<'_, PyAny>| -> PyResult<u32> {
                let v = int(o, "slots")?;
                u32::try_from(v).map_err(|_| {
                    PyValueError::new_err(format!(
                        "slots entries must be non-negative vertex and slot numbers, got {v}"
                    ))
                })
            };
            r.push(Some((part(&w)?, part(&t)?)));
        }
        out.push(r);
    }
    Ok(out)
}

/// `on_limit`: `"keep_best"` or `"raise"`.
pub fn on_limit(obj: &Bound<'_, PyAny>) -> PyResult<core::OnLimit> {
    let name: String = obj
        .extract()
        .map_err(|_| type_error("on_limit", "\"keep_best\" or \"raise\"", obj))?;
    match name.as_str() {
        "keep_best" => Ok(core::OnLimit::KeepBest),
        "raise" => Ok(core::OnLimit::Raise),
        _ => Err(PyValueError::new_err(format!(
            "on_limit must be \"keep_best\" or \"raise\", got {name:?}"
        ))),
    }
}

/// `likelihood`: `"paper"` or `"predictive"` (the priors come separately).
pub fn likelihood(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    let name: String = obj
        .extract()
        .map_err(|_| type_error("likelihood", "\"paper\" or \"predictive\"", obj))?;
    match name.as_str() {
        "paper" => Ok(false),
        "predictive" => Ok(true),
        _ => Err(PyValueError::new_err(format!(
            "likelihood must be \"paper\" or \"predictive\", got {name:?}"
        ))),
    }
}

/// The map prior's name: `"bic"`, `"none"` or `"arrival"`.
pub fn prior_name(obj: &Bound<'_, PyAny>) -> PyResult<&'static str> {
    let name: String = obj
        .extract()
        .map_err(|_| type_error("prior", "\"bic\", \"none\" or \"arrival\"", obj))?;
    match name.as_str() {
        "bic" => Ok("bic"),
        "none" => Ok("none"),
        "arrival" => Ok("arrival"),
        _ => Err(PyValueError::new_err(format!(
            "prior must be \"bic\", \"none\" or \"arrival\", got {name:?}"
        ))),
    }
}

/// The arrival prior's chance of a new place: a probability, or `(a, b)` Beta
/// pseudo-counts (the core checks the ranges).
pub fn new_place(obj: &Bound<'_, PyAny>) -> PyResult<core::NewPlace> {
    if let Ok((a, b)) = obj.extract::<(Bound<'_, PyAny>, Bound<'_, PyAny>)>() {
        return Ok(core::NewPlace::Learned {
            a: real(&a, "new_place")?,
            b: real(&b, "new_place")?,
        });
    }
    real(obj, "new_place")
        .map(core::NewPlace::Fixed)
        .map_err(|_| type_error("new_place", "a probability or an (a, b) pair", obj))
}

/// A prior `(mean, covariance)`: a mean vector and a covariance given like a noise.
pub fn prior(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<core::Gaussian> {
    let pair = obj
        .extract::<(Bound<'_, PyAny>, Bound<'_, PyAny>)>()
        .map_err(|_| type_error(name, "a (mean, covariance) pair", obj))?;
    let mean = vector(&pair.0, name)?;
    let covariance = noise(&pair.1, name)?;
    if let Some(d) = covariance.dim() {
        if d != mean.len() {
            return Err(PyValueError::new_err(format!(
                "{name}: the mean has {} components but the covariance is {d}x{d}",
                mean.len()
            )));
        }
    }
    Ok(core::Gaussian { mean, covariance })
}
