//! Python values ⇄ TOML values (the settings), and the panic guard of every entry point.

use crate::config::Override;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use std::panic::{catch_unwind, AssertUnwindSafe};
use toml::Value;

/// A Python setting value as TOML: bool, int, float (and numpy scalars), str, list or tuple,
/// dict with string keys. `key` names the setting in errors.
pub fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        let i: i64 = v.extract().map_err(|_| {
            PyValueError::new_err(format!("{key}: integer {v} does not fit in 64 bits"))
        })?;
        return Ok(Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(Value::Float(v.extract()?));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(Value::String(s.extract::<String>()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k.extract().map_err(|_| {
                PyValueError::new_err(format!("{key}: table keys must be strings, got {k}"))
            })?;
            let sub = format!("{key}.{k}");
            t.insert(k, to_toml(&x, &sub)?);
        }
        return Ok(Value::Table(t));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let mut out = Vec::new();
        for (i, x) in v.try_iter()?.enumerate() {
            out.push(to_toml(&x?, &format!("{key}[{i}]"))?);
        }
        return Ok(Value::Array(out));
    }
    // numpy scalars and arrays: through their Python equivalents.
    if v.hasattr("tolist")? {
        return to_toml(&v.call_method0("tolist")?, key);
    }
    Err(PyValueError::new_err(format!(
        "{key}: unsupported value {} of type {}, expected a bool, number, string, list or dict",
        v.repr()?,
        v.get_type().name()?
    )))
}

/// Keyword arguments as overrides: `reward={"crash_penalty": 1}` and
/// `**{"reward.crash_penalty": 1}` mean the same.
pub fn overrides(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<Override>> {
    let mut out = Vec::new();
    if let Some(kwargs) = kwargs {
        for (k, v) in kwargs.iter() {
            let k: String = k.extract()?;
            let value = to_toml(&v, &format!("env.{k}"))?;
            out.push((k.split('.').map(String::from).collect(), value));
        }
    }
    Ok(out)
}

/// A TOML value as a plain Python object (dicts, lists, floats, ints, bools, strings).
pub fn to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Boolean(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Integer(i) => i.into_pyobject(py)?.into_any(),
        Value::Float(f) => PyFloat::new(py, *f).into_any(),
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Datetime(d) => PyString::new(py, &d.to_string()).into_any(),
        Value::Array(a) => {
            let items = a
                .iter()
                .map(|x| to_py(py, x))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any()
        }
        Value::Table(t) => {
            let d = PyDict::new(py);
            for (k, x) in t {
                d.set_item(k, to_py(py, x)?)?;
            }
            d.into_any()
        }
    })
}

/// Runs `f`; a Rust panic inside becomes a Python `RuntimeError` (an `Exception`, unlike
/// PyO3's own `PanicException`, so `except Exception` catches it) instead of unwinding into
/// the interpreter.
pub fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error in cppo (a bug, please report it): {msg}"
            )))
        }
    }
}

/// A config error as a Python `ValueError`.
pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}
