//! Python bindings of cppo: the extension module `cppo._core`, which the Python package in
//! `python/cppo/` wraps into a Gymnasium env (`cppo.make`), a Gymnasium vector env
//! (`cppo.make_vec`) and `cppo.load_policy`.
//!
//! The Rust crates below stay free of Python: this crate converts at the boundary only.
//! - Settings arrive as Python keyword arguments with the keys of the TOML `[env]` section,
//!   are merged over the defaults as TOML values, deserialised by `cppo_env::EnvConfig`'s serde
//!   impl and checked by its `validate()` ([`config`]); errors become `ValueError` naming the
//!   key.
//! - Stepping calls the same `NavEnv` code as the trainer and `cppo eval` (the vector env uses
//!   the batched `NavEnv::step_many`), with the GIL released; arrays cross as numpy arrays.
//! - Every entry point runs under [`convert::guard`]: a Rust panic becomes a `RuntimeError`.

pub mod config;
pub mod convert;
pub mod env;
pub mod policy;
pub mod vector;

use pyo3::prelude::*;

/// Panics on purpose inside the guard; the tests check that it arrives as a `RuntimeError`.
#[pyfunction]
fn _panic_for_tests(message: &str) -> PyResult<()> {
    convert::guard(|| panic!("{message}"))
}

/// Episode seeds of `cppo eval --seed SEED --episodes N`, in order (to replay its episodes
/// with `reset(options={"episode_seed": s})`).
#[pyfunction]
fn eval_episode_seeds(seed: u64, episodes: usize) -> Vec<u64> {
    use rand::RngCore;
    let mut rng = cppo_env::stream_rng(seed, cppo_algo::eval::STREAM_EVAL_EPISODES);
    (0..episodes).map(|_| rng.next_u64()).collect()
}

/// The default task: every `[env]` key with its default value.
#[pyfunction]
fn default_config(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    convert::to_py(py, &toml::Value::Table(config::default_table()))
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("VERSION", env!("CARGO_PKG_VERSION"))?;
    m.add("CRASH_NAMES", env::CRASH_NAMES.to_vec())?;
    m.add("ACT_DIM", cppo_env::ACT_DIM)?;
    m.add_class::<env::NavCore>()?;
    m.add_class::<vector::VecCore>()?;
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    m.add_function(wrap_pyfunction!(eval_episode_seeds, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    Ok(())
}
