"""Artifacts the stages exchange: the state point, RDFs and potential tables (HDF5 with
``unit`` attributes), and the frames a stage reads."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.estimators.boltzmann import PotentialTable
from mzdpd.io.atomic import atomic_output
from mzdpd.io.errors import TableFileError, hdf5_problem
from mzdpd.io.h5md import check_input_file
from mzdpd.pipeline.stages.state_point import (  # noqa: F401 (the stages' names for them)
    CG_TRAJECTORY,
    STATE_POINT,
    state_point,
    write_state_point,
)


def cg_trajectory(context) -> Path:
    return context.input("md", "map") / CG_TRAJECTORY


def cg_start_state(context):
    """The last frame of the mapped CG trajectory as an engine State (positions wrapped into
    the box; at rest and of type 0 where the file stores no velocities or species; no bonds),
    the start of every engine run that continues from the MD (IBI, dpd, validate)."""
    from mzdpd.dpd.initial_state import state_from_h5md

    return state_from_h5md(cg_trajectory(context), group="trajectory", wrap=True)


def skipped_frames(context) -> slice:
    """Frames after ``estimate.skip_ps`` of the CG trajectory."""
    sp = state_point(context)
    first = math.ceil(context.scene.estimate.skip_ps / sp["cg_sample_dt"] - 1e-9)
    return slice(first, None)


def save_rdf(path: Path, rdf, provenance: dict[str, Any] | None = None) -> None:
    """RDF g_ab(r) (n_types, n_types, n_bins) with block errors, bin centres and edges in nm."""
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as f:
        for name, unit in (("r", "nm"), ("edges", "nm"), ("g", "1"), ("g_error", "1")):
            f.create_dataset(name, data=np.asarray(getattr(rdf, name)))
            f[name].attrs["unit"] = unit
        f.attrs["type_names"] = json.dumps(list(rdf.type_names))
        f.attrs["n_frames"] = int(rdf.n_frames)
        f.attrs["provenance"] = json.dumps(provenance or {}, default=str)


def _open_table(path: Path, what: str) -> h5py.File:
    """A saved table file opened for reading, or :class:`TableFileError` naming it."""
    p = check_input_file(path, what, TableFileError)
    try:
        return h5py.File(p, "r")
    except OSError as exc:
        raise TableFileError(
            f"{p}: {hdf5_problem(p, exc)}, so not {'an' if what[0] in 'AEFHILMNORSX' else 'a'} "
            f"{what}; rerun the stage that writes it "
            f"(mzdpd run SCENE --force {p.parent.name})"
        ) from None


def _table_problem(path: Path, what: str, exc: BaseException) -> TableFileError:
    stage = Path(path).parent.name
    return TableFileError(
        f"{path}: not a complete {what} ({' '.join(str(exc).split())[:200]}); rerun the stage "
        f"that writes it (mzdpd run SCENE --force {stage})"
    )


def load_rdf(path: Path) -> dict[str, Any]:
    """The RDF :func:`save_rdf` wrote; :class:`TableFileError` if the file is not one."""
    with _open_table(path, "RDF file") as f:
        try:
            out = {name: f[name][()] for name in ("r", "edges", "g", "g_error")}
            out["type_names"] = tuple(json.loads(f.attrs["type_names"]))
            out["n_frames"] = int(f.attrs["n_frames"])
        except (KeyError, OSError, RuntimeError, ValueError, TypeError, AttributeError) as exc:
            raise _table_problem(path, "RDF file", exc) from None
    return out


#: what the friction stage writes of each Green–Kubo fit in the weight form, as attributes of its
#: ``fit_<which>`` table: γ₀ (amu/ps, as the model term holds it: >= 0), s, and the estimate's
#: uncertainty (standard errors, χ²_red)
FRICTION_WEIGHT_ATTRS = ("gamma0", "exponent", "gamma0_error", "exponent_error", "chi2_reduced")


def save_friction_fits(f: h5py.File, cutoff: float, parallel, perpendicular) -> None:
    """The Green–Kubo fits (:class:`~mzdpd.estimators.FrictionFit` or None) into an open
    ``friction.h5``: each tabulated on 201 points of [0, r_c] (``fit_r``, ``fit_<which>``, for
    plots and for a spline fit, whose table it is), and a weight-form fit's parameters as that
    table's attributes (:data:`FRICTION_WEIGHT_ATTRS`), the form the model takes."""
    from mzdpd.model import WeightFriction

    grid = np.linspace(0.0, cutoff, 201)
    f["fit_r"] = grid
    f["fit_r"].attrs["unit"] = "nm"
    for which, fit in (("parallel", parallel), ("perpendicular", perpendicular)):
        values = fit(grid, cutoff) if fit is not None else np.zeros_like(grid)
        ds = f.create_dataset(f"fit_{which}", data=np.clip(values, 0.0, None))
        ds.attrs["unit"] = "amu ps-1"
        ds.attrs["method"] = fit.method if fit is not None else "none"
        if fit is not None and isinstance(fit.term, WeightFriction):
            ds.attrs["gamma0"] = float(fit.term.gamma)
            ds.attrs["exponent"] = float(fit.term.exponent)
            for name in FRICTION_WEIGHT_ATTRS[2:]:
                ds.attrs[name] = float(getattr(fit, name))


