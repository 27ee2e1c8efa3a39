"""Non-bonded (Lennard-Jones / WCA) parameters of an atomistic system, for pair-force mapping.

:class:`NonbondedParameters` carries what the pair-force kernel needs: per-atom σ and ε
(Lorentz–Berthelot mixing), a cutoff, the excluded atom pairs and whether the energy is shifted.
The same class, with the same fields, is defined by :mod:`mzdpd.md.systems`; the mapper accepts
either (it reads only the fields).

:func:`nonbonded_from_openmm` reads it from an ``openmm.System``'s ``NonbondedForce`` and
:func:`load_system_xml` reads a System serialised with ``openmm.XmlSerializer``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.mapping.scheme import MappingError

__all__ = ["NonbondedParameters", "PairForceTables", "load_system_xml", "nonbonded_from_openmm"]

#: WCA cutoff 2^(1/6) σ.
WCA_CUTOFF_FACTOR = 2.0 ** (1.0 / 6.0)
#: Relative tolerance for recognising a WCA cutoff of 2^(1/6) σ in an OpenMM System.
WCA_RTOL = 1e-4


@dataclass(frozen=True, eq=False)
class PairForceTables:
    """Tabulated pair forces F(r) per atom-type pair, on uniform r grids (nm, kJ/(mol nm)).

    Attributes
    ----------
    atom_type
        (N,) int64 type index of each atom.
    table_of_types
        (T, T) int64 symmetric: the table of a type pair, −1 for a pair without interaction.
    labels
        (K,) what each table is, for error messages (the type pair and its file).
    r0, dr
        (K,) first grid point and spacing in nm: r_m = r0 + m dr.
    r_end
        (K,) last grid point in nm; F = 0 from there on.
    force
        (K, M) F(r_m) = −dU/dr in kJ/(mol nm) (positive repulsive), each row padded to the
        longest table with its last value.
    """

    atom_type: np.ndarray
    table_of_types: np.ndarray
    labels: tuple[str, ...]
    r0: np.ndarray
    dr: np.ndarray
    r_end: np.ndarray
    force: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.labels)
        for name, dtype in (("atom_type", np.int64), ("table_of_types", np.int64)):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=dtype))
        for name in ("r0", "dr", "r_end", "force"):
            value = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            object.__setattr__(self, name, value)
        if self.r0.shape != (k,) or self.dr.shape != (k,) or self.r_end.shape != (k,):
            raise ValueError(f"r0, dr and r_end must be ({k},) arrays, one per label")
        if self.force.ndim != 2 or self.force.shape[0] != k or self.force.shape[1] < 2:
            raise ValueError(f"force must be a ({k}, M >= 2) array, got {self.force.shape}")
        t = self.table_of_types
        if t.ndim != 2 or t.shape[0] != t.shape[1] or not np.array_equal(t, t.T):
            raise ValueError("table_of_types must be a symmetric (T, T) array")
        if t.size and (t.min() < -1 or t.max() >= k):
            raise ValueError(f"table_of_types names tables outside -1..{k - 1}")
        if self.atom_type.size and (self.atom_type.min() < 0 or self.atom_type.max() >= len(t)):
            raise ValueError(f"atom_type names types outside 0..{len(t) - 1}")
        if not (np.all(self.dr > 0) and np.all(self.r0 >= 0) and np.all(self.r_end > self.r0)):
            raise ValueError("every table needs r0 >= 0, dr > 0 and r_end > r0")
        for name in ("atom_type", "table_of_types", "r0", "dr", "r_end", "force"):
            getattr(self, name).setflags(write=False)

    @property
    def cutoff(self) -> float:
        """The largest last grid point (nm): no table has a force beyond it."""
        return float(self.r_end.max()) if self.r_end.size else 0.0


@dataclass(frozen=True, eq=False)
class NonbondedParameters:
    """Lennard-Jones, WCA or tabulated pair parameters of N atoms.

    Attributes
    ----------
    kind
        ``"lj"``: U = 4ε[(σ/r)¹² − (σ/r)⁶] for r < ``cutoff``; ``"wca"``: the same, cut at
        min(``cutoff``, 2^(1/6) σ_ij) for each pair; ``"table"``: F(r) from ``tables`` (σ and
        ε are then unused; ``cutoff`` is the tables' largest r).
    sigma, epsilon
        (N,) per-atom σ (nm) and ε (kJ/mol); pairs mix as σ_ij = (σ_i + σ_j)/2,
        ε_ij = √(ε_i ε_j). An atom with ε = 0 does not interact.
    cutoff
        Global cutoff in nm.
    exclusions
        (K, 2) int64 atom pairs that do not interact (e.g. bonded neighbours); from
        :func:`nonbonded_from_openmm` as i < j, sorted.
    shifted
        Whether the pair energy is shifted to zero at the cutoff; forces do not depend on it.
    tables
        The force tables of ``kind = "table"`` (None otherwise).
    """

    kind: str
    sigma: np.ndarray
    epsilon: np.ndarray
    cutoff: float
    exclusions: np.ndarray
    shifted: bool
    tables: PairForceTables | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("wca", "lj", "table"):
            raise ValueError(f"kind must be 'wca', 'lj' or 'table', got {self.kind!r}")
        if (self.kind == "table") != (self.tables is not None):
            raise ValueError('tables are given with kind = "table", and only then')
        if self.tables is not None and self.tables.atom_type.shape != np.shape(self.sigma):
            raise ValueError("tables.atom_type must have one type per atom (sigma's shape)")
        sigma = np.asarray(self.sigma, dtype=np.float64)
        epsilon = np.asarray(self.epsilon, dtype=np.float64)
        if sigma.ndim != 1 or epsilon.shape != sigma.shape:
            raise ValueError(
                f"sigma and epsilon must be (N,) arrays of one length, got {sigma.shape} "
                f"and {epsilon.shape}"
            )
        if not (np.all(np.isfinite(sigma)) and np.all(sigma >= 0)):
            raise ValueError("sigma must be finite and >= 0 (nm)")
        if not (np.all(np.isfinite(epsilon)) and np.all(epsilon >= 0)):
            raise ValueError("epsilon must be finite and >= 0 (kJ/mol)")
        cutoff = float(self.cutoff)
        if not (np.isfinite(cutoff) and cutoff > 0):
            raise ValueError(f"cutoff must be a positive length in nm, got {self.cutoff}")
        excl = np.asarray(self.exclusions)
        if excl.size == 0:
            excl = np.zeros((0, 2), dtype=np.int64)
        if excl.ndim != 2 or excl.shape[1] != 2 or excl.dtype.kind not in "iu":
            raise ValueError(f"exclusions must be a (K, 2) int array, got shape {excl.shape}")
        excl = excl.astype(np.int64)
        if excl.size and (excl.min() < 0 or excl.max() >= sigma.shape[0]):
            raise ValueError(f"exclusions name atoms outside 0..{sigma.shape[0] - 1}")
        for name, value in (("sigma", sigma), ("epsilon", epsilon), ("exclusions", excl)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "cutoff", cutoff)
        object.__setattr__(self, "shifted", bool(self.shifted))

    @property
    def n_atoms(self) -> int:
        return int(self.sigma.shape[0])

    def mixed(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lorentz–Berthelot pair parameters (σ_ij in nm, ε_ij in kJ/mol) of atom pairs i, j."""
        return (
            0.5 * (self.sigma[i] + self.sigma[j]),
            np.sqrt(self.epsilon[i] * self.epsilon[j]),
        )

    def pair_energy_at_cutoff(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """U_ij(r_c) = 4 ε_ij [(σ_ij/r_c)^12 − (σ_ij/r_c)^6] in kJ/mol (−ε_ij for WCA)."""
        s, e = self.mixed(i, j)
        x6 = (s / self.cutoff) ** 6
        return 4.0 * e * (x6 * x6 - x6)


def _value(quantity: Any, unit: Any) -> float:
    return (
        float(quantity.value_in_unit(unit))
        if hasattr(quantity, "value_in_unit")
        else float(quantity)
    )


def nonbonded_from_openmm(system: Any, *, source: str = "System") -> NonbondedParameters:
    """The Lennard-Jones parameters of an ``openmm.System`` with one uncharged NonbondedForce.

    * σ, ε per particle; the cutoff is ``getCutoffDistance()``. The method must be periodic
      (CutoffPeriodic; Ewald or PME are accepted since every charge is zero) and the switching
      function off (it would change the forces). The dispersion correction changes only the
      energy and pressure, not the pair forces, and is ignored.
    * Exceptions with ε = 0 (and no charge product) become exclusions; an exception with
      ε ≠ 0 (a scaled 1-4 pair) is refused.
    * Nonzero charges, a CustomNonbondedForce (its forces would be missing from the pair
      forces) and parameter offsets are refused.
    * ``kind``, ``shifted``: if every interacting particle (ε > 0) has the same σ and the cutoff
      is 2^(1/6) σ within a relative 1e-4, the system is WCA (``kind="wca"``, ``shifted=True``:
      the WCA potential is LJ cut and shifted at its minimum; OpenMM omits the +ε shift, which
      only changes the energy). Otherwise ``kind="lj"``, ``shifted=False``: OpenMM truncates LJ
      at the cutoff without shifting it.

    ``source`` names the System (e.g. its XML file) in error messages.

    Raises
    ------
    MappingError
        One line naming ``source`` and what the mapper cannot reproduce.
    """
    import openmm
    from openmm import unit

    if not isinstance(system, openmm.System):
        raise MappingError(f"{source}: expected an openmm.System, got {type(system).__name__}")
    forces = [system.getForce(k) for k in range(system.getNumForces())]
    custom = [type(f).__name__ for f in forces if isinstance(f, openmm.CustomNonbondedForce)]
    if custom:
        raise MappingError(
            f"{source}: has a CustomNonbondedForce, whose pair forces the mapper cannot "
            "compute; express the non-bonded interactions with one NonbondedForce"
        )
    nbs = [f for f in forces if isinstance(f, openmm.NonbondedForce)]
    if len(nbs) != 1:
        raise MappingError(
            f"{source}: has {len(nbs)} NonbondedForce objects; the pair-force mapper needs "
            "exactly one (Lennard-Jones, no charges)"
        )
    nbf = nbs[0]
    method = nbf.getNonbondedMethod()
    periodic = (
        openmm.NonbondedForce.CutoffPeriodic,
        openmm.NonbondedForce.Ewald,
        openmm.NonbondedForce.PME,
    )
    if method not in periodic:
        names = {
            openmm.NonbondedForce.NoCutoff: "NoCutoff",
            openmm.NonbondedForce.CutoffNonPeriodic: "CutoffNonPeriodic",
            openmm.NonbondedForce.LJPME: "LJPME",
        }
        raise MappingError(
            f"{source}: NonbondedForce method {names.get(method, method)} is not supported; "
            "the mapper needs a periodic box with a plain LJ cutoff (CutoffPeriodic)"
        )
    if nbf.getUseSwitchingFunction():
        raise MappingError(
            f"{source}: NonbondedForce uses a switching function, which the pair-force kernel "
            "does not implement; turn it off (setUseSwitchingFunction(False))"
        )
    if nbf.getNumParticleParameterOffsets() or nbf.getNumExceptionParameterOffsets():
        raise MappingError(
            f"{source}: NonbondedForce has parameter offsets (global-parameter dependent "
            "parameters), which the mapper cannot follow; remove them"
        )
    n = nbf.getNumParticles()
    if n != system.getNumParticles():
        raise MappingError(
            f"{source}: NonbondedForce has {n} particles but the System {system.getNumParticles()}"
        )
    sigma = np.empty(n)
    epsilon = np.empty(n)
    for i in range(n):
        q, s, e = nbf.getParticleParameters(i)
        charge = _value(q, unit.elementary_charge)
        if charge != 0.0:
            raise MappingError(
                f"{source}: particle {i} has charge {charge:g} e; the pair-force mapper covers "
                "Lennard-Jones only, so every charge must be zero"
            )
        sigma[i] = _value(s, unit.nanometer)
        epsilon[i] = _value(e, unit.kilojoule_per_mole)
    n_exc = nbf.getNumExceptions()
    excl = np.empty((n_exc, 2), dtype=np.int64)
    for k in range(n_exc):
        i, j, qq, _s, e = nbf.getExceptionParameters(k)
        if _value(qq, unit.elementary_charge**2) != 0.0:
            raise MappingError(
                f"{source}: exception {k} (particles {i}, {j}) has a nonzero charge product; "
                "the pair-force mapper covers Lennard-Jones only"
            )
        if _value(e, unit.kilojoule_per_mole) != 0.0:
            raise MappingError(
                f"{source}: exception {k} (particles {i}, {j}) has epsilon "
                f"{_value(e, unit.kilojoule_per_mole):g} kJ/mol; only exclusions (epsilon 0) "
                "are supported, not scaled pairs"
            )
        excl[k] = (min(i, j), max(i, j))
    excl = np.unique(excl, axis=0) if n_exc else excl  # i < j, sorted, as mzdpd.md.systems
    cutoff = _value(nbf.getCutoffDistance(), unit.nanometer)
    active = sigma[epsilon > 0]
    wca = bool(
        active.size
        and np.all(active == active[0])
        and abs(cutoff - WCA_CUTOFF_FACTOR * active[0]) <= WCA_RTOL * cutoff
    )
    return NonbondedParameters(
        kind="wca" if wca else "lj",
        sigma=sigma,
        epsilon=epsilon,
        cutoff=cutoff,
        exclusions=excl,
        shifted=wca,
    )


def load_system_xml(path: str | os.PathLike[str]) -> Any:
    """An ``openmm.System`` deserialised from an XML file (``openmm.XmlSerializer``).

    Raises
    ------
    MappingError
        If the file is missing, unreadable or not a serialised System (the message names it).
    """
    import openmm

    p = Path(path)
    if not p.is_file():
        raise MappingError(f"{p}: no such System XML file; check the path")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MappingError(f"{p}: cannot read the System XML ({exc})") from exc
    try:
        system = openmm.XmlSerializer.deserialize(text)
    except Exception as exc:
        msg = " ".join(str(exc).split())
        raise MappingError(
            f"{p}: not a serialised openmm.System ({msg}); write it with "
            "openmm.XmlSerializer.serialize(system)"
        ) from exc
    if not isinstance(system, openmm.System):
        raise MappingError(f"{p}: holds a serialised {type(system).__name__}, not an openmm.System")
    return system
