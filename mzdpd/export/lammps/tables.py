"""The LAMMPS table files: ``pair.table`` (``pair_style table linear N``, one section per pair
with a conservative force) and ``bond.table`` (``bond_style table linear N``).

Pair sections are ``N n RSQ r_in r_c``: n points uniform in r² from the inner cutoff r_in to
the pair cutoff r_c, the built-in engine's own tabulated force and its integral
U(r) = ∫_r^{r_c} f(s) ds (:mod:`mzdpd.export.lammps` explains the first point and the reported
interpolation errors), made consistent with LAMMPS's −dE/dr check by
:func:`check_consistent_energy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mzdpd import __version__
from mzdpd.export.lammps.units import LammpsUnits, fmt, table_keyword
from mzdpd.io.atomic import atomic_write_text
from mzdpd.model.cgmodel import CGModel, ModelTables

__all__ = [
    "PairTableSection",
    "check_consistent_energy",
    "engine_energy",
    "engine_force",
    "inner_cutoff",
    "lammps_inconsistent_forces",
    "pair_table_section",
    "rsq_grid",
    "write_bond_tables",
    "write_pair_tables",
]


def engine_force(tables: ModelTables, row: int, r: np.ndarray) -> np.ndarray:
    """The engine's tabulated force (linear in r between its grid points) at r < r_c."""
    n = tables.n_points
    s = np.clip(r * tables.inv_dr[row], 0.0, n - 1)
    q = np.minimum(s.astype(np.int64), n - 2)
    frac = s - q
    fb = tables.force[row, q]
    return fb + (tables.force[row, q + 1] - fb) * frac


def engine_energy(tables: ModelTables, row: int, r: np.ndarray) -> np.ndarray:
    """U(r) = ∫_r^{r_c} f, the exact integral of the engine's linear force table."""
    n = tables.n_points
    s = np.clip(r * tables.inv_dr[row], 0.0, n - 1)
    q = np.minimum(s.astype(np.int64), n - 2)
    frac = s - q
    fb = tables.force[row, q]
    df = tables.force[row, q + 1] - fb
    dr = 1.0 / tables.inv_dr[row]
    return tables.energy[row, q + 1] + dr * (1.0 - frac) * (fb + 0.5 * df * (1.0 + frac))


def inner_cutoff(
    tables: ModelTables, row: int, kT: float, inner_barrier: float, inner_fraction: float
) -> float:
    """The table's inner cutoff r_in (nm): the largest grid r below which U(r) >= ``inner_barrier``
    kT, and at least ``inner_fraction`` r_c (a soft core that reaches r = 0)."""
    rc = float(tables.cutoff[row])
    floor = inner_fraction * rc
    if kT <= 0.0:
        return floor
    n = tables.n_points
    r = np.linspace(0.0, rc, n)
    high = tables.energy[row, :n] >= inner_barrier * kT
    if not high[0]:
        return floor
    last = int(np.argmin(high)) - 1 if not high.all() else n - 1
    return max(floor, float(r[last]))


def rsq_grid(r_in: float, rc: float, n: int) -> np.ndarray:
    """The n radii of an RSQ table from r_in to r_c, uniform in r²."""
    # exactly as LAMMPS computes the radii of an RSQ table (pair_table.cpp read_table)
    i = np.arange(n, dtype=np.float64)
    return np.sqrt(r_in * r_in + (rc * rc - r_in * r_in) * i / (n - 1))


