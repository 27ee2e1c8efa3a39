"""Radial distribution functions per bead-type pair from a CG H5MD file (docs/design.md §5).

:func:`rdf_from_h5md` streams the frames of a CG trajectory (written by the offline mapper or the
on-the-fly reporter) through :class:`mzdpd.analysis.RadialDistribution`::

    rdf = rdf_from_h5md("cg.h5md", r_max=2.5, n_bins=125)
    r, g, g_error = rdf.pair("STAR", "STAR")

For type pair (a, b), with ``h_ab(k)`` the pairs counted in shell k, ``P_ab`` the number of
(intermolecular) a–b pairs, ``V`` the frame's box volume and ``V_k = 4π/3 (r_{k+1}³ − r_k³)``::

    g_ab(r_k) = ⟨ h_ab(k) / (P_ab V_k / V) ⟩_frames

with standard errors from ``n_blocks`` contiguous blocks of frames,
``σ_g = std(block means, ddof = 1) / √n_blocks``. Units: r in nm, g dimensionless.

This module also holds :class:`EstimatorError` and :class:`EstimatorWarning`, shared by every
estimator of :mod:`mzdpd.estimators`.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.analysis import RadialDistribution, RDFResult
from mzdpd.errors import EstimatorError, MzdpdWarning
from mzdpd.io.h5md import read_h5md

__all__ = [
    "EstimatorError",
    "EstimatorWarning",
    "RDFEstimate",
    "rdf_from_h5md",
]

#: Dataset of the CG file that holds each bead's molecule id (written by the offline mapper).
MOLECULE_DATASET = "mapping/molecule_of_bead"

#: Frames are read in chunks of about this many bytes of positions (and forces).
_CHUNK_BYTES = 32 * 2**20


class EstimatorWarning(MzdpdWarning):
    """An estimate is usable but suspect (cutoff where g ≠ 1, extrapolated core, ...)."""


def _warn(messages: list[str], message: str) -> None:
    """Record ``message`` and issue it as an :class:`EstimatorWarning`."""
    messages.append(message)
    warnings.warn(message, EstimatorWarning, stacklevel=3)


# ---------------------------------------------------------------------------------------------
# Reading CG files
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _CGFile:
    """What the estimators need to know of a CG H5MD file before streaming its frames."""

    path: Path
    group: str
    frames: np.ndarray  # selected frame indices
    box: np.ndarray  # (T_selected, 3) nm
    n_beads: int
    types: np.ndarray  # (N,) int64
    type_names: tuple[str, ...]
    molecule: np.ndarray | None  # (N,) int64 from mapping/molecule_of_bead
    has_force: bool


def _attr_str(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _open_cg(path: str | os.PathLike[str], group: str | None, frames: Any) -> _CGFile:
    """Inspect a CG H5MD file: particle group, selected frames, boxes, types, molecules."""
    p = Path(path)
    if not p.is_file():
        raise EstimatorError(f"{p}: no such file; check the path or run the stage that writes it")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise EstimatorError(f"{p}: not a readable HDF5 file ({exc}); regenerate it") from None
    with f:
        groups = sorted(f["particles"]) if "particles" in f else []
        if group is None:
            if len(groups) == 1:
                group = groups[0]
            elif "trajectory" in groups:
                group = "trajectory"
            else:
                raise EstimatorError(
                    f"{p}: particle groups {groups}; pass group= one of them (a CG trajectory "
                    "has one group)"
                )
        if group not in groups:
            raise EstimatorError(f"{p}: no particle group {group!r} (groups: {groups})")
        g = f[f"particles/{group}"]
        if "position/value" not in g or "box/edges" not in g:
            raise EstimatorError(
                f"{p}: particles/{group} has no position or box edges; not a CG trajectory"
            )
        pos = g["position/value"]
        unit = pos.attrs.get("unit")
        if unit is not None and _attr_str(unit) != "nm":
            raise EstimatorError(
                f"{p}: positions are in {_attr_str(unit)!r}, the estimators need nm; "
                "convert the file (mzdpd writes nm)"
            )
        n_total, n_beads = int(pos.shape[0]), int(pos.shape[1])
        try:
            idx = np.atleast_1d(np.arange(n_total)[slice(None) if frames is None else frames])
        except IndexError:
            raise EstimatorError(
                f"{p}: frames {frames!r} out of range for its {n_total} frames"
            ) from None
        if idx.size == 0:
            raise EstimatorError(f"{p}: frames {frames!r} selects no frame; select at least one")
        edges = g["box/edges"]
        if isinstance(edges, h5py.Group):
            box = np.asarray(edges["value"][()], dtype=np.float64)[idx]
        else:
            box = np.broadcast_to(np.asarray(edges[()], dtype=np.float64), (idx.size, 3)).copy()
        if "species" in g:
            types = np.asarray(g["species"][()]).astype(np.int64)
            names_attr = g["species"].attrs.get("names")
        else:
            types = np.zeros(n_beads, dtype=np.int64)
            names_attr = None
        n_types = int(types.max()) + 1 if types.size else 1
        if names_attr is not None:
            names = tuple(_attr_str(s) for s in names_attr)
            if len(names) < n_types:
                raise EstimatorError(
                    f"{p}: particles/{group}/species has {n_types} types but {len(names)} names; "
                    "regenerate the file"
                )
        else:
            names = tuple(str(t) for t in range(n_types))
        molecule = None
        if MOLECULE_DATASET in f:
            molecule = np.asarray(f[MOLECULE_DATASET][()]).astype(np.int64)
            if molecule.shape != (n_beads,):
                raise EstimatorError(
                    f"{p}: {MOLECULE_DATASET} has shape {molecule.shape}, the trajectory "
                    f"{n_beads} beads; regenerate the file"
                )
        has_force = "force/value" in g
        if has_force:
            unit = g["force/value"].attrs.get("unit")
            if unit is not None and _attr_str(unit) != "kJ mol-1 nm-1":
                raise EstimatorError(
                    f"{p}: forces are in {_attr_str(unit)!r}, the estimators need "
                    "'kJ mol-1 nm-1'; convert the file (mzdpd writes kJ mol-1 nm-1)"
                )
    return _CGFile(p, group, idx, box, n_beads, types, names, molecule, has_force)


def _iter_frames(
    cg: _CGFile, *, force: bool
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """Yield ``(position (N, 3) nm, box (3,) nm, force (N, 3) or None)`` of the selected frames,
    reading ``_CHUNK_BYTES``-sized chunks."""
    per_frame = cg.n_beads * 3 * 8 * (3 if force else 2)  # read_h5md reads every element
    chunk = max(1, _CHUNK_BYTES // max(per_frame, 1))
    for start in range(0, cg.frames.size, chunk):
        sel = cg.frames[start : start + chunk]
        traj = read_h5md(cg.path, group=cg.group, frames=sel)
        for t in range(sel.size):
            yield (
                np.asarray(traj.position[t], dtype=np.float64),
                np.asarray(traj.box[t], dtype=np.float64),
                None if traj.force is None else np.asarray(traj.force[t], dtype=np.float64),
            )


# ---------------------------------------------------------------------------------------------
# RDF
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RDFEstimate(RDFResult):
    """An :class:`~mzdpd.analysis.RDFResult` (``r``, ``edges`` nm; ``g``, ``g_error``
    (n_types, n_types, n_bins); ``coordination``; ``n_frames``; ``n_blocks``) that also knows
    where it came from.

    Attributes (beyond those of ``RDFResult``)
    ----------
    type_names : bead-type names, index = type index of ``g``.
    source : the H5MD file read.
    molecule_source : where the same-molecule exclusion came from: ``"file"``
        (``mapping/molecule_of_bead``), ``"argument"`` or ``"none"`` (all pairs counted).
    warnings : messages also issued as :class:`EstimatorWarning`.
    """

    type_names: tuple[str, ...]
    source: str
    molecule_source: str
    warnings: tuple[str, ...]

    def type_index(self, t: str | int) -> int:
        """Index of bead type ``t`` (a name or an index)."""
        if isinstance(t, str):
            if t not in self.type_names:
                raise EstimatorError(f"bead type {t!r} is not in the RDF types {self.type_names}")
            return self.type_names.index(t)
        if not 0 <= int(t) < len(self.type_names):
            raise EstimatorError(f"bead type index {t} out of range for {self.type_names}")
        return int(t)

    def pair(self, a: str | int, b: str | int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(r, g_ab(r), σ_g)`` of bead types ``a`` and ``b`` (names or indices)."""
        i, j = self.type_index(a), self.type_index(b)
        return self.r, self.g[i, j], self.g_error[i, j]