def load_friction_terms(path: Path):
    """(γ∥, γ⊥) model terms of a ``friction.h5``: a weight-form fit as its parameters
    (:class:`~mzdpd.model.WeightFriction` γ₀ (1 − r/r_c)^s), a spline fit as its table
    (:class:`~mzdpd.model.TabulatedFriction`), None for no or a zero friction. A file written
    before the parameters were stored gives its tables (as it did then)."""
    from mzdpd.model import TabulatedFriction, WeightFriction

    terms = []
    with _open_table(path, "friction file") as f:
        try:
            r = f["fit_r"][()]
            for which in ("parallel", "perpendicular"):
                ds = f[f"fit_{which}"]
                if ds.attrs.get("method") == "weight" and "gamma0" in ds.attrs:
                    gamma0, exponent = float(ds.attrs["gamma0"]), float(ds.attrs["exponent"])
                    terms.append(WeightFriction(gamma0, exponent) if gamma0 > 0.0 else None)
                    continue
                values = ds[()]
                keep = which == "parallel" or bool(np.any(values > 0))
                terms.append(TabulatedFriction(r, values) if keep else None)
        except (KeyError, OSError, RuntimeError, ValueError, TypeError, AttributeError) as exc:
            raise _table_problem(path, "friction file", exc) from None
    return terms[0], terms[1]


_TABLE_ARRAYS = {
    "r": "nm",
    "potential": "kJ mol-1",
    "force": "kJ mol-1 nm-1",
    "potential_error": "kJ mol-1",
    "force_error": "kJ mol-1 nm-1",
}


def save_potentials(path: Path, tables: dict[tuple[str, str], PotentialTable], **attrs) -> None:
    """One group ``<a>-<b>`` per type pair holding a :class:`PotentialTable`."""
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as f:
        for key, value in attrs.items():
            f.attrs[key] = json.dumps(value, default=str)
        for (a, b), table in tables.items():
            g = f.create_group(f"{a}-{b}")
            for name, unit in _TABLE_ARRAYS.items():
                value = getattr(table, name)
                if value is not None:
                    g.create_dataset(name, data=np.asarray(value))
                    g[name].attrs["unit"] = unit
            g.attrs["valid_from"] = table.valid_from
            g.attrs["cutoff"] = table.cutoff
            g.attrs["method"] = table.method
            g.attrs["notes"] = json.dumps(list(table.notes))
            g.attrs["warnings"] = json.dumps(list(table.warnings))
            for name in ("g_at_cutoff", "g_at_cutoff_error"):
                if getattr(table, name) is not None:
                    g.attrs[name] = float(getattr(table, name))


def load_potentials(path: Path) -> dict[tuple[str, str], PotentialTable]:
    """The tables :func:`save_potentials` wrote; :class:`TableFileError` if the file is not
    a potential file."""
    out = {}
    with _open_table(path, "potential table file") as f:
        try:
            for key, g in f.items():
                parts = key.split("-")
                if len(parts) != 2 or not isinstance(g, h5py.Group):
                    raise ValueError(f"{key!r} is not a bead type pair group <a>-<b>")
                a, b = parts
                arrays = {name: g[name][()] if name in g else None for name in _TABLE_ARRAYS}
                out[(a, b)] = PotentialTable(
                    valid_from=float(g.attrs["valid_from"]),
                    cutoff=float(g.attrs["cutoff"]),
                    method=str(g.attrs["method"]),
                    notes=tuple(json.loads(g.attrs["notes"])),
                    warnings=tuple(json.loads(g.attrs["warnings"])),
                    g_at_cutoff=float(g.attrs["g_at_cutoff"]) if "g_at_cutoff" in g.attrs else None,
                    g_at_cutoff_error=float(g.attrs["g_at_cutoff_error"])
                    if "g_at_cutoff_error" in g.attrs
                    else None,
                    **arrays,
                )
        except (KeyError, OSError, RuntimeError, ValueError, TypeError, AttributeError) as exc:
            raise _table_problem(path, "potential table file", exc) from None
    if not out:
        raise TableFileError(
            f"{path}: holds no potential tables (no <a>-<b> groups); rerun the stage that writes "
            f"it (mzdpd run SCENE --force {Path(path).parent.name})"
        )
    return out