def lammps_inconsistent_forces(r: np.ndarray, e: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The interior points LAMMPS's ``pair_style table`` counts as "inconsistent with −dE/dr"
    when it reads a table (pair_table.cpp, ``read_table``): f_i below both or above both of
    the secant slopes −(e_i − e_{i−1})/(r_i − r_{i−1}) and −(e_{i+1} − e_i)/(r_{i+1} − r_i).
    Returns their indices into ``r``."""
    f_left = -(e[1:-1] - e[:-2]) / (r[1:-1] - r[:-2])
    f_right = -(e[2:] - e[1:-1]) / (r[2:] - r[1:-1])
    fi = f[1:-1]
    bad = ((fi < f_left) & (fi < f_right)) | ((fi > f_left) & (fi > f_right))
    return np.flatnonzero(bad) + 1


def check_consistent_energy(
    r: np.ndarray, f: np.ndarray, e_exact: np.ndarray, margin: float
) -> np.ndarray:
    """The energy table closest to ``e_exact`` (U = ∫_r^{r_c} f of the force the engine uses)
    that passes LAMMPS's −dE/dr check at every interior point, with U(r_c) = e_exact[-1].

    LAMMPS flags f_i when it lies outside both neighbouring secant slopes of the written energy.
    The exact integral of a force fails that test wherever the sampled force has a local
    extremum (an inflection point of U: every interval average beside a maximum lies below it),
    and a force table with a wiggle per spline knot or a noisy estimate has many (278 of 5001 for
    the star_melt_small model). So the secant slope s_k of each interval k is chosen, and U
    summed from them (U_{k−1} = U_k + s_k Δr_k): each interior point gets an orientation,
    s_i ≤ f_i − ε ≤ f_i + ε ≤ s_{i+1} or the reverse, which puts box bounds on every s_k from its
    two end points; the orientations are those that minimise Σ_k ((s_k − a_k) Δr_k)² with s_k
    the exact average a_k clipped into its bounds (a two-state Viterbi pass over the points;
    alternating orientations are always feasible). ``margin`` ε keeps the check robust to the
    rounding of the written numbers. Where the exact integral already passes, s_k = a_k and U is
    unchanged; elsewhere U moves by about |f'| Δr² per extremum (reported by the export).
    """
    r = np.asarray(r, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    e_exact = np.asarray(e_exact, dtype=np.float64)
    n = r.size
    if n < 3:
        return e_exact.copy()
    dr = np.diff(r)  # interval k = 1..n−1 is dr[k − 1], between points k − 1 and k
    a = (e_exact[:-1] - e_exact[1:]) / dr
    inf = np.inf
    # bounds on s of interval k from its left point (k − 1, as that point's right secant) and
    # its right point (k, as its left secant), for orientation 0 (s_i ≤ f_i ≤ s_{i+1}) and 1
    left_lo = np.stack([f[:-1] + margin, np.full(n - 1, -inf)])  # [orientation, interval]
    left_hi = np.stack([np.full(n - 1, inf), f[:-1] - margin])
    right_lo = np.stack([np.full(n - 1, -inf), f[1:] + margin])
    right_hi = np.stack([f[1:] - margin, np.full(n - 1, inf)])
    # the end points are not checked: no bound from them
    left_lo[:, 0], left_hi[:, 0] = -inf, inf
    right_lo[:, -1], right_hi[:, -1] = -inf, inf
    lo = np.maximum(left_lo[:, None, :], right_lo[None, :, :])  # [o_left, o_right, interval]
    hi = np.minimum(left_hi[:, None, :], right_hi[None, :, :])
    slope = np.clip(a, lo, hi)
    cost = np.where(lo <= hi, ((slope - a) * dr) ** 2, inf)
    # Viterbi over the points 0..n−1 (orientation of point 0 and n−1 is immaterial: costs
    # over it are equal for both of its states)
    best = np.zeros(2)
    back = np.zeros((n - 1, 2), dtype=np.int64)
    for k in range(n - 1):
        total = best[:, None] + cost[:, :, k]  # [o_left, o_right]
        back[k] = np.argmin(total, axis=0)
        best = total[back[k], [0, 1]]
    o_right = int(np.argmin(best))
    s_k = np.empty(n - 1)
    for k in range(n - 2, -1, -1):
        o_left = int(back[k, o_right])
        s_k[k] = slope[o_left, o_right, k]
        o_right = o_left
    e = np.empty(n)
    e[-1] = e_exact[-1]
    e[:-1] = e_exact[-1] + np.cumsum((s_k * dr)[::-1])[::-1]
    return e


@dataclass(frozen=True)
class PairTableSection:
    """One pair's section of ``pair.table``: keyword, inner cutoff (LAMMPS length), the
    interpolation errors (module docstring of :mod:`mzdpd.export.lammps`) and its text lines."""

    keyword: str
    inner_cutoff: float
    interpolation_error: float  # ∫|f_L − f| r² dr / ∫|f| r² dr (interval midpoints)
    interpolation_max_error: float  # max |f_L − f| / max |f| (near r_in)
    lines: tuple[str, ...]
    #: interior points where the exact integral U = ∫f would fail LAMMPS's −dE/dr check (the
    #: sampled force's local extrema), and the largest |U_written − ∫f| that passing it took
    #: (LAMMPS energy units); f itself is the engine's everywhere
    energy_adjusted_points: int = 0
    energy_max_adjustment: float = 0.0


def pair_table_section(
    model: CGModel,
    tables: ModelTables,
    row: int,
    units: LammpsUnits,
    *,
    kT: float,
    n_points: int,
    inner_barrier: float,
    inner_fraction: float,
) -> PairTableSection:
    """The section of pair ``row``: the engine's force f and U = ∫_r^{r_c} f on the RSQ grid of
    ``n_points`` radii that LAMMPS recomputes from r_in and r_c."""
    u = units
    p = model.pairs[row]
    rc = p.cutoff
    keyword = table_keyword("PAIR_", p.name)
    r_in = inner_cutoff(tables, row, kT, inner_barrier, inner_fraction)
    # the grid in LAMMPS units, as LAMMPS recomputes it from r_in and r_c
    r_in_l, rc_l = float(fmt(r_in * u.length)), float(fmt(rc * u.length))
    r_l = rsq_grid(r_in_l, rc_l, n_points)
    r_nm = np.minimum(r_l / u.length, np.nextafter(rc, 0.0))
    f_nm = engine_force(tables, row, r_nm)
    e_nm = engine_energy(tables, row, r_nm)
    e_nm[-1] = 0.0
    # LAMMPS interpolates f/r linearly in r². In the first interval [r_in, r_1] of a
    # soft core, f/r ~ 1/r varies by r_1/r_in (~100×) and its chord would overshoot the
    # force by up to ~0.4 (r_1/r_in) f(0): the first force is written as
    # f(r_1) r_in/r_1 instead, so that f = f(r_1) r/r_1 on [r_in, r_1] (a bounded linear
    # core, no spike). Every other point is the engine's value.
    f_nm[0] = f_nm[1] * r_nm[0] / r_nm[1]
    f_l, e_exact_l = f_nm * u.force, e_nm * u.energy
    # the numbers LAMMPS reads back (17 digits: exact), on the grid it recomputes
    f_l = np.array([float(fmt(x)) for x in f_l])
    flagged = lammps_inconsistent_forces(r_l, e_exact_l, f_l)
    e_l = e_exact_l
    if flagged.size:
        margin = 1e-9 * (float(np.max(np.abs(f_l))) or 1.0)
        e_l = check_consistent_energy(r_l, f_l, e_exact_l, margin)
    # LAMMPS's interpolant against the engine at the midpoints (in r²) of intervals 2…
    rsq = (r_l / u.length) ** 2
    rsq_mid = 0.5 * (rsq[:-1] + rsq[1:])
    f_over_r = f_nm / (r_l / u.length)
    f_lmp_mid = 0.5 * (f_over_r[:-1] + f_over_r[1:]) * np.sqrt(rsq_mid)
    f_eng_mid = engine_force(tables, row, np.sqrt(rsq_mid))
    err = np.abs(f_lmp_mid - f_eng_mid)
    scale = float(np.max(np.abs(f_nm))) or 1.0
    interp_max = float(np.max(err)) / scale
    # weighted by the ideal pair density ∝ r² (the virial's and the force's weight)
    w = rsq_mid * np.diff(r_l / u.length)
    norm = float(w @ np.abs(f_eng_mid))
    interp_err = float(w @ err) / norm if norm > 0.0 else 0.0
    lines = [keyword, f"N {n_points} RSQ {fmt(r_in_l)} {fmt(rc_l)}", ""]
    lines += [f"{i + 1} {fmt(r_l[i])} {fmt(e_l[i])} {fmt(f_l[i])}" for i in range(n_points)]
    lines.append("")
    return PairTableSection(
        keyword,
        r_in_l,
        interp_err,
        interp_max,
        tuple(lines),
        energy_adjusted_points=int(flagged.size),
        energy_max_adjustment=float(np.max(np.abs(e_l - e_exact_l))),
    )


def write_pair_tables(path: Path, sections: list[PairTableSection], units: LammpsUnits) -> None:
    """``pair.table``: a header and the given sections."""
    lines = [
        f"# mzdpd {__version__} pair tables, {units.name} units: r, U(r) = int_r^rc f, f(r)",
        "# the built-in engine's force table (linear in r) sampled on a grid uniform in r^2",
        "",
    ]
    for section in sections:
        lines += section.lines
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_bond_tables(
    path: Path, model: CGModel, units: LammpsUnits, table_points: int
) -> Path | None:
    """``bond.table``: the engine's energy and force of every tabulated bond type on its own
    grid of ``table_points`` from 0 to the table's end; None (nothing written) if none is."""
    if not any(b.kind == "table" for b in model.bond_types):
        return None
    u = units
    bt = model.tabulate_bonds(table_points)
    lines = [f"# mzdpd {__version__} bond tables, {u.name} units: r, U(r), f(r)", ""]
    for i, b in enumerate(model.bond_types):
        if b.kind != "table":
            continue
        r_max, trow = bt.params[i]
        r = np.linspace(0.0, r_max, table_points) * u.length
        e = bt.energy[int(trow), :table_points] * u.energy
        f = bt.force[int(trow), :table_points] * u.force
        lines += [table_keyword("BOND_", b.name), f"N {table_points}", ""]
        lines += [f"{k + 1} {fmt(r[k])} {fmt(e[k])} {fmt(f[k])}" for k in range(table_points)]
        lines.append("")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
