"""Pair forces of a trajectory from another engine, without an OpenMM System (docs/design.md §4).

A LAMMPS (or any other) run has no serialised ``openmm.System``; its pair potential is given
instead as a table per atom-type pair, :class:`PairPotential`, in the trajectory's own units
(σ and ε for ``units = "lj"``, Å and kcal/mol for ``real``, ...), as one would copy it from the
``pair_coeff`` lines of the input script or the ``Pair Coeffs`` section of the data file.
:func:`nonbonded_from_pair_potential` turns it into the same
:class:`~mzdpd.mapping.nonbonded.NonbondedParameters` that
:func:`~mzdpd.mapping.nonbonded.nonbonded_from_openmm` makes of a System, so the same kernel
(:func:`mzdpd.kernels.mapping.bead_pair_forces`) computes F_IJ:

* ``style = "lj"``: U = 4ε_ij [(σ_ij/r)¹² − (σ_ij/r)⁶] for r < r_c (``pair_style lj/cut r_c``);
  ``style = "wca"``: the same cut at 2^(1/6) σ_ij and shifted (``lj/cut`` with that cutoff per
  pair, or ``pair_style wca``). The shift changes energies only, never forces.
* The kernel takes per-atom σ_i, ε_i and mixes them by Lorentz–Berthelot (σ_ij = (σ_i + σ_j)/2,
  ε_ij = √(ε_i ε_j)). A cross pair given explicitly must equal that mix; a cross pair not given
  is mixed by ``mixing`` (LAMMPS's default ``geometric`` mixes σ_ij = √(σ_i σ_j), which equals
  the arithmetic mean only if the σ are equal: otherwise the table is refused).
* Exclusions: the atom pairs within ``exclude`` bonds of each other in the topology's bonds
  (``"1-2"``: bonded pairs, as ``special_bonds lj 0 1 1``; ``"1-3"``; ``"1-4"``: LAMMPS's
  default ``special_bonds lj 0 0 0``; ``"none"``).
* Coefficients missing from the table are read from the ``Pair Coeffs`` (``i ε σ``) or
  ``PairIJ Coeffs`` (``i j ε σ``) section of a LAMMPS data file, where one is given.
* ``style = "table"``: a force table per type pair, :func:`read_pair_table` (a section of a
  LAMMPS ``pair_style table`` file, or a 3-column ``r U F`` file) on a grid uniform in r. The
  kernel interpolates F linearly in r and sets it to zero from the table's last r on; a pair
  met closer than the table's first r is an error naming the pair and r (the mapper's).
  LAMMPS's ``pair_style table linear N`` interpolates F/r linearly in r² between points
  splined from the file instead: the two agree to the interpolation error, O(Δr² F'').
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mzdpd.mapping.nonbonded import WCA_CUTOFF_FACTOR, NonbondedParameters, PairForceTables
from mzdpd.mapping.scheme import MappingError
from mzdpd.mapping.trajectory_units import TrajectoryUnits

__all__ = [
    "EXCLUDE_RULES",
    "PairPotential",
    "PairTable",
    "bonded_exclusions",
    "nonbonded_from_pair_potential",
    "read_lammps_pair_coeffs",
    "read_pair_table",
]

#: Bonded exclusion rules, and how many bonds apart excluded atoms may be.
EXCLUDE_RULES = {"none": 0, "1-2": 1, "1-3": 2, "1-4": 3}
_KEY = "trajectory.pair_potential"
_RTOL = 1e-9  # relative tolerance for "a cross pair equals the Lorentz-Berthelot mix"
#: How far (in grid spacings) a table's r may lie from the uniform grid: printed decimals only
_GRID_TOL = 1e-5


@dataclass(frozen=True)
class PairPotential:
    """The non-bonded pair potential of a trajectory, per atom-type pair, in its own units.

    Attributes
    ----------
    style
        ``"lj"`` (cut at ``cutoff``), ``"wca"`` (cut at 2^(1/6) σ_ij and shifted) or ``"table"``
        (``tables``).
    coefficients
        ``{(type_i, type_j): (epsilon, sigma)}`` in the trajectory's energy and length units;
        types as the topology names them (a LAMMPS data file: ``"1"``, ``"2"``, ...).
    cutoff
        r_c in the trajectory's length unit (``lj`` only; ``wca`` has its own).
    shift
        Whether the energy is shifted to zero at the cutoff (``pair_modify shift yes``).
    exclude
        One of :data:`EXCLUDE_RULES`: bonded pairs without a pair force.
    mixing
        Rule for cross pairs not in ``coefficients``: ``"geometric"`` (LAMMPS's default) or
        ``"arithmetic"`` (Lorentz–Berthelot).
    data_file
        A LAMMPS data file whose ``Pair Coeffs`` fill the types missing from ``coefficients``.
    tables
        ``{(type_i, type_j): (file, keyword)}`` of ``style = "table"``: a LAMMPS table file and
        its section keyword, or a 3-column file and ``None`` (:func:`read_pair_table`).
    """

    style: str
    coefficients: Mapping[tuple[str, str], tuple[float, float]] = field(default_factory=dict)
    cutoff: float | None = None
    shift: bool = False
    exclude: str = "1-2"
    mixing: str = "geometric"
    data_file: Path | None = None
    tables: Mapping[tuple[str, str], tuple[Path, str | None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.style not in ("lj", "wca", "table"):
            raise MappingError(f"{_KEY}.style = {self.style!r}: must be 'lj', 'wca' or 'table'")
        if (self.style == "table") != bool(self.tables):
            raise MappingError(
                f'{_KEY}: style = "table" needs pairs."I-J".table files, and only it takes them'
            )
        if self.exclude not in EXCLUDE_RULES:
            raise MappingError(
                f"{_KEY}.exclude = {self.exclude!r}: must be one of {', '.join(EXCLUDE_RULES)}"
            )
        if self.mixing not in ("geometric", "arithmetic"):
            raise MappingError(
                f"{_KEY}.mixing = {self.mixing!r}: must be 'geometric' or 'arithmetic'"
            )
        if self.style == "lj" and self.cutoff is None:
            raise MappingError(
                f'{_KEY}.cutoff is required with style = "lj": the r_c of pair_style lj/cut, '
                "in the trajectory's length unit"
            )
        if self.cutoff is not None and not (math.isfinite(self.cutoff) and self.cutoff > 0):
            raise MappingError(f"{_KEY}.cutoff = {self.cutoff!r}: must be > 0")


def read_lammps_pair_coeffs(path: str | os.PathLike[str]) -> dict[tuple[str, str], tuple]:
    """``{(type_i, type_j): (epsilon, sigma)}`` from a LAMMPS data file's ``Pair Coeffs``
    (``i ε σ ...``, giving (i, i)) and ``PairIJ Coeffs`` (``i j ε σ ...``) sections; empty if
    it has neither. Values are in the data file's units."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise MappingError(f"{p}: cannot read the LAMMPS data file ({exc.strerror})") from None
    out: dict[tuple[str, str], tuple[float, float]] = {}
    section = None
    for number, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        head = line.split()
        if not head[0].lstrip("+-").replace(".", "", 1).isdigit():  # a section header
            section = line
            continue
        if section not in ("Pair Coeffs", "PairIJ Coeffs"):
            continue
        n_types = 1 if section == "Pair Coeffs" else 2
        try:
            eps, sig = float(head[n_types]), float(head[n_types + 1])
        except (IndexError, ValueError):
            raise MappingError(
                f"{p}: line {number} of {section} is {raw.strip()!r}; expected "
                f"{'i' if n_types == 1 else 'i j'} epsilon sigma (pair_style lj/cut)"
            ) from None
        i = head[0]
        j = head[1] if n_types == 2 else i
        out[(i, j)] = (eps, sig)
    return out


@dataclass(frozen=True, eq=False)
class PairTable:
    """One pair force table as read from its file: ``r`` (M,), ``energy`` U (M,) and ``force``
    F = −dU/dr (M,) in the file's units, r uniform and increasing."""

    r: np.ndarray
    energy: np.ndarray
    force: np.ndarray


def read_pair_table(path: str | os.PathLike[str], keyword: str | None = None) -> PairTable:
    """Read a pair table: the section ``keyword`` of a LAMMPS ``pair_style table`` file
    (``KEYWORD``, ``N n [R rlo rhi]``, then ``n`` lines ``i r U F``; with ``R`` the r are
    LAMMPS's, rlo + (rhi − rlo) i/(n − 1)), or with ``keyword`` None a file of three columns
    ``r U F`` (``#`` comments). The grid must be uniform in r (``RSQ`` and ``BITMAP`` tables
    are not), increasing, with at least two points.

    Raises
    ------
    MappingError
        One line naming the file (and keyword) and what is wrong.
    """
    p = Path(path)
    where = f"{p} (keyword {keyword})" if keyword is not None else str(p)
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise MappingError(
            f"{p}: cannot read the pair table ({exc.strerror}); check {_KEY}.pairs.*.table"
        ) from None
    body = [(n, raw.split("#", 1)[0].split()) for n, raw in enumerate(lines, 1)]
    body = [(n, words) for n, words in body if words]
    r_given = None
    if keyword is None:
        rows = body
        if rows and len(rows[0][1]) == 1:
            raise MappingError(
                f"{where}: line {rows[0][0]} is the keyword {rows[0][1][0]!r} of a LAMMPS table "
                f"file; give it as {_KEY}.pairs.*.keyword"
            )
        columns = 3
    else:
        start = next((k for k, (_, w) in enumerate(body) if w == [keyword]), None)
        if start is None:
            keys = [w[0] for _, w in body if len(w) == 1]
            raise MappingError(
                f"{where}: no section {keyword!r} in the table file (sections: "
                f"{', '.join(keys) or 'none'}); check {_KEY}.pairs.*.keyword"
            )
        if start + 1 >= len(body) or body[start + 1][1][0] != "N":
            raise MappingError(f"{where}: the keyword line is not followed by 'N n ...'")
        number, params = body[start + 1]
        try:
            n = int(params[1])
            opts = params[2:]
            if "RSQ" in opts or "BITMAP" in opts:
                raise MappingError(
                    f"{where}: line {number}: RSQ and BITMAP tables are not uniform in r, which "
                    "the pair-force kernel needs; write the table with N n R rlo rhi"
                )
            if "R" in opts:
                k = opts.index("R")
                r_given = (float(opts[k + 1]), float(opts[k + 2]))
        except (IndexError, ValueError):
            raise MappingError(
                f"{where}: line {number} is {' '.join(params)!r}; expected 'N n [R rlo rhi]'"
            ) from None
        rows = body[start + 2 : start + 2 + n]
        if len(rows) < n:
            raise MappingError(f"{where}: has {len(rows)} table lines of the N = {n} declared")
        rows = [(num, w[1:]) for num, w in rows]
        columns = 3
    try:
        data = np.array([[float(x) for x in w[:columns]] for _, w in rows], dtype=np.float64)
    except ValueError:
        data = np.zeros((0, columns))
    if data.ndim != 2 or data.shape[0] < 2 or any(len(w) < columns for _, w in rows):
        raise MappingError(
            f"{where}: expected at least two lines of {'r U F' if keyword is None else 'i r U F'}"
            " numbers"
        )
    r, energy, force = data[:, 0], data[:, 1], data[:, 2]
    if r_given is not None:
        r = np.linspace(r_given[0], r_given[1], len(r))
    if not np.all(np.isfinite(data)) or not np.all(np.diff(r) > 0) or r[0] < 0:
        raise MappingError(f"{where}: r must increase from >= 0, and U and F be finite numbers")
    dr = (r[-1] - r[0]) / (len(r) - 1)
    off = np.abs(r - (r[0] + dr * np.arange(len(r)))).max()
    if off > _GRID_TOL * dr:
        raise MappingError(
            f"{where}: the r grid is not uniform (a point lies {off / dr:.3g} spacings off); "
            "the pair-force kernel interpolates on a uniform grid in r"
        )
    return PairTable(r=r, energy=energy, force=force)


def _force_tables(
    potential: PairPotential, types: np.ndarray, units: TrajectoryUnits
) -> PairForceTables:
    """The :class:`PairForceTables` (nm, kJ/(mol nm)) of a ``style = "table"`` potential."""
    present = sorted(set(types.tolist()), key=lambda t: (len(t), t))
    index = {t: k for k, t in enumerate(present)}
    given = {}
    for (a, b), (path, keyword) in potential.tables.items():
        given[(str(a), str(b))] = given[(str(b), str(a))] = (Path(path), keyword)
    read: dict[tuple[Path, str | None], int] = {}
    labels, tables = [], []
    table_of_types = np.full((len(present), len(present)), -1, dtype=np.int64)
    for ka, a in enumerate(present):
        for b in present[ka:]:
            if (a, b) not in given:
                raise MappingError(
                    f'{_KEY}.pairs has no "{a}-{b}" table for the atom types {a} and {b}; give '
                    f"a table for every pair of types (types: {', '.join(present)})"
                )
            source = given[(a, b)]
            if source not in read:
                read[source] = len(tables)
                tables.append(read_pair_table(*source))
                kw = f" {source[1]}" if source[1] is not None else ""
                labels.append(f'"{a}-{b}" ({source[0]}{kw})')
            table_of_types[index[a], index[b]] = table_of_types[index[b], index[a]] = read[source]
    width = max(len(t.r) for t in tables)
    force = np.empty((len(tables), width))
    for k, t in enumerate(tables):
        force[k, : len(t.r)] = t.force * units.force
        force[k, len(t.r) :] = force[k, len(t.r) - 1]  # padding, never interpolated into
    r0 = np.array([t.r[0] for t in tables]) * units.length
    r_end = np.array([t.r[-1] for t in tables]) * units.length
    dr = (r_end - r0) / np.array([len(t.r) - 1 for t in tables])
    return PairForceTables(
        atom_type=np.array([index[t] for t in types], dtype=np.int64),
        table_of_types=table_of_types,
        labels=tuple(labels),
        r0=r0,
        dr=dr,
        r_end=r_end,
        force=force,
    )


def bonded_exclusions(n_atoms: int, bonds: np.ndarray, rule: str) -> np.ndarray:
    """Atom pairs (i < j, sorted) at most ``EXCLUDE_RULES[rule]`` bonds apart, (K, 2) int64."""
    import scipy.sparse as sp

    depth = EXCLUDE_RULES[rule]
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    if depth == 0 or bonds.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    ones = np.ones(len(bonds), dtype=np.int8)
    a = sp.coo_matrix((ones, (bonds[:, 0], bonds[:, 1])), shape=(n_atoms, n_atoms)).tocsr()
    a = ((a + a.T) > 0).astype(np.int8)
    reach = a.copy()
    power = a
    for _ in range(depth - 1):
        power = ((power @ a) > 0).astype(np.int8)
        reach = ((reach + power) > 0).astype(np.int8)
    i, j = sp.triu(reach, k=1).nonzero()
    pairs = np.stack([i, j], axis=1).astype(np.int64)
    return np.unique(pairs, axis=0) if pairs.size else pairs.reshape(0, 2)


def nonbonded_from_pair_potential(
    potential: PairPotential,
    atom_types: np.ndarray,
    bonds: np.ndarray | None,
    units: TrajectoryUnits,
) -> NonbondedParameters:
    """The :class:`NonbondedParameters` (nm, kJ/mol) of ``potential`` for atoms of
    ``atom_types`` (N,), with exclusions from ``bonds`` (K, 2) and values converted by
    ``units``; see the module docstring.

    Raises
    ------
    MappingError
        One line naming the ``trajectory.pair_potential`` key: a type without coefficients or
        a cross pair the Lorentz–Berthelot kernel cannot reproduce.
    """
    types = np.asarray([str(t) for t in np.asarray(atom_types)])
    # a topology without bonds (an atomic fluid) has nothing to exclude
    bonds = np.zeros((0, 2), dtype=np.int64) if bonds is None else bonds
    if potential.style == "table":
        tables = _force_tables(potential, types, units)
        return NonbondedParameters(
            kind="table",
            sigma=np.zeros(len(types)),
            epsilon=np.ones(len(types)),
            cutoff=tables.cutoff,
            exclusions=bonded_exclusions(len(types), bonds, potential.exclude),
            shifted=False,
            tables=tables,
        )
    table: dict[tuple[str, str], tuple[float, float]] = {}
    if potential.data_file is not None:
        table.update(read_lammps_pair_coeffs(potential.data_file))
    for (a, b), value in potential.coefficients.items():
        table[(str(a), str(b))] = (float(value[0]), float(value[1]))
    sym = {**{(b, a): v for (a, b), v in table.items()}, **table}
    present = sorted(set(types.tolist()), key=lambda t: (len(t), t))
    eps_t: dict[str, float] = {}
    sig_t: dict[str, float] = {}
    for t in present:
        if (t, t) not in sym:
            where = f" or the Pair Coeffs of {potential.data_file}" if potential.data_file else ""
            raise MappingError(
                f'{_KEY}.pairs has no "{t}-{t}" (epsilon, sigma) for atom type {t}{where}; give '
                f"the coefficients of every atom type (types: {', '.join(present)})"
            )
        e, s = sym[(t, t)]
        if not (math.isfinite(e) and e >= 0 and math.isfinite(s) and s > 0):
            raise MappingError(
                f'{_KEY}.pairs."{t}-{t}": epsilon {e:g} and sigma {s:g} must be >= 0 and > 0'
            )
        eps_t[t], sig_t[t] = e, s
    for ka, a in enumerate(present):
        for b in present[ka + 1 :]:
            e_lb = math.sqrt(eps_t[a] * eps_t[b])
            s_lb = 0.5 * (sig_t[a] + sig_t[b])
            if (a, b) in sym:
                e, s = sym[(a, b)]
                how = "given"
            elif potential.mixing == "arithmetic" or eps_t[a] * eps_t[b] == 0:
                continue
            else:
                e, s = e_lb, math.sqrt(sig_t[a] * sig_t[b])
                how = "mixed geometrically (mixing)"
            if not (
                math.isclose(e, e_lb, rel_tol=_RTOL, abs_tol=0.0)
                and (e == 0 or math.isclose(s, s_lb, rel_tol=_RTOL))
            ):
                raise MappingError(
                    f'{_KEY}.pairs."{a}-{b}": epsilon {e:g}, sigma {s:g} ({how}) is not the '
                    f"Lorentz-Berthelot mix of the types (epsilon {e_lb:g}, sigma {s_lb:g}) that "
                    "the pair-force kernel computes; this pair potential cannot be mapped"
                )
    sigma = np.array([sig_t[t] for t in types], dtype=np.float64) * units.length
    epsilon = np.array([eps_t[t] for t in types], dtype=np.float64) * units.energy
    if potential.style == "wca":
        active = sigma[epsilon > 0]
        cutoff = WCA_CUTOFF_FACTOR * float(active.max() if active.size else sigma.max())
        shifted = True
    else:
        cutoff = float(potential.cutoff) * units.length
        shifted = potential.shift
    excl = bonded_exclusions(len(types), bonds, potential.exclude)
    return NonbondedParameters(
        kind=potential.style,
        sigma=sigma,
        epsilon=epsilon,
        cutoff=cutoff,
        exclusions=excl,
        shifted=shifted,
    )