def rdf_from_h5md(
    path: str | os.PathLike[str],
    r_max: float,
    n_bins: int,
    *,
    frames: Any = None,
    n_blocks: int = 5,
    exclude_same_molecule: bool = True,
    molecule: np.ndarray | None = None,
    group: str | None = None,
) -> RDFEstimate:
    """g_ab(r) for every bead-type pair of a CG H5MD file, with block-average errors.

    Parameters
    ----------
    path : CG H5MD file (positions in nm, ``species`` with ``names`` for the bead types; a file
        without ``species`` has one type ``"0"``).
    r_max : histogram range ``[0, r_max)``, nm; must lie below half the smallest box edge of
        every selected frame (the minimum image must be unique).
    n_bins : number of bins, Δr = r_max / n_bins.
    frames : frame selection like a NumPy index (int, slice, array of ints); ``None``: all.
    n_blocks : contiguous blocks of frames behind ``g_error`` (2 … 32); with fewer frames than
        blocks ``g_error`` is zero and a warning says so.
    exclude_same_molecule : leave out bead pairs of one molecule (their distance is set by the
        bonds, not by the pair potential), with molecule ids from ``molecule`` if given, else
        from the file's ``mapping/molecule_of_bead`` if present, else no exclusion.
    molecule : (N,) int molecule id of each bead, overriding the file's.
    group : particle group; ``None``: the only group, or ``trajectory``.
    """
    cg = _open_cg(path, group, frames)
    r_max = float(r_max)
    half = 0.5 * float(cg.box.min())
    if not r_max < half:
        raise EstimatorError(
            f"{cg.path}: r_max = {r_max:g} nm is not below half the smallest box edge "
            f"({half:g} nm); choose r_max < {half:g} nm"
        )
    messages: list[str] = []
    mol = None
    molecule_source = "none"
    if exclude_same_molecule:
        if molecule is not None:
            mol = np.asarray(molecule)
            if mol.shape != (cg.n_beads,) or not np.issubdtype(mol.dtype, np.integer):
                raise EstimatorError(
                    f"molecule must be ({cg.n_beads},) integer ids, one per bead of {cg.path}; "
                    f"got shape {mol.shape} and dtype {mol.dtype}"
                )
            molecule_source = "argument"
        elif cg.molecule is not None:
            mol = cg.molecule
            molecule_source = "file"
        if mol is not None and np.unique(mol).size == mol.size:
            mol = None  # one bead per molecule: nothing to exclude, skip the test in the kernel
    rdf = RadialDistribution(len(cg.type_names), r_max, int(n_bins), molecule=mol)
    for position, box, _ in _iter_frames(cg, force=False):
        rdf.accumulate(position, box, cg.types)
    res = rdf.result(n_blocks)
    if res.n_blocks == 0:
        _warn(
            messages,
            f"{cg.path}: {res.n_frames} frames for {n_blocks} blocks: g_error is zero (no "
            "error estimate); use more frames or fewer blocks",
        )
    return RDFEstimate(
        r=res.r,
        edges=res.edges,
        g=res.g,
        g_error=res.g_error,
        coordination=res.coordination,
        n_frames=res.n_frames,
        n_blocks=res.n_blocks,
        type_names=cg.type_names,
        source=str(cg.path),
        molecule_source=molecule_source,
        warnings=tuple(messages),
    )
