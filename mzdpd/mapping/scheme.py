"""Mapping schemes: which atoms make up each coarse-grained bead (docs/design.md §4).

A :class:`MappingScheme` assigns every atom to exactly one bead and every bead a type and a
molecule. Build one with :meth:`MappingScheme.per_molecule` (one bead per molecule, the
default), :meth:`MappingScheme.from_groups` (explicit atom groups), :meth:`MappingScheme.star_arms`
(a star polymer as its core plus one bead per arm) or :meth:`MappingScheme.named`; save and load
it as JSON (so ``mzdpd map --scheme FILE`` can take one).

JSON layout (``save``/``load``)::

    {
      "format": "mzdpd-mapping-scheme", "version": 1,
      "n_atoms": 60,                       # optional check
      "bead_type_names": ["A", "B"],
      "beads": [[0, 1, 2], [3, 4, 5], ...],  # atom indices of each bead
      "bead_types": ["A", "A", ...],         # optional: names (or indices into bead_type_names)
      "molecule_of_bead": [0, 1, ...],       # optional: default one molecule per bead
      "masses": [12.0, ...]                  # optional: per-atom masses (amu), else from input
    }
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.errors import MappingError, MzdpdWarning
from mzdpd.io.atomic import atomic_write_json

__all__ = [
    "SCHEME_NAMES",
    "MappingError",
    "MappingScheme",
    "MappingWarning",
    "arms_from_bonds",
    "molecules_from_bonds",
]

#: Named schemes accepted by :meth:`MappingScheme.named`.
SCHEME_NAMES = ("molecule", "star_arms")
_FORMAT = "mzdpd-mapping-scheme"
_SHOW = 5  # how many offending atoms an error message lists


class MappingWarning(MzdpdWarning):
    """Mapping went ahead but something downstream will not be possible (e.g. no forces)."""


def _default_names(n: int) -> tuple[str, ...]:
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    return tuple(letters[k] if k < 26 else f"T{k}" for k in range(n))


def _first(values: np.ndarray) -> str:
    shown = ", ".join(str(int(v)) for v in values[:_SHOW])
    return shown + (", ..." if values.size > _SHOW else "")


def _masses(masses: Any, n: int | None = None) -> np.ndarray:
    m = np.asarray(masses, dtype=np.float64)
    if m.ndim != 1 or (n is not None and m.shape[0] != n):
        want = "(N,)" if n is None else f"({n},)"
        raise MappingError(f"masses must have shape {want}, got {m.shape}")
    bad = np.flatnonzero(~np.isfinite(m) | (m <= 0))
    if bad.size:
        raise MappingError(
            f"{bad.size} atoms have a mass that is not positive (atoms {_first(bad)}, mass "
            f"{m[bad[0]]:g}); give real masses (amu), e.g. from the System XML"
        )
    return m


def _types_from(
    bead_types: Sequence[Any] | np.ndarray | None,
    type_names: Sequence[str] | str | None,
    n_beads: int,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Type indices (B,) and names from names or indices per bead."""
    if isinstance(type_names, str):
        type_names = (type_names,)
    if bead_types is None:
        names = tuple(type_names) if type_names is not None else ("A",)
        return np.zeros(n_beads, dtype=np.int64), names
    types = list(bead_types)
    if len(types) != n_beads:
        raise MappingError(f"bead_types has {len(types)} entries for {n_beads} beads")
    if all(isinstance(t, str) for t in types):
        if type_names is None:
            names = tuple(dict.fromkeys(types))
        else:
            names = tuple(type_names)
            unknown = sorted(set(types) - set(names))
            if unknown:
                raise MappingError(f"bead types {unknown} are not in type_names {list(names)}")
        index = {name: k for k, name in enumerate(names)}
        return np.array([index[t] for t in types], dtype=np.int64), names
    idx = np.asarray(types)
    if idx.dtype.kind not in "iu":
        raise MappingError("bead_types must be all type names (str) or all type indices (int)")
    idx = idx.astype(np.int64)
    n_types = int(idx.max()) + 1 if idx.size else 1
    names = tuple(type_names) if type_names is not None else _default_names(n_types)
    if idx.size and (idx.min() < 0 or idx.max() >= len(names)):
        raise MappingError(f"bead type indices must lie in 0..{len(names) - 1}")
    return idx, names


