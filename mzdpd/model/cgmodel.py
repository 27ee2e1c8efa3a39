"""The coarse-grained model: the DPD engine's one input (docs/design.md §6).

A :class:`CGModel` names the bead types and their masses, and for each unordered pair of types
the conservative force f(r), the radial friction γ∥(r) and the transverse friction γ⊥(r), all
vanishing beyond the pair cutoff r_c; optionally bond types for multi-bead molecules. Forces and
frictions are given either analytically (Groot–Warren forms) or as tables; the engine tabulates
everything on one uniform grid per pair (:meth:`CGModel.tabulate`).

Units: r and r_c in nm, f in kJ mol⁻¹ nm⁻¹, U in kJ/mol, γ in amu ps⁻¹, masses in amu.

A model is saved and loaded as one HDF5 file (:meth:`CGModel.save`, :meth:`CGModel.load`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd import __version__
from mzdpd.errors import ModelError
from mzdpd.io.atomic import atomic_output
from mzdpd.io.errors import MzdpdIOError, hdf5_problem
from mzdpd.model.memory_modes import (
    MemoryModes,
    MemoryTables,
    check_memory_types,
    read_memory,
    tabulate_memory,
    write_memory,
)

FORMAT_NAME = "mzdpd-cgmodel"
#: The newest model-file version this reader reads; a newer file is refused, not half read.
#: Version 2 adds the group ``memory`` (pairwise memory modes): a model with memory is written
#: as version 2 so that a reader that does not know memory refuses it rather than running the
#: model without its memory; a model without memory is written as version 1, as before, and
#: every reader reads it.
FORMAT_VERSION = 2
#: The version of a file without memory.
FORMAT_VERSION_WITHOUT_MEMORY = 1


class ModelFileError(MzdpdIOError):
    """A CG model file cannot be read: missing, not HDF5, or not an mzdpd model."""


# --------------------------------------------------------------------------------------------
# Pair terms


@dataclass(frozen=True)
class GrootWarrenForce:
    """Soft repulsion of Groot & Warren (1997): f(r) = a (1 − r/r_c), U = ½ a r_c (1 − r/r_c)².

    ``a`` in kJ mol⁻¹ nm⁻¹. Its force is linear in r, so the engine's linear table is exact.
    """

    a: float

    def __post_init__(self) -> None:
        if not math.isfinite(self.a):
            raise ModelError(f"Groot-Warren a = {self.a}: must be finite (kJ/mol/nm)")

    def force(self, r: np.ndarray, cutoff: float) -> np.ndarray:
        return np.where(r < cutoff, self.a * (1.0 - r / cutoff), 0.0)


@dataclass(frozen=True, eq=False)
class TabulatedForce:
    """A conservative pair force f(r) (kJ mol⁻¹ nm⁻¹) given on increasing radii r (nm).

    Linear interpolation between points; below r[0] the first value is held (give the table from
    r = 0, or a steep enough first point); f is taken as zero at and beyond the pair cutoff. The
    energy is U(r) = ∫_r^{r_c} f(s) ds, so U(r_c) = 0.
    """

    r: np.ndarray
    force_values: np.ndarray

    def __post_init__(self) -> None:
        _check_table("conservative force", self.r, self.force_values, allow_negative=True)

    def force(self, r: np.ndarray, cutoff: float) -> np.ndarray:
        return np.where(r < cutoff, np.interp(r, self.r, self.force_values), 0.0)


@dataclass(frozen=True)
class WeightFriction:
    """Friction with the DPD weight form γ(r) = γ₀ (1 − r/r_c)^s (amu ps⁻¹).

    ``exponent`` s = 2 is the Groot–Warren choice w_D = w_R² with w_R = 1 − r/r_c.
    """

    gamma: float
    exponent: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gamma) and self.gamma >= 0.0):
            raise ModelError(f"friction gamma = {self.gamma}: must be finite and >= 0 (amu/ps)")
        if not (math.isfinite(self.exponent) and self.exponent >= 0.0):
            raise ModelError(f"friction exponent = {self.exponent}: must be finite and >= 0")

    def friction(self, r: np.ndarray, cutoff: float) -> np.ndarray:
        w = np.clip(1.0 - r / cutoff, 0.0, None)
        return self.gamma * w**self.exponent


@dataclass(frozen=True, eq=False)
class TabulatedFriction:
    """A friction γ(r) ≥ 0 (amu ps⁻¹) on increasing radii r (nm), linear in between, zero at
    and beyond the pair cutoff."""

    r: np.ndarray
    gamma_values: np.ndarray

    def __post_init__(self) -> None:
        _check_table("friction", self.r, self.gamma_values, allow_negative=False)

    def friction(self, r: np.ndarray, cutoff: float) -> np.ndarray:
        return np.where(r < cutoff, np.interp(r, self.r, self.gamma_values), 0.0)


ConservativeTerm = GrootWarrenForce | TabulatedForce
FrictionTerm = WeightFriction | TabulatedFriction


def _check_table(what: str, r: Any, values: Any, *, allow_negative: bool) -> None:
    r = np.asarray(r, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if r.ndim != 1 or r.shape != values.shape or r.size < 2:
        raise ModelError(
            f"{what} table: r and values must be 1-D of the same length >= 2, "
            f"got shapes {r.shape} and {values.shape}"
        )
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(values))):
        raise ModelError(f"{what} table holds NaN or inf: every value must be finite")
    if r[0] < 0.0 or np.any(np.diff(r) <= 0.0):
        raise ModelError(f"{what} table: r must start at >= 0 and increase strictly")
    if not allow_negative and np.any(values < 0.0):
        raise ModelError(
            f"{what} table: values must be >= 0 (a negative friction would heat the system); "
            f"smallest is {values.min():.4g} at r = {r[np.argmin(values)]:.4g} nm"
        )


@dataclass(frozen=True)
class PairInteraction:
    """The DPD interaction of one unordered pair of bead types, zero beyond ``cutoff`` (nm).

    ``None`` for a term means the pair does not have it (the engine compiles that term out when no
    pair has it).
    """

    type_a: str
    type_b: str
    cutoff: float
    conservative: ConservativeTerm | None = None
    friction_parallel: FrictionTerm | None = None
    friction_perpendicular: FrictionTerm | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cutoff) and self.cutoff > 0.0):
            raise ModelError(f"pair {self.name}: cutoff = {self.cutoff} nm must be > 0")

    @property
    def name(self) -> str:
        return f"{self.type_a}-{self.type_b}"

    @property
    def key(self) -> frozenset[str]:
        return frozenset((self.type_a, self.type_b))


# --------------------------------------------------------------------------------------------
# Bonds

BOND_KINDS = ("harmonic", "fene", "table")


@dataclass(frozen=True, eq=False)
class BondType:
    """A bond type. ``harmonic``: U = ½ k (r − r0)² (k in kJ mol⁻¹ nm⁻², r0 in nm);
    ``fene``: U = −½ k R0² ln(1 − (r/R0)²) with ``r0`` = R0; ``table``: f(r) on ``r`` from 0 to
    the largest r, beyond which the bond counts as broken."""

    name: str
    kind: str
    k: float = 0.0
    r0: float = 0.0
    r: np.ndarray | None = None
    force_values: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in BOND_KINDS:
            raise ModelError(
                f"bond type {self.name}: kind {self.kind!r} is not one of {BOND_KINDS}"
            )
        if self.kind == "table":
            if self.r is None or self.force_values is None:
                raise ModelError(f"bond type {self.name}: a table bond needs r and force_values")
            _check_table(f"bond {self.name} force", self.r, self.force_values, allow_negative=True)
        else:
            if not (math.isfinite(self.k) and self.k >= 0.0):
                raise ModelError(f"bond type {self.name}: k = {self.k} must be finite and >= 0")
            if not (math.isfinite(self.r0) and self.r0 >= 0.0):
                raise ModelError(f"bond type {self.name}: r0 = {self.r0} must be finite and >= 0")
            if self.kind == "fene" and self.r0 <= 0.0:
                raise ModelError(f"bond type {self.name}: FENE needs a maximum extension r0 > 0")


# --------------------------------------------------------------------------------------------
# Tables handed to the kernels


@dataclass(frozen=True, eq=False)
class ModelTables:
    """Every pair term on a uniform grid r_k = k Δr, k = 0 … n − 1, Δr = r_c/(n − 1), per pair
    row; one padding column (a copy of the value at r_c) keeps the kernels' lookup in bounds when
    r rounds up to r_c. ``None`` for a friction no pair has."""

    pair_table_index: np.ndarray  # (n_types, n_types) int64
    cutoff: np.ndarray  # (n_pairs,) nm
    cutoff2: np.ndarray  # (n_pairs,) nm²
    inv_dr: np.ndarray  # (n_pairs,) nm⁻¹
    force: np.ndarray  # (n_pairs, n + 1) kJ mol⁻¹ nm⁻¹
    energy: np.ndarray  # (n_pairs, n + 1) kJ/mol, U(r_c) = 0
    friction_parallel: np.ndarray | None  # (n_pairs, n + 1) amu/ps
    friction_perpendicular: np.ndarray | None
    n_points: int

    @property
    def max_cutoff(self) -> float:
        return float(self.cutoff.max())


@dataclass(frozen=True, eq=False)
class BondTables:
    """Bond types as the bond kernel takes them (see :mod:`mzdpd.kernels.bonds`)."""

    kind: np.ndarray  # (n_bond_types,) int64
    params: np.ndarray  # (n_bond_types, 2)
    force: np.ndarray  # (n_table_rows, n + 1)
    energy: np.ndarray


# --------------------------------------------------------------------------------------------
# The model


@dataclass(frozen=True, eq=False)
class CGModel:
    """Bead types with masses (amu), pair interactions and bond types.

    Every unordered pair of bead types must have exactly one :class:`PairInteraction` (give one
    with no terms for pairs that do not interact).
    """

    bead_types: tuple[str, ...]
    masses: tuple[float, ...]
    pairs: tuple[PairInteraction, ...]
    bond_types: tuple[BondType, ...] = ()
    provenance: dict[str, Any] = field(default_factory=dict)
    memory: MemoryModes | None = None  # pairwise memory modes (memory_modes.py), optional
    #: Π₀ = −dU₀/dV (kJ mol⁻¹ nm⁻³) of a volume term U₀(V) of the Hamiltonian (Das & Andersen
    #: 2010) at the model's state point: no force, a constant the engine adds to its pressures
    #: (``[estimate.pressure] route = "volume"``; mzdpd.estimators.ibi.pressure_matching).
    #: Its provenance (route, fitted value) is under ``provenance["pressure_correction"]``.
    volume_pressure: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "bead_types", tuple(self.bead_types))
        object.__setattr__(self, "masses", tuple(float(m) for m in self.masses))
        object.__setattr__(self, "pairs", tuple(self.pairs))
        object.__setattr__(self, "bond_types", tuple(self.bond_types))
        if not self.bead_types:
            raise ModelError("a CG model needs at least one bead type")
        if len(set(self.bead_types)) != len(self.bead_types):
            raise ModelError(f"bead type names repeat: {self.bead_types}")
        if len(self.masses) != len(self.bead_types):
            raise ModelError(
                f"{len(self.masses)} masses for {len(self.bead_types)} bead types: give one each"
            )
        for name, m in zip(self.bead_types, self.masses, strict=True):
            if not (math.isfinite(m) and m > 0.0):
                raise ModelError(f"bead type {name}: mass = {m} amu must be > 0")
        seen: dict[frozenset[str], str] = {}
        for p in self.pairs:
            for t in (p.type_a, p.type_b):
                if t not in self.bead_types:
                    raise ModelError(
                        f"pair {p.name}: bead type {t!r} is not defined (types: {self.bead_types})"
                    )
            if p.key in seen:
                raise ModelError(f"pair {p.name} is given twice (also as {seen[p.key]})")
            seen[p.key] = p.name
        for a_index, a in enumerate(self.bead_types):
            for b in self.bead_types[a_index:]:
                if frozenset((a, b)) not in seen:
                    raise ModelError(f"pair {a}-{b} has no interaction: give one (it may be empty)")
        names = [b.name for b in self.bond_types]
        if len(set(names)) != len(names):
            raise ModelError(f"bond type names repeat: {names}")
        if self.memory is not None:
            check_memory_types(self.memory, self.bead_types)
        object.__setattr__(self, "volume_pressure", float(self.volume_pressure))
        if not math.isfinite(self.volume_pressure):
            raise ModelError(
                f"volume_pressure = {self.volume_pressure}: must be finite (kJ/mol/nm^3)"
            )

    # ---- queries ---------------------------------------------------------------------------
    def type_index(self, name: str) -> int:
        try:
            return self.bead_types.index(name)
        except ValueError:
            raise ModelError(f"bead type {name!r} is not in the model {self.bead_types}") from None

    def pair(self, a: str, b: str) -> PairInteraction:
        key = frozenset((a, b))
        for p in self.pairs:
            if p.key == key:
                return p
        raise ModelError(f"no pair {a}-{b} in the model")

    @property
    def max_cutoff(self) -> float:
        return max(p.cutoff for p in self.pairs)

    @property
    def has_friction_parallel(self) -> bool:
        return any(_is_nonzero_friction(p.friction_parallel) for p in self.pairs)

    @property
    def has_friction_perpendicular(self) -> bool:
        return any(_is_nonzero_friction(p.friction_perpendicular) for p in self.pairs)

    @property
    def has_friction(self) -> bool:
        return self.has_friction_parallel or self.has_friction_perpendicular

    # ---- tabulation ------------------------------------------------------------------------
    def tabulate(self, n_points: int = 2001) -> ModelTables:
        """All pair terms on uniform grids of ``n_points`` from 0 to each pair's cutoff."""
        if n_points < 3:
            raise ModelError(f"table_points = {n_points}: need at least 3")
        n_types = len(self.bead_types)
        n_pairs = len(self.pairs)
        index = np.empty((n_types, n_types), dtype=np.int64)
        cutoff = np.empty(n_pairs)
        force = np.zeros((n_pairs, n_points + 1))
        energy = np.zeros((n_pairs, n_points + 1))
        par = np.zeros((n_pairs, n_points + 1)) if self.has_friction_parallel else None
        perp = np.zeros((n_pairs, n_points + 1)) if self.has_friction_perpendicular else None
        # the kernels nest the transverse term in the radial one: give it a (zero) radial table
        if perp is not None and par is None:
            par = np.zeros((n_pairs, n_points + 1))
        for row, p in enumerate(self.pairs):
            a, b = self.type_index(p.type_a), self.type_index(p.type_b)
            index[a, b] = index[b, a] = row
            rc = p.cutoff
            cutoff[row] = rc
            r = np.linspace(0.0, rc, n_points)
            r_in = r.copy()
            r_in[-1] = np.nextafter(rc, 0.0)  # the value as r → r_c from below
            if p.conservative is not None:
                f = p.conservative.force(r_in, rc)
                force[row, :n_points] = f
                force[row, n_points] = f[-1]
                dr = rc / (n_points - 1)
                # U_k = U_{k+1} + Δr (f_k + f_{k+1})/2: the exact integral of the linear force
                seg = 0.5 * dr * (f[:-1] + f[1:])
                u = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
                energy[row, :n_points] = u
            for table, term in ((par, p.friction_parallel), (perp, p.friction_perpendicular)):
                if table is not None and term is not None:
                    g = term.friction(r_in, rc)
                    table[row, :n_points] = g
                    table[row, n_points] = g[-1]
        return ModelTables(
            pair_table_index=index,
            cutoff=cutoff,
            cutoff2=cutoff**2,
            inv_dr=(n_points - 1) / cutoff,
            force=force,
            energy=energy,
            friction_parallel=par,
            friction_perpendicular=perp,
            n_points=n_points,
        )

    def tabulate_memory(self, n_points: int = 2001) -> MemoryTables | None:
        """The memory amplitudes a_Xk(r) on the grid of :meth:`tabulate` (same rows, same
        ``n_points``), or None for a model without memory."""
        if self.memory is None:
            return None
        cutoffs = np.array([p.cutoff for p in self.pairs])
        return tabulate_memory(self.memory, self.pairs, cutoffs, n_points)

    def tabulate_bonds(self, n_points: int = 2001) -> BondTables:
        """Bond types in the form of :func:`mzdpd.kernels.bonds.bond_forces`."""
        from mzdpd.kernels.bonds import FENE, HARMONIC, TABLE

        codes = {"harmonic": HARMONIC, "fene": FENE, "table": TABLE}
        n = len(self.bond_types)
        kind = np.array([codes[b.kind] for b in self.bond_types], dtype=np.int64)
        params = np.zeros((n, 2))
        rows_f, rows_u = [], []
        for i, b in enumerate(self.bond_types):
            if b.kind == "table":
                assert b.r is not None and b.force_values is not None
                r_max = float(b.r[-1])
                r = np.linspace(0.0, r_max, n_points)
                f = np.interp(r, b.r, b.force_values)
                dr = r_max / (n_points - 1)
                seg = 0.5 * dr * (f[:-1] + f[1:])
                u = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
                params[i] = (r_max, len(rows_f))
                rows_f.append(np.append(f, f[-1]))
                rows_u.append(np.append(u, 0.0))
            else:
                params[i] = (b.k, b.r0)
        shape = (max(1, len(rows_f)), n_points + 1)
        force = np.array(rows_f) if rows_f else np.zeros(shape)
        energy = np.array(rows_u) if rows_u else np.zeros(shape)
        return BondTables(kind=kind, params=params, force=force, energy=energy)

    # ---- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model to one HDF5 file (atomically: a temporary name, then a rename)."""
        path = Path(path)
        with atomic_output(path) as tmp, h5py.File(tmp, "w") as f:
            root = f.create_group("cgmodel")
            root.attrs["format"] = FORMAT_NAME
            root.attrs["format_version"] = (
                FORMAT_VERSION if self.memory is not None else FORMAT_VERSION_WITHOUT_MEMORY
            )
            root.attrs["mzdpd_version"] = __version__
            root.attrs["provenance"] = json.dumps(self.provenance, sort_keys=True, default=str)
            root.attrs["volume_pressure"] = self.volume_pressure
            root.attrs["volume_pressure_unit"] = "kJ mol-1 nm-3"
            root.create_dataset("bead_types", data=np.array(self.bead_types, dtype="S"))
            m = root.create_dataset("masses", data=np.array(self.masses))
            m.attrs["unit"] = "amu"
            pairs = root.create_group("pairs")
            for p in self.pairs:
                g = pairs.create_group(p.name)
                g.attrs["type_a"] = p.type_a
                g.attrs["type_b"] = p.type_b
                g.attrs["cutoff"] = p.cutoff
                g.attrs["cutoff_unit"] = "nm"
                _write_term(g, "conservative", p.conservative)
                _write_term(g, "friction_parallel", p.friction_parallel)
                _write_term(g, "friction_perpendicular", p.friction_perpendicular)
            bonds = root.create_group("bond_types")
            for i, b in enumerate(self.bond_types):
                g = bonds.create_group(f"{i:03d}")
                g.attrs["name"] = b.name
                g.attrs["kind"] = b.kind
                g.attrs["k"] = b.k
                g.attrs["r0"] = b.r0
                if b.kind == "table":
                    g.create_dataset("r", data=b.r).attrs["unit"] = "nm"
                    g.create_dataset("force", data=b.force_values).attrs["unit"] = "kJ mol-1 nm-1"
            write_memory(root, self.memory)
        return path

    @classmethod
    def load(cls, path: str | Path) -> CGModel:
        """Read a model written by :meth:`save`."""
        path = Path(path)
        if path.is_dir():
            raise ModelFileError(
                f"{path}: is a directory, not a CG model file; give the path of the model's "
                ".h5 file (model.file)"
            )
        if not path.is_file():
            raise ModelFileError(f"{path}: CG model file not found; check the path (model.file)")
        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise ModelFileError(
                f"{path}: {hdf5_problem(path, exc)}, so not a CG model file; write it with "
                "CGModel.save (or rerun the model stage)"
            ) from None
        with f:
            try:
                root = f.get("cgmodel")
                fmt = root.attrs.get("format") if isinstance(root, h5py.Group) else None
            except (OSError, RuntimeError, KeyError, ValueError) as exc:  # damaged metadata
                raise ModelFileError(
                    f"{path}: corrupt HDF5 metadata ({' '.join(str(exc).split())[:200]}); "
                    "rewrite it with CGModel.save (or rerun the model stage)"
                ) from None
            if fmt != FORMAT_NAME:
                raise ModelFileError(
                    f"{path}: not an mzdpd CG model (an HDF5 file without the /cgmodel group); "
                    "write it with CGModel.save (or rerun the model stage)"
                )
            given = root.attrs.get("format_version", FORMAT_VERSION_WITHOUT_MEMORY)
            try:
                version = int(given)
            except (TypeError, ValueError):
                version = -1
            if not 1 <= version <= FORMAT_VERSION:
                shown = version if version != -1 else repr(given)
                raise ModelFileError(
                    f"{path}: CG model file format version {shown}; this mzdpd "
                    f"({__version__}) reads versions 1 to {FORMAT_VERSION}: read it "
                    "with the mzdpd that wrote it (a newer one), or rerun the model stage"
                )
            try:
                bead_types = tuple(s.decode() for s in root["bead_types"][()])
                masses = tuple(float(m) for m in root["masses"][()])
                pairs = []
                for name in root["pairs"]:
                    g = root["pairs"][name]
                    pairs.append(
                        PairInteraction(
                            type_a=str(g.attrs["type_a"]),
                            type_b=str(g.attrs["type_b"]),
                            cutoff=float(g.attrs["cutoff"]),
                            conservative=_read_term(g, "conservative"),
                            friction_parallel=_read_term(g, "friction_parallel"),
                            friction_perpendicular=_read_term(g, "friction_perpendicular"),
                        )
                    )
                bond_types = []
                for key in sorted(root["bond_types"]):
                    g = root["bond_types"][key]
                    bond_types.append(
                        BondType(
                            name=str(g.attrs["name"]),
                            kind=str(g.attrs["kind"]),
                            k=float(g.attrs["k"]),
                            r0=float(g.attrs["r0"]),
                            r=g["r"][()] if "r" in g else None,
                            force_values=g["force"][()] if "force" in g else None,
                        )
                    )
                provenance = json.loads(root.attrs.get("provenance", "{}"))
                memory = read_memory(root)
                volume_pressure = float(root.attrs.get("volume_pressure", 0.0))
            except (
                ModelError,
                KeyError,
                OSError,
                RuntimeError,
                ValueError,
                TypeError,
                AttributeError,
                IndexError,
            ) as exc:
                raise ModelFileError(
                    f"{path}: incomplete or malformed CG model ({' '.join(str(exc).split())[:200]}"
                    "); rewrite it with CGModel.save (or rerun the model stage)"
                ) from None
        try:
            return cls(
                bead_types,
                masses,
                tuple(pairs),
                tuple(bond_types),
                provenance,
                memory,
                volume_pressure,
            )
        except ModelError as exc:
            raise ModelFileError(f"{path}: holds an invalid CG model: {exc}; rewrite it") from None


