"""Pairwise memory of a CG model: the memory kernel as a sum of decaying modes (issue 15).

Per unordered pair of bead types, the Mori–Zwanzig memory kernel of the pair friction is

    K_X(r, t) = Σ_k a_Xk(r) e^{−t/τ_k}      (X = ∥, ⊥; amu ps⁻² = kJ mol⁻¹ nm⁻²),

with decay times τ_k (ps) shared by every pair and both directions, and amplitudes
a_Xk(r) ≥ 0 given on radii r (nm), linear in between, zero at and beyond the pair cutoff. Its
Markovian limit is γ_X(r) = Σ_k a_Xk(r) τ_k (amu ps⁻¹). The engine integrates it with
auxiliary variables per pair and mode (:mod:`mzdpd.dpd.memory`). A :class:`MemoryModes` is an
optional part of a :class:`~mzdpd.model.cgmodel.CGModel`; pairs it does not list have no memory.

Saved in the model file as the group ``/cgmodel/memory`` (``relaxation_times`` in ps, one
subgroup per pair with ``r`` in nm and ``amplitude_parallel``/``amplitude_perpendicular`` in
amu ps-2); a file without it is a model without memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from mzdpd.errors import ModelError


@dataclass(frozen=True, eq=False)
class PairMemoryModes:
    """a∥k(r) and a⊥k(r) (amu ps⁻², shape (K, n)) of the pair ``type_a``–``type_b`` on the
    increasing radii ``r`` (n,) nm; ``amplitude_perpendicular`` ``None`` for no transverse
    memory."""

    type_a: str
    type_b: str
    r: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_perpendicular: np.ndarray | None = None

    def __post_init__(self) -> None:
        r = np.asarray(self.r, dtype=np.float64)
        par = np.atleast_2d(np.asarray(self.amplitude_parallel, dtype=np.float64))
        if r.ndim != 1 or r.size < 2 or r[0] < 0.0 or np.any(np.diff(r) <= 0.0):
            raise ModelError(
                f"memory of pair {self.name}: r must be 1-D, >= 2 points, start at >= 0 nm and "
                "increase strictly"
            )
        amplitudes = {"amplitude_parallel": par}
        if self.amplitude_perpendicular is not None:
            amplitudes["amplitude_perpendicular"] = np.atleast_2d(
                np.asarray(self.amplitude_perpendicular, dtype=np.float64)
            )
        for name, a in amplitudes.items():
            if a.ndim != 2 or a.shape[1] != r.size or a.shape[0] != par.shape[0]:
                raise ModelError(
                    f"memory of pair {self.name}: {name} has shape {a.shape}, need "
                    f"(n_modes = {par.shape[0]}, len(r) = {r.size})"
                )
            if not (np.all(np.isfinite(a)) and np.all(a >= 0.0)):
                raise ModelError(
                    f"memory of pair {self.name}: every {name} a_k(r) must be finite and >= 0 "
                    "amu/ps² (a negative mode would heat the system)"
                )
        object.__setattr__(self, "r", r)
        object.__setattr__(self, "amplitude_parallel", par)
        if self.amplitude_perpendicular is not None:
            perp = amplitudes["amplitude_perpendicular"]
            object.__setattr__(self, "amplitude_perpendicular", perp)

    @property
    def name(self) -> str:
        return f"{self.type_a}-{self.type_b}"

    @property
    def key(self) -> frozenset[str]:
        return frozenset((self.type_a, self.type_b))

    @property
    def n_modes(self) -> int:
        return int(self.amplitude_parallel.shape[0])

    def amplitude(self, r: np.ndarray, cutoff: float, component: str = "parallel") -> np.ndarray:
        """a_Xk(r) (K, len(r)) amu ps⁻², linear between the given radii (the first value held
        below r[0], the last beyond r[-1]), zero at and beyond ``cutoff``."""
        table = self.amplitude_parallel if component == "parallel" else self.amplitude_perpendicular
        r = np.asarray(r, dtype=np.float64)
        if table is None:
            return np.zeros((self.n_modes, r.size))
        inside = r < cutoff
        return np.array([np.where(inside, np.interp(r, self.r, a), 0.0) for a in table])


@dataclass(frozen=True, eq=False)
class MemoryModes:
    """The memory of a model: decay times ``relaxation_times`` τ_k (K,) ps, shared, and the
    amplitude profiles of the pairs that have memory."""

    relaxation_times: np.ndarray
    pairs: tuple[PairMemoryModes, ...]

    def __post_init__(self) -> None:
        tau = np.atleast_1d(np.asarray(self.relaxation_times, dtype=np.float64))
        if tau.ndim != 1 or not np.all(np.isfinite(tau)) or np.any(tau <= 0.0):
            raise ModelError(
                f"memory relaxation_times {tau}: need a 1-D list of finite decay times > 0 ps"
            )
        object.__setattr__(self, "relaxation_times", tau)
        object.__setattr__(self, "pairs", tuple(self.pairs))
        seen: set[frozenset[str]] = set()
        for p in self.pairs:
            if p.n_modes != tau.size:
                raise ModelError(
                    f"memory of pair {p.name}: {p.n_modes} amplitude profiles for {tau.size} "
                    "relaxation times: give one per mode"
                )
            if p.key in seen:
                raise ModelError(f"memory of pair {p.name} is given twice")
            seen.add(p.key)

    @property
    def n_modes(self) -> int:
        return int(self.relaxation_times.size)

    @property
    def has_perpendicular(self) -> bool:
        return any(p.amplitude_perpendicular is not None for p in self.pairs)

    def for_pair(self, a: str, b: str) -> PairMemoryModes | None:
        key = frozenset((a, b))
        for p in self.pairs:
            if p.key == key:
                return p
        return None

    def markovian_friction(self, pair: PairMemoryModes, r: np.ndarray, cutoff: float) -> np.ndarray:
        """γ∥(r) = Σ_k a∥k(r) τ_k (amu/ps), the friction of the memoryless limit."""
        return self.relaxation_times @ pair.amplitude(r, cutoff)


@dataclass(frozen=True, eq=False)
class MemoryTables:
    """The memory amplitudes on the grid of :class:`~mzdpd.model.cgmodel.ModelTables`:
    ``amplitude_parallel`` and ``amplitude_perpendicular`` (None: no pair has it) of shape
    (n_pairs, K, n + 1) in amu ps⁻², rows as the model tables' ``pair_table_index``."""

    relaxation_times: np.ndarray
    amplitude_parallel: np.ndarray
    amplitude_perpendicular: np.ndarray | None