@dataclass(frozen=True, eq=False)
class MappingScheme:
    """Atoms to beads.

    Attributes
    ----------
    bead_of_atom
        (N,) int64: the bead of each atom.
    n_beads
        Number of beads B.
    bead_type
        (B,) int64 index into ``bead_type_names``.
    bead_type_names
        Names of the bead types.
    atom_masses
        (N,) amu.
    bead_masses
        (B,) amu, M_I = Σ_{i∈I} m_i.
    molecule_of_bead
        (B,) int64: the molecule each bead belongs to (0 … M − 1).
    """

    bead_of_atom: np.ndarray
    n_beads: int
    bead_type: np.ndarray
    bead_type_names: tuple[str, ...]
    atom_masses: np.ndarray
    bead_masses: np.ndarray
    molecule_of_bead: np.ndarray

    def __post_init__(self) -> None:
        bead = np.asarray(self.bead_of_atom)
        if bead.ndim != 1 or bead.size == 0 or bead.dtype.kind not in "iu":
            raise MappingError(f"bead_of_atom must be a non-empty (N,) int array, got {bead.shape}")
        bead = bead.astype(np.int64)
        n_beads = int(self.n_beads)
        if bead.min() < 0 or bead.max() >= n_beads:
            raise MappingError(f"bead_of_atom must lie in 0..{n_beads - 1}")
        counts = np.bincount(bead, minlength=n_beads)
        empty = np.flatnonzero(counts == 0)
        if empty.size:
            raise MappingError(f"{empty.size} beads have no atoms (beads {_first(empty)})")
        masses = _masses(self.atom_masses, bead.size)
        bead_masses = np.bincount(bead, weights=masses, minlength=n_beads)
        given = np.asarray(self.bead_masses, dtype=np.float64)
        if given.shape != (n_beads,) or not np.allclose(given, bead_masses, rtol=1e-12):
            raise MappingError("bead_masses must equal the summed atom masses of each bead")
        names = tuple(str(s) for s in self.bead_type_names)
        if not names or len(set(names)) != len(names):
            raise MappingError(f"bead_type_names must be distinct and non-empty, got {names}")
        types = np.asarray(self.bead_type)
        if types.shape != (n_beads,) or types.dtype.kind not in "iu":
            raise MappingError(f"bead_type must be a ({n_beads},) int array")
        types = types.astype(np.int64)
        if types.min() < 0 or types.max() >= len(names):
            raise MappingError(f"bead_type must lie in 0..{len(names) - 1} (bead_type_names)")
        mol = np.asarray(self.molecule_of_bead)
        if mol.shape != (n_beads,) or mol.dtype.kind not in "iu" or mol.min() < 0:
            raise MappingError(f"molecule_of_bead must be a ({n_beads},) array of ints >= 0")
        mol = mol.astype(np.int64)
        for name, value in (
            ("bead_of_atom", bead),
            ("atom_masses", masses),
            ("bead_masses", bead_masses),
            ("bead_type", types),
            ("molecule_of_bead", mol),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "n_beads", n_beads)
        object.__setattr__(self, "bead_type_names", names)

    # ---------------------------------------------------------------- derived
    @property
    def n_atoms(self) -> int:
        return int(self.bead_of_atom.shape[0])

    @property
    def n_types(self) -> int:
        return len(self.bead_type_names)

    @property
    def n_molecules(self) -> int:
        return int(np.unique(self.molecule_of_bead).size)

    @cached_property
    def bead_start(self) -> np.ndarray:
        """(B + 1,) CSR offsets into :attr:`bead_atoms`."""
        start = np.zeros(self.n_beads + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.bead_of_atom, minlength=self.n_beads), out=start[1:])
        start.setflags(write=False)
        return start

    @cached_property
    def bead_atoms(self) -> np.ndarray:
        """(N,) atoms grouped by bead, increasing index within each bead."""
        atoms = np.argsort(self.bead_of_atom, kind="stable").astype(np.int64)
        atoms.setflags(write=False)
        return atoms

    @cached_property
    def mass_weights(self) -> np.ndarray:
        """(N,) m_i / M_I."""
        w = self.atom_masses / self.bead_masses[self.bead_of_atom]
        w.setflags(write=False)
        return w

    def groups(self) -> list[list[int]]:
        """The atom indices of each bead."""
        s, a = self.bead_start, self.bead_atoms
        return [a[s[b] : s[b + 1]].tolist() for b in range(self.n_beads)]

    # ---------------------------------------------------------------- builders
    @classmethod
    def per_molecule(
        cls,
        molecule_of_atom: Sequence[int] | np.ndarray,
        masses: Sequence[float] | np.ndarray,
        type_names: Sequence[str] | str | None = None,
    ) -> MappingScheme:
        """One bead per molecule; beads ordered by molecule label.

        ``type_names``: None (one type ``"A"``), one name for all, or one name per molecule
        (its kind, e.g. the residue name); types are numbered in order of first appearance.
        """
        mol = np.asarray(molecule_of_atom)
        if mol.ndim != 1 or mol.size == 0 or mol.dtype.kind not in "iu":
            raise MappingError(
                f"molecule_of_atom must be a non-empty (N,) int array, got shape {mol.shape}"
            )
        m = _masses(masses, mol.size)
        _, bead = np.unique(mol, return_inverse=True)
        n_beads = int(bead.max()) + 1
        if type_names is None or isinstance(type_names, str):
            types, names = _types_from(None, type_names, n_beads)
        else:
            per_mol = [str(t) for t in type_names]
            if len(per_mol) != n_beads:
                raise MappingError(
                    f"type_names has {len(per_mol)} entries for {n_beads} molecules; give one "
                    "name per molecule or a single name"
                )
            types, names = _types_from(per_mol, None, n_beads)
        return cls(
            bead_of_atom=bead.astype(np.int64),
            n_beads=n_beads,
            bead_type=types,
            bead_type_names=names,
            atom_masses=m,
            bead_masses=np.bincount(bead, weights=m, minlength=n_beads),
            molecule_of_bead=np.arange(n_beads, dtype=np.int64),
        )

    @classmethod
    def from_groups(
        cls,
        groups: Sequence[Sequence[int]],
        masses: Sequence[float] | np.ndarray,
        bead_types: Sequence[int] | Sequence[str] | np.ndarray | None = None,
        type_names: Sequence[str] | None = None,
        molecule_of_atom: Sequence[int] | np.ndarray | None = None,
    ) -> MappingScheme:
        """Beads from explicit atom groups; every atom must be in exactly one group.

        ``bead_types``: a type name or index per bead (default all ``"A"``). ``molecule_of_atom``
        (N,): each bead must lie within one molecule; default: each bead its own molecule.

        Raises
        ------
        MappingError
            Naming the atoms in no bead and those in more than one (first few, and counts).
        """
        m = _masses(masses)
        n = m.size
        if len(groups) == 0:
            raise MappingError("a mapping scheme needs at least one bead (groups is empty)")
        sizes = np.array([len(g) for g in groups], dtype=np.int64)
        empty = np.flatnonzero(sizes == 0)
        if empty.size:
            raise MappingError(f"{empty.size} beads have no atoms (beads {_first(empty)})")
        flat = np.concatenate([np.asarray(g, dtype=np.int64).ravel() for g in groups])
        bead_of_entry = np.repeat(np.arange(len(groups), dtype=np.int64), sizes)
        outside = np.flatnonzero((flat < 0) | (flat >= n))
        if outside.size:
            raise MappingError(
                f"{outside.size} atom indices are outside 0..{n - 1} (atoms "
                f"{_first(flat[outside])} in beads {_first(bead_of_entry[outside])}); the "
                f"system has {n} atoms"
            )
        count = np.bincount(flat, minlength=n)
        missing = np.flatnonzero(count == 0)
        doubled = np.flatnonzero(count > 1)
        if missing.size or doubled.size:
            parts = []
            if missing.size:
                parts.append(f"{missing.size} atoms are in no bead (atoms {_first(missing)})")
            if doubled.size:
                where = []
                for a in doubled[:_SHOW]:
                    beads = np.unique(bead_of_entry[flat == a])
                    where.append(f"{int(a)} in beads {', '.join(str(int(b)) for b in beads)}")
                more = ", ..." if doubled.size > _SHOW else ""
                parts.append(
                    f"{doubled.size} atoms are in more than one bead or twice in one "
                    f"({'; '.join(where)}{more})"
                )
            raise MappingError(
                f"mapping scheme does not cover the {n} atoms once each: {'; '.join(parts)}"
            )
        bead = np.empty(n, dtype=np.int64)
        bead[flat] = bead_of_entry
        n_beads = len(groups)
        types, names = _types_from(bead_types, type_names, n_beads)
        if molecule_of_atom is None:
            mol_of_bead = np.arange(n_beads, dtype=np.int64)
        else:
            mol = np.asarray(molecule_of_atom)
            if mol.shape != (n,) or mol.dtype.kind not in "iu":
                raise MappingError(f"molecule_of_atom must be an int array of shape ({n},)")
            _, mol = np.unique(mol, return_inverse=True)
            first = mol[np.asarray(cls._first_atoms(bead, n_beads))]
            split = np.flatnonzero(mol != first[bead])
            if split.size:
                b = int(bead[split[0]])
                raise MappingError(
                    f"bead {b} spans more than one molecule (atom {int(split[0])} is in "
                    f"molecule {int(mol[split[0]])}, the bead's first atom in {int(first[b])}); "
                    "a bead must lie within one molecule"
                )
            mol_of_bead = first.astype(np.int64)
        return cls(
            bead_of_atom=bead,
            n_beads=n_beads,
            bead_type=types,
            bead_type_names=names,
            atom_masses=m,
            bead_masses=np.bincount(bead, weights=m, minlength=n_beads),
            molecule_of_bead=mol_of_bead,
        )

    @staticmethod
    def _first_atoms(bead: np.ndarray, n_beads: int) -> np.ndarray:
        first = np.full(n_beads, bead.size, dtype=np.int64)
        np.minimum.at(first, bead, np.arange(bead.size, dtype=np.int64))
        return first

    @classmethod
    def star_arms(
        cls,
        molecule_of_atom: Sequence[int] | np.ndarray,
        arm_of_atom: Sequence[int] | np.ndarray,
        masses: Sequence[float] | np.ndarray,
        type_names: tuple[str, str] = ("core", "arm"),
    ) -> MappingScheme:
        """Star polymers as a core bead plus one bead per arm.

        ``arm_of_atom`` (N,): −1 for core atoms, otherwise the arm's label within its molecule
        (see :func:`arms_from_bonds`). Beads are ordered by molecule, the core first, then the
        arms by label; types ``type_names[0]`` (core) and ``type_names[1]`` (arm).
        """
        mol = np.asarray(molecule_of_atom)
        arm = np.asarray(arm_of_atom)
        if mol.ndim != 1 or mol.dtype.kind not in "iu" or arm.shape != mol.shape:
            raise MappingError(
                "molecule_of_atom and arm_of_atom must be int arrays of one shape (N,), got "
                f"{mol.shape} and {arm.shape}"
            )
        if arm.dtype.kind not in "iu" or (arm.size and arm.min() < -1):
            raise MappingError("arm_of_atom must be ints: -1 for core atoms, >= 0 for arm atoms")
        m = _masses(masses, mol.size)
        _, mol = np.unique(mol, return_inverse=True)
        no_core = np.setdiff1d(np.unique(mol), np.unique(mol[arm < 0]))
        if no_core.size:
            raise MappingError(
                f"{no_core.size} molecules have no core atom (arm_of_atom = -1), e.g. molecule "
                f"{int(no_core[0])}; the star_arms scheme needs a core in every molecule"
            )
        keys = np.stack([mol, arm.astype(np.int64)], axis=1)
        uniq, bead = np.unique(keys, axis=0, return_inverse=True)
        bead = bead.ravel().astype(np.int64)
        n_beads = uniq.shape[0]
        return cls(
            bead_of_atom=bead,
            n_beads=n_beads,
            bead_type=(uniq[:, 1] >= 0).astype(np.int64),
            bead_type_names=tuple(type_names),
            atom_masses=m,
            bead_masses=np.bincount(bead, weights=m, minlength=n_beads),
            molecule_of_bead=uniq[:, 0].astype(np.int64),
        )

    @classmethod
    def named(
        cls,
        name: str,
        *,
        molecule_of_atom: Sequence[int] | np.ndarray,
        masses: Sequence[float] | np.ndarray,
        arm_of_atom: Sequence[int] | np.ndarray | None = None,
        type_names: Sequence[str] | str | None = None,
    ) -> MappingScheme:
        """A named scheme: ``"molecule"`` (:meth:`per_molecule`, ``type_names`` per molecule)
        or ``"star_arms"`` (:meth:`star_arms`, needs ``arm_of_atom``)."""
        if name == "molecule":
            return cls.per_molecule(molecule_of_atom, masses, type_names)
        if name == "star_arms":
            if arm_of_atom is None:
                raise MappingError(
                    "the star_arms scheme needs arm_of_atom (-1 for core atoms), e.g. from "
                    "arms_from_bonds(bonds, molecule_of_atom)"
                )
            names = ("core", "arm") if type_names is None else tuple(type_names)
            if len(names) != 2:
                raise MappingError(f"star_arms takes two type names (core, arm), got {names}")
            return cls.star_arms(molecule_of_atom, arm_of_atom, masses, names)  # type: ignore[arg-type]
        raise MappingError(f"unknown mapping scheme {name!r}; named schemes: {SCHEME_NAMES}")

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """The JSON form (see the module docstring)."""
        return {
            "format": _FORMAT,
            "version": 1,
            "n_atoms": self.n_atoms,
            "bead_type_names": list(self.bead_type_names),
            "beads": self.groups(),
            "bead_types": [self.bead_type_names[t] for t in self.bead_type],
            "molecule_of_bead": self.molecule_of_bead.tolist(),
            "masses": self.atom_masses.tolist(),
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the scheme as JSON, atomically; return the path."""
        return atomic_write_json(path, self.to_dict())

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], masses: Sequence[float] | np.ndarray | None = None
    ) -> MappingScheme:
        """Read a JSON scheme. Atom masses come from the file, else from ``masses``.

        Raises
        ------
        MappingError
            One line naming the file: missing, not JSON, wrong layout, atoms not covered once.
        """
        p = Path(path)
        if p.is_dir():
            raise MappingError(
                f"{p}: is a directory, not a mapping scheme file; give the path of the JSON file"
            )
        if not p.is_file():
            raise MappingError(f"{p}: no such mapping scheme file; check the path")
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise MappingError(f"{p}: not a readable JSON mapping scheme ({exc})") from exc
        try:
            return cls._from_dict(data, masses)
        except MappingError as exc:
            raise MappingError(f"{p}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise MappingError(f"{p}: malformed mapping scheme ({exc})") from None

    @classmethod
    def _from_dict(cls, data: Any, masses: Any) -> MappingScheme:
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise MappingError(f'not a mapping scheme: need "format": "{_FORMAT}"')
        if data.get("version", 1) != 1:
            raise MappingError(f"scheme version {data.get('version')!r} is not supported (1)")
        unknown = sorted(
            set(data)
            - {
                "format",
                "version",
                "n_atoms",
                "bead_type_names",
                "beads",
                "bead_types",
                "molecule_of_bead",
                "masses",
            }
        )
        if unknown:
            raise MappingError(f"unknown keys {unknown}")
        beads = data.get("beads")
        if not isinstance(beads, list) or not all(isinstance(g, list) for g in beads):
            raise MappingError('"beads" must be a list of lists of atom indices')
        if not all(isinstance(a, int) and not isinstance(a, bool) for g in beads for a in g):
            raise MappingError('"beads" must hold integer atom indices only')
        m = data.get("masses", masses)
        if m is None:
            raise MappingError('has no "masses"; pass the atom masses (e.g. from the topology)')
        m = np.asarray(m, dtype=np.float64)
        n_atoms = data.get("n_atoms")
        if n_atoms is not None and n_atoms != m.size:
            raise MappingError(f"n_atoms is {n_atoms} but there are {m.size} masses")
        scheme = cls.from_groups(beads, m, data.get("bead_types"), data.get("bead_type_names"))
        mol_of_bead = data.get("molecule_of_bead")
        if mol_of_bead is None:
            return scheme
        mol = np.asarray(mol_of_bead)
        if mol.shape != (scheme.n_beads,) or mol.dtype.kind not in "iu" or mol.min() < 0:
            raise MappingError(
                f'"molecule_of_bead" must hold {scheme.n_beads} ints >= 0 (one per bead)'
            )
        return cls(
            bead_of_atom=scheme.bead_of_atom,
            n_beads=scheme.n_beads,
            bead_type=scheme.bead_type,
            bead_type_names=scheme.bead_type_names,
            atom_masses=scheme.atom_masses,
            bead_masses=scheme.bead_masses,
            molecule_of_bead=mol.astype(np.int64),
        )


def molecules_from_bonds(n_atoms: int, bonds: np.ndarray) -> np.ndarray:
    """Molecule index (N,) of each atom: the connected components of the bond graph, numbered
    by their lowest atom index."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    b = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix(
        (np.ones(b.shape[0], dtype=np.int8), (b[:, 0], b[:, 1])), shape=(n_atoms, n_atoms)
    )
    _, labels = connected_components(graph, directed=False)
    # renumber by first atom, so the numbering does not depend on scipy's order
    first = np.full(labels.max() + 1, n_atoms, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n_atoms, dtype=np.int64))
    rank = np.empty_like(first)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    return rank[labels]


