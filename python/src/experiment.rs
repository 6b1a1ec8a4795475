//! `lfdrr.experiments`: the library's experiments (`lfdrr experiment`) from Python. The options
//! arrive as JSON (the Python wrapper's keywords) and are checked by the library; the outcome
//! returns as JSON.

use std::sync::Arc;

use pyo3::prelude::*;

use lfdrr::cancel::Cancel;
use lfdrr::experiment::{registration, view_dependence, written_by, Hooks};

use super::{gpu, interruptible, value_err};

/// Runs the experiment ``kind`` (``"registration"`` or ``"view-dependence"``) with the options
/// ``options_json`` (a JSON object of the keywords of ``lfdrr.experiments``), ``command`` named
/// as the report's maker; progress lines on stderr when ``verbose``. Returns the outcome as
/// JSON. Call it through ``lfdrr.experiments``.
#[pyfunction]
#[pyo3(signature = (kind, options_json, command, verbose=false))]
pub fn run_experiment(
    py: Python<'_>,
    kind: &str,
    options_json: &str,
    command: &str,
    verbose: bool,
) -> PyResult<String> {
    let cancel = Cancel::new();
    let hooks = Hooks {
        log: Arc::new(move |line| {
            if verbose {
                eprintln!("{line}")
            }
        }),
        cancel: cancel.clone(),
        ..Hooks::default()
    };
    let bad = |e: serde_json::Error| value_err(format!("{kind}: {e}"));
    let by = written_by(command);
    let json = match kind {
        "registration" => {
            let config = registration::Config {
                written_by: by,
                ..serde_json::from_str(options_json).map_err(bad)?
            };
            let out = interruptible(py, &cancel, || registration::run(gpu()?, &config, &hooks))?;
            serde_json::to_string(&out)
        }
        "view-dependence" => {
            let config = view_dependence::Config {
                written_by: by,
                ..serde_json::from_str(options_json).map_err(bad)?
            };
            let out = interruptible(py, &cancel, || {
                view_dependence::run(gpu()?, &config, &hooks)
            })?;
            serde_json::to_string(&out)
        }
        other => {
            let reason = format!("kind `{other}`: registration or view-dependence");
            return Err(value_err(reason));
        }
    };
    json.map_err(|e| value_err(format!("{kind}: its outcome as JSON: {e}")))
}
