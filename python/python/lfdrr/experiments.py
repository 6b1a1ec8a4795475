"""The experiments behind lfdrr's reports (``docs/results/``), the same runs as ``lfdrr
experiment registration`` and ``lfdrr experiment view-dependence``: the library runs them, checks
their options and writes their Markdown reports and CSVs; these functions return what they
measured.

Options are the CLI's flags as keywords (``--start-mtre-max 20`` is ``start_mtre_max=20``); a
list option takes a list or a comma-separated string (``methods=["raymarch:r16float:1",
"2pp:32MiB"]``), a path a ``str`` or ``os.PathLike``. An unknown keyword or a bad value raises
``ValueError`` with the words the CLI uses. The defaults write under ``docs/results/`` and bake
under ``target/``: name ``out``, ``csv`` and ``work_dir`` (and for the registration
``landscapes_csv`` and ``landscapes_2d_csv``) to write elsewhere. Ctrl-C stops a run between
two registrations or bake blocks (``KeyboardInterrupt``); the fields baked so far are kept for a
rerun.
"""

import json
import os

from . import _lfdrr

__all__ = ["registration", "view_dependence"]


def _options(ct, options):
    out = {"ct": os.fspath(ct)}
    for key, value in options.items():
        if isinstance(value, (list, tuple)):
            value = ",".join(str(v) for v in value)
        elif isinstance(value, os.PathLike):
            value = os.fspath(value)
        out[key] = value
    return out


def _command(name, ct, options):
    words = [repr(os.fspath(ct))] + [f"{k}={v!r}" for k, v in options.items()]
    return f"lfdrr.experiments.{name}({', '.join(words)})"


def registration(ct, *, verbose=False, **options):
    """Registration with light-field DRRs against the ray-marches by the standard protocol
    (``lfdrr experiment registration``): every method registers every target from the same
    starts, one view and two; writes the report and CSVs and returns ``{"rows": [...],
    "seconds": s}``, a dict per registration (method, views, target, start, mtre_start,
    start_clamped, mtre, mpd, rot_err_deg, trans_err_mm, drrs, seconds, converged).

    ``ct``: the CT (a path). ``verbose``: progress lines on stderr. ``options``: the CLI's
    flags (``methods``, ``targets``, ``starts``, ``pixels``, ``space``, ``views``,
    ``similarity``, ``xray_model``, ``out``, ``csv``, ``work_dir``, ...)."""
    opts = _options(ct, options)
    command = _command("registration", ct, options)
    out = _lfdrr.run_experiment("registration", json.dumps(opts), command, verbose)
    return json.loads(out)


def view_dependence(ct, *, verbose=False, **options):
    """The spread of one pose's DRR across light fields baked in different frames (``lfdrr
    experiment view-dependence``): 2PP, DPP and DPP-equal-area at each budget; writes the
    report, its CSV and ``std-maps.npy`` in ``work_dir``, and returns a list of dicts, one per
    parameterization and budget (name, budget, config, samples, bytes, eps1_dev_mm, all,
    per_frame, spread_mm, spread_rel, max_std_mm, bias_rel, bake_s).

    ``ct``: the CT (a path). ``verbose``: progress lines on stderr. ``options``: the CLI's
    flags (``budgets``, ``sample``, ``pixels``, ``pose``, ``shift_mm``, ``rotate_deg``,
    ``space``, ``out``, ``csv``, ``work_dir``, ...)."""
    opts = _options(ct, options)
    command = _command("view_dependence", ct, options)
    out = _lfdrr.run_experiment("view-dependence", json.dumps(opts), command, verbose)
    return json.loads(out)