def arms_from_bonds(bonds: np.ndarray, molecule_of_atom: Sequence[int] | np.ndarray) -> np.ndarray:
    """``arm_of_atom`` (N,) of star polymers from their bonds: in each molecule the core is the
    atom with the most bonds (it must be unique and have at least 3); −1 marks it, and the arms
    (the connected pieces left when the core is removed) are labelled 0, 1, … by lowest atom.

    Raises
    ------
    MappingError
        If a molecule has no unique core of degree >= 3.
    """
    mol = np.asarray(molecule_of_atom, dtype=np.int64)
    n = mol.size
    b = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    degree = np.bincount(b.ravel(), minlength=n)
    order = np.lexsort((-degree, mol))  # per molecule, highest degree first
    starts = np.flatnonzero(np.r_[True, mol[order][1:] != mol[order][:-1]])
    core = order[starts]
    ends = np.r_[starts[1:], n]
    second = np.where(ends - starts > 1, degree[order[np.minimum(starts + 1, n - 1)]], -1)
    bad = np.flatnonzero((degree[core] < 3) | (second == degree[core]))
    if bad.size:
        m = int(mol[core[bad[0]]])
        raise MappingError(
            f"{bad.size} molecules have no unique core atom with 3 or more bonds (e.g. molecule "
            f"{m}); the star_arms scheme needs star polymers, or give arm_of_atom explicitly"
        )
    is_core = np.zeros(n, dtype=bool)
    is_core[core] = True
    keep = b[~(is_core[b[:, 0]] | is_core[b[:, 1]])]
    piece = molecules_from_bonds(n, keep)  # core atoms are pieces of their own
    # arm label = rank of the piece within its molecule, by lowest atom (pieces are numbered so)
    arm = np.full(n, -1, dtype=np.int64)
    atoms = np.flatnonzero(~is_core)
    keys = np.stack([mol[atoms], piece[atoms]], axis=1)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    mol_start = np.searchsorted(uniq[:, 0], uniq[:, 0], side="left")
    arm[atoms] = np.arange(uniq.shape[0])[inv] - mol_start[inv]
    return arm