def _is_nonzero_friction(term: FrictionTerm | None) -> bool:
    if term is None:
        return False
    if isinstance(term, WeightFriction):
        return term.gamma > 0.0
    return bool(np.any(term.gamma_values > 0.0))


def _write_term(group: h5py.Group, name: str, term: Any) -> None:
    if term is None:
        return
    g = group.create_group(name)
    if isinstance(term, GrootWarrenForce):
        g.attrs["kind"] = "groot_warren"
        g.attrs["a"] = term.a
    elif isinstance(term, TabulatedForce):
        g.attrs["kind"] = "table"
        g.create_dataset("r", data=term.r).attrs["unit"] = "nm"
        g.create_dataset("force", data=term.force_values).attrs["unit"] = "kJ mol-1 nm-1"
    elif isinstance(term, WeightFriction):
        g.attrs["kind"] = "weight"
        g.attrs["gamma"] = term.gamma
        g.attrs["exponent"] = term.exponent
    elif isinstance(term, TabulatedFriction):
        g.attrs["kind"] = "table"
        g.create_dataset("r", data=term.r).attrs["unit"] = "nm"
        g.create_dataset("gamma", data=term.gamma_values).attrs["unit"] = "amu ps-1"
    else:  # pragma: no cover - the dataclass types above are the only terms
        raise TypeError(f"unknown pair term {term!r}")


def _read_term(group: h5py.Group, name: str) -> Any:
    if name not in group:
        return None
    g = group[name]
    kind = g.attrs["kind"]
    if name == "conservative":
        if kind == "groot_warren":
            return GrootWarrenForce(float(g.attrs["a"]))
        return TabulatedForce(g["r"][()], g["force"][()])
    if kind == "weight":
        return WeightFriction(float(g.attrs["gamma"]), float(g.attrs["exponent"]))
    return TabulatedFriction(g["r"][()], g["gamma"][()])