def tabulate_memory(
    memory: MemoryModes, pairs: tuple[Any, ...], cutoffs: np.ndarray, n_points: int
) -> MemoryTables:
    """The amplitudes of ``memory`` per row of the model's pair interactions ``pairs`` (each
    with ``type_a``, ``type_b``), on r_n = n Δr, Δr = r_c/(n_points − 1), one padding column (a
    copy of the value just below r_c, as the model tables)."""
    k = memory.n_modes
    par = np.zeros((len(pairs), k, n_points + 1))
    perp = np.zeros_like(par) if memory.has_perpendicular else None
    for row, p in enumerate(pairs):
        modes = memory.for_pair(p.type_a, p.type_b)
        if modes is None:
            continue
        rc = float(cutoffs[row])
        r = np.linspace(0.0, rc, n_points)
        r[-1] = np.nextafter(rc, 0.0)
        for table, component in ((par, "parallel"), (perp, "perpendicular")):
            if table is not None:
                a = modes.amplitude(r, rc, component)
                table[row, :, :n_points] = a
                table[row, :, n_points] = a[:, -1]
    return MemoryTables(memory.relaxation_times.copy(), par, perp)


def write_memory(root: h5py.Group, memory: MemoryModes | None) -> None:
    """The group ``memory`` of a model file (nothing for a model without memory)."""
    if memory is None:
        return
    g = root.create_group("memory")
    g.create_dataset("relaxation_times", data=memory.relaxation_times).attrs["unit"] = "ps"
    pairs = g.create_group("pairs")
    for p in memory.pairs:
        pg = pairs.create_group(p.name)
        pg.attrs["type_a"] = p.type_a
        pg.attrs["type_b"] = p.type_b
        pg.create_dataset("r", data=p.r).attrs["unit"] = "nm"
        d = pg.create_dataset("amplitude_parallel", data=p.amplitude_parallel)
        d.attrs["unit"] = "amu ps-2"
        if p.amplitude_perpendicular is not None:
            d = pg.create_dataset("amplitude_perpendicular", data=p.amplitude_perpendicular)
            d.attrs["unit"] = "amu ps-2"


def read_memory(root: h5py.Group) -> MemoryModes | None:
    """The memory of a model file, or None (files written before memory existed have none).
    Raises KeyError/ValueError on a malformed group (the loader turns them into its one-line
    file error)."""
    if "memory" not in root:
        return None
    g = root["memory"]
    units = {"relaxation_times": "ps", "r": "nm", "amplitude_parallel": "amu ps-2"}
    units["amplitude_perpendicular"] = "amu ps-2"

    def read(group: h5py.Group, name: str) -> np.ndarray:
        d = group[name]
        unit = d.attrs.get("unit")
        if unit is not None and unit != units[name]:
            raise ValueError(f"memory {name} has unit {unit!r}, expected {units[name]!r}")
        return d[()]

    pairs = []
    for name in g["pairs"]:
        pg = g["pairs"][name]
        pairs.append(
            PairMemoryModes(
                type_a=str(pg.attrs["type_a"]),
                type_b=str(pg.attrs["type_b"]),
                r=read(pg, "r"),
                amplitude_parallel=read(pg, "amplitude_parallel"),
                amplitude_perpendicular=(
                    read(pg, "amplitude_perpendicular") if "amplitude_perpendicular" in pg else None
                ),
            )
        )
    return MemoryModes(read(g, "relaxation_times"), tuple(pairs))


def check_memory_types(memory: MemoryModes, bead_types: tuple[str, ...]) -> None:
    """Every pair with memory names bead types of the model."""
    for p in memory.pairs:
        for t in (p.type_a, p.type_b):
            if t not in bead_types:
                raise ModelError(
                    f"memory of pair {p.name}: bead type {t!r} is not defined (types: {bead_types})"
                )


__all__ = [
    "MemoryModes",
    "MemoryTables",
    "PairMemoryModes",
    "check_memory_types",
    "read_memory",
    "tabulate_memory",
    "write_memory",
]