def type_pairs(type_names: tuple[str, ...]) -> list[tuple[int, int]]:
    n = len(type_names)
    return [(i, j) for i in range(n) for j in range(i, n)]


#: the most time blocks D_MD's error is taken from (diffusion_time_blocks' default)
MD_TIME_BLOCKS = 8


def md_time_block_factor(n_frames: int, dt: float, t_max: float) -> float:
    """The block length, in units of the Einstein fit's largest lag ``t_max`` (ps), that makes
    ``MD_TIME_BLOCKS`` blocks of ``n_frames`` frames ``dt`` ps apart cover the whole trajectory,
    and at least 2 (blocks of twice the largest lag, nearly independent).

    :func:`~mzdpd.analysis.diffusion_time_blocks` cuts blocks of ``block_factor · t_max`` and
    keeps at most ``max_blocks`` of them: with its default factor 2, a 2-ns trajectory fitted up
    to 32 ps would give 8 blocks of 64 ps from its first 0.5 ns, and an error std/√8 that is the
    error of a 0.5-ns run (twice that of the 2-ns D it is quoted for)."""
    per_block = n_frames // MD_TIME_BLOCKS - 2  # frames: ceil(f t_max/dt) + 1 fit 8 times
    return max(2.0, per_block * dt / t_max)


def md_dynamics(context, frames: slice, max_lag_ps: float) -> dict[str, Any]:
    """MSD, D and VACF of the mapped MD beads, by the engine's estimator: the multiple-origin
    MSD up to ``max_lag_ps`` (at most a quarter of the frames), D from the Einstein fit over 20–80
    % of the longest lag (the CG side's default range when the lags match).

    D's error is the larger of the scatter of D over independent time blocks
    (:func:`~mzdpd.analysis.diffusion_time_blocks`: at least twice the fit's largest lag long,
    Student-t factor; it holds the time-correlated and collective fluctuations a second run
    sees) and the particle-subset error; with fewer than 2 blocks only the latter exists and
    ``"D_blocks"`` says so. The blocks cover the whole trajectory (:func:`md_time_block_factor`),
    so the error is that of the D fitted to all of it."""
    from mzdpd.analysis import (
        diffusion_coefficient,
        diffusion_time_blocks,
        msd_vacf_from_trajectory,
        with_time_block_error,
    )
    from mzdpd.estimators import EstimatorError
    from mzdpd.io.h5md import read_h5md
    from mzdpd.validation.metrics import DiffusionMetric

    sp = state_point(context)
    cg = read_h5md(cg_trajectory(context), group="trajectory", frames=frames)
    dt = sp["cg_sample_dt"]
    max_lag = max(4, min(cg.n_frames // 4, round(max_lag_ps / dt)))
    msd, vacf = msd_vacf_from_trajectory(
        cg.position, cg.velocity, dt, max_lag, box=cg.box[0], types=cg.species
    )
    try:
        fit = diffusion_coefficient(msd)
    except ValueError as exc:
        raise EstimatorError(
            f"{cg_trajectory(context)}: {cg.n_frames} frames every {dt:g} ps are too few for "
            f"the MSD up to {max_lag_ps:g} ps ({exc}); map a longer trajectory or store "
            "frames more often"
        ) from None
    blocks = diffusion_time_blocks(
        cg.position,
        dt,
        fit.fit_range,
        box=cg.box[0],
        max_blocks=MD_TIME_BLOCKS,
        block_factor=md_time_block_factor(cg.n_frames, dt, fit.fit_range[1]),
    )
    fit = with_time_block_error(fit, blocks)  # the larger error, as for D_CG
    d = DiffusionMetric(
        fit.D, fit.D_error, fit_range=tuple(fit.fit_range), error_method=fit.error_method
    )
    return {"msd": msd, "vacf": vacf, "D": d, "D_blocks": blocks, "n_frames": cg.n_frames}


def subset_error(subsets: np.ndarray, sizes: np.ndarray) -> np.ndarray | None:
    """Standard error per lag of a correlation curve from its disjoint particle subsets
    ((n_types, n_subsets, L) curves, (n_types, n_subsets) sizes; one type or all pooled with
    particle-number weights): std(subset curves, ddof=1)/√n_subsets; None with < 2 subsets."""
    subsets = np.asarray(subsets, dtype=np.float64)
    sizes = np.asarray(sizes, dtype=np.float64)
    weight = sizes.sum(axis=0)
    keep = weight > 0
    if keep.sum() < 2:
        return None
    pooled = (sizes[:, :, None] * subsets).sum(axis=0)[keep] / weight[keep][:, None]
    return np.std(pooled, axis=0, ddof=1) / math.sqrt(pooled.shape[0])
