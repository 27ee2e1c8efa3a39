"""Offline mapping of an atomistic trajectory that MDAnalysis reads (docs/design.md §4).

:func:`map_trajectory` reads any trajectory MDAnalysis reads (H5MD, GROMACS TRR, LAMMPS dump,
...) with ``MDAnalysis.Universe(topology, trajectory)``, maps every ``stride``-th frame with a
:class:`~mzdpd.mapping.mapper.Mapper` (the kernels of the on-the-fly OpenMM reporter) and writes
a CG H5MD file with :class:`~mzdpd.io.h5md.H5MDWriter`:

* ``particles/trajectory``: bead positions, velocities and forces where the input has them,
  ``species`` = bead type (with names) and ``mass``;
* ``pair_forces/``: the bead-pair forces F_IJ for pairs within ``cg_cutoff``, if the System's
  non-bonded parameters are given (``system_xml``);
* ``mapping/bead_of_atom``, ``mapping/molecule_of_bead``: the scheme used.

MDAnalysis works in Å, Å/ps and kJ/(mol Å) (``convert_units=True``); they are converted back to
nm, nm/ps and kJ/(mol nm). MDAnalysis holds frames in single precision, so the mapped values
carry float32 input rounding.

The scheme is a :class:`~mzdpd.mapping.scheme.MappingScheme`, a JSON scheme file, or a name:

* ``"molecule"``: one bead per molecule; molecules are the connected components of the bonds
  (from the System XML, else from the topology), else the topology's residues; the bead type is
  the molecule's residue name if the topology has residue names, else ``"A"``;
* ``"star_arms"``: a core bead and one bead per arm, arms found from the bonds
  (:func:`~mzdpd.mapping.scheme.arms_from_bonds`).

Atom masses come from the scheme if it has them, else from the System XML, else from the
topology.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import re
import sys
import time as _time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.io.errors import H5MDError
from mzdpd.io.h5md import H5MDWriter, check_input_file, open_h5md
from mzdpd.mapping.mapper import Mapper
from mzdpd.mapping.nonbonded import load_system_xml, nonbonded_from_openmm
from mzdpd.mapping.pair_potential import PairPotential, nonbonded_from_pair_potential
from mzdpd.mapping.scheme import (
    SCHEME_NAMES,
    MappingError,
    MappingScheme,
    MappingWarning,
    arms_from_bonds,
    molecules_from_bonds,
)
from mzdpd.mapping.trajectory_units import TrajectoryUnits, trajectory_units

__all__ = ["MapResult", "TrajectoryInfo", "inspect_trajectory", "map_trajectory"]

_ANGSTROM = 0.1  # nm per Å


@dataclass(frozen=True, eq=False)
class MapResult:
    """What :func:`map_trajectory` wrote.

    ``path`` of the CG H5MD file, ``n_frames`` mapped, ``n_atoms``, ``n_beads``, whether
    velocities, forces and pair forces were stored, ``n_pairs`` (pair-force rows in all
    frames), the ``warnings`` issued and the wall-clock ``seconds``.
    """

    path: Path
    n_frames: int
    n_atoms: int
    n_beads: int
    has_velocities: bool
    has_forces: bool
    has_pair_forces: bool
    n_pairs: int
    warnings: tuple[str, ...]
    seconds: float


def _err(exc: BaseException, width: int = 240) -> str:
    """An exception's message on one line, without MDAnalysis' list of every known format."""
    text = " ".join(str(exc).split())
    text = re.sub(r"\s*The FORMATs dict_keys\(\[.*?\]\).*", "", text)
    return text if len(text) <= width else text[: width - 3] + "..."


def _check_file(path: str | os.PathLike[str], what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise MappingError(f"{p}: no such {what} file; check the path")
    return check_input_file(p, f"{what} file", MappingError)


#: Suffixes MDAnalysis does not know, and the format they usually hold.
_SUFFIX_FORMATS = {".lammpstrj": "LAMMPSDUMP", ".dump": "LAMMPSDUMP"}


def _trajectory_format(trajectory: Path, fmt: str | None) -> str | None:
    """The MDAnalysis format to read ``trajectory`` with (None: let MDAnalysis guess).

    H5MD files (by suffix or HDF5 signature) are checked first with mzdpd's own reader, so a
    truncated, foreign or incomplete file gets a precise message instead of an h5py one.
    """
    if fmt is not None and fmt.upper() != "H5MD":
        return fmt
    suffix = trajectory.suffix.lower()
    if fmt is None and suffix not in (".h5md", ".h5", ".hdf5", ".hdf"):
        try:
            hdf5 = h5py.is_hdf5(trajectory)
        except OSError:  # unreadable: MDAnalysis will say so
            hdf5 = False
        if not hdf5:
            return _SUFFIX_FORMATS.get(suffix)
    try:
        _check_h5md_trajectory(trajectory)
    except H5MDError as exc:
        raise MappingError(str(exc)) from None
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:  # damaged metadata
        raise MappingError(
            f"{trajectory}: cannot read the H5MD structure ({_err(exc)}); the file is corrupt, "
            "regenerate it"
        ) from None
    return "H5MD"


def _check_h5md_trajectory(path: Path) -> None:
    """Raise :class:`H5MDError` unless ``path`` is an H5MD file MDAnalysis can map."""
    with open_h5md(path) as f:
        particles = f.get("particles")
        groups = sorted(particles) if isinstance(particles, h5py.Group) else []
        if not groups:
            raise H5MDError(
                f"{path}: an H5MD file without particles/<group>, so it holds no trajectory; "
                "pass the atomistic trajectory"
            )
        g = particles[groups[0]]  # the group MDAnalysis reads
        where = f"particles/{groups[0]}"
        if not isinstance(g, h5py.Group) or "position/value" not in g:
            raise H5MDError(
                f"{path}: {where} has no position/value, so there is nothing to map; pass a "
                "trajectory with positions"
            )
        if "box/edges" not in g:
            raise H5MDError(
                f"{path}: {where} has no box/edges; the mapper needs the periodic box of every "
                "frame"
            )
        shape = g["position/value"].shape
        if len(shape) != 3 or shape[2] != 3 or shape[0] == 0:
            raise H5MDError(
                f"{path}: {where}/position/value has shape {shape}, not (frames >= 1, atoms, 3); "
                "the file is truncated or malformed, regenerate it"
            )
        for name in ("velocity", "force"):
            if name in g and g[f"{name}/value"].shape != shape:
                raise H5MDError(
                    f"{path}: {where}/{name}/value has shape {g[f'{name}/value'].shape} but "
                    f"position/value has {shape}; the file is truncated or malformed, "
                    "regenerate it"
                )


@contextlib.contextmanager
def _quiet_failed_readers() -> Iterator[None]:
    """Silence the ``Exception ignored in ReaderBase.__del__`` tracebacks MDAnalysis prints
    when a reader that failed to open is garbage collected (they would follow our one-line
    error on stderr); any other unraisable exception is still reported."""
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        obj = unraisable.object
        name = getattr(obj, "__qualname__", "") or type(obj).__qualname__
        if isinstance(unraisable.exc_value, AttributeError) and "__del__" in name:
            owner = getattr(obj, "__module__", "") or ""
            if owner.startswith("MDAnalysis."):
                return
        previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        gc.collect()
        sys.unraisablehook = previous


def _topology_atoms(topology: Path) -> tuple[int | None, str | None]:
    """(atom count, None) of a topology MDAnalysis reads alone, or (None, its error)."""
    import MDAnalysis as mda

    try:
        return int(mda.Universe(str(topology)).atoms.n_atoms), None
    except Exception as exc:
        return None, _err(exc)


def _universe(
    trajectory: Path,
    topology: Path | None,
    n_atoms: int | None,
    fmt: str | None,
    convert_units: bool = True,
) -> Any:
    import MDAnalysis as mda
    from MDAnalysis.coordinates.core import get_reader_for

    with warnings.catch_warnings(), _quiet_failed_readers():
        warnings.simplefilter("ignore")  # MDAnalysis guessing chatter
        if topology is not None:
            message = None
            try:
                kw = {"format": fmt} if fmt else {}
                return mda.Universe(
                    str(topology), str(trajectory), convert_units=convert_units, **kw
                )
            except Exception as exc:
                message = _err(exc)
            # which file is at fault: the topology alone, or the two together?
            n_top, top_error = _topology_atoms(topology)
            if top_error is not None:
                raise MappingError(
                    f"{topology}: MDAnalysis cannot read this topology ({top_error}); give a "
                    "topology file it reads (PDB, GRO, PSF, LAMMPS data, ...) of this system"
                )
            n_traj = None
            try:
                n_traj = _n_atoms_in(trajectory, get_reader_for(str(trajectory), format=fmt))
            except Exception:
                pass
            if n_traj is not None and n_top is not None and n_traj != n_top:
                raise MappingError(
                    f"{trajectory}: has {n_traj} atoms but the topology {topology} has {n_top}; "
                    "give the topology of the run that wrote this trajectory"
                )
            raise MappingError(
                f"{trajectory}: MDAnalysis cannot read it with the topology {topology} "
                f"({message}); check that it is a complete trajectory of this system"
            )
        try:
            reader = get_reader_for(str(trajectory), format=fmt)
        except Exception as exc:
            message = _err(exc)
            reader = None
        if reader is None:
            raise MappingError(
                f"{trajectory}: MDAnalysis has no reader for this file ({message}); rename it "
                "with the suffix of its format (.h5md, .trr, .xtc, .dcd, .lammpsdump, ...)"
            )
        n_file = _n_atoms_in(trajectory, reader)
        n = n_file if n_file is not None else n_atoms  # a wrong guess fails in load_new
        if n is None:
            raise MappingError(
                f"{trajectory}: cannot tell the number of atoms; give a topology or a "
                "mapping scheme file"
            )
        message = None
        try:
            u = mda.Universe.empty(n, trajectory=False)
            u.load_new(str(trajectory), format=reader, convert_units=convert_units)
            return u
        except Exception as exc:
            message = _err(exc)
        if n_file is None and "atoms" in message:
            message += f"; the mapping scheme or System has {n} atoms"
        raise MappingError(
            f"{trajectory}: MDAnalysis cannot read it ({message}); check that it is a complete "
            "trajectory of this system"
        )


def _n_atoms_in(trajectory: Path, reader: Any) -> int | None:
    """Atom count of a trajectory file, or None if the reader cannot tell without a topology."""
    try:
        return int(reader.parse_n_atoms(str(trajectory)))
    except Exception:
        pass
    import h5py  # MDAnalysis parses only particles/trajectory of H5MD files

    try:
        with h5py.File(trajectory, "r") as f:
            first = sorted(f["particles"])[0]  # the group MDAnalysis reads
            return int(f["particles"][first]["position/value"].shape[1])
    except Exception:
        return None


def _bonds_of_system(system: Any) -> np.ndarray:
    import openmm

    pairs = [system.getConstraintParameters(k)[:2] for k in range(system.getNumConstraints())]
    for k in range(system.getNumForces()):
        f = system.getForce(k)
        if isinstance(f, openmm.HarmonicBondForce | openmm.CustomBondForce):
            pairs.extend(f.getBondParameters(b)[:2] for b in range(f.getNumBonds()))
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def _bonds_of_topology(u: Any) -> np.ndarray | None:
    try:
        bonds = u.atoms.bonds.indices
    except Exception:  # no bonds in this topology (MDAnalysis NoDataError)
        return None
    return np.asarray(bonds, dtype=np.int64).reshape(-1, 2) if len(bonds) else None


def _topology_masses(u: Any, where: Path | None) -> np.ndarray:
    try:
        m = np.asarray(u.atoms.masses, dtype=np.float64)
    except Exception:
        m = None
    if m is None or not np.all(m > 0):
        raise MappingError(
            f"{where or 'the trajectory'}: the atoms have no (or zero) masses; give a System "
            "XML or a mapping scheme with masses"
        )
    return m


def _resolve_scheme(
    scheme: Any,
    u: Any,
    topology: Path | None,
    system: Any,
    xml: Path | None,
    mass_unit: float = 1.0,
) -> tuple[MappingScheme, str]:
    """The scheme to use and how to name it in provenance; topology masses are in units of
    ``mass_unit`` amu (m of lj units)."""
    n = u.atoms.n_atoms

    def masses() -> np.ndarray:
        if system is not None:
            from openmm import unit

            return np.array(
                [system.getParticleMass(i).value_in_unit(unit.dalton) for i in range(n)]
            )
        return _topology_masses(u, topology) * mass_unit

    if isinstance(scheme, MappingScheme):
        return scheme, "custom"
    if isinstance(scheme, str) and scheme in SCHEME_NAMES:
        bonds = _bonds_of_system(system) if system is not None else None
        if bonds is None or bonds.size == 0:
            bonds = _bonds_of_topology(u)
        if bonds is not None and bonds.size:
            molecule = molecules_from_bonds(n, bonds)
        elif topology is not None:
            molecule = np.asarray(u.atoms.resindices, dtype=np.int64)
        else:
            raise MappingError(
                f"the {scheme!r} scheme needs the molecules: give a topology (residues or "
                "bonds) or a System XML with bonds"
            )
        if scheme == "star_arms":
            if bonds is None or bonds.size == 0:
                raise MappingError(
                    "the 'star_arms' scheme finds the arms from the bonds; give a System XML or "
                    "a topology with bonds"
                )
            return MappingScheme.star_arms(molecule, arms_from_bonds(bonds, molecule), masses()), (
                scheme
            )
        names = None
        if topology is not None and hasattr(u.atoms, "resnames"):
            _, first = np.unique(molecule, return_index=True)
            names = [str(r) for r in np.asarray(u.atoms.resnames)[first]]
        return MappingScheme.per_molecule(molecule, masses(), names), scheme
    path = Path(scheme)
    if path.is_dir():
        raise MappingError(
            f"{path}: is a directory, not a mapping scheme file (named schemes: "
            f"{', '.join(SCHEME_NAMES)})"
        )
    if not path.is_file():
        raise MappingError(
            f"{path}: no such mapping scheme file (named schemes: {', '.join(SCHEME_NAMES)})"
        )
    try:
        file_masses = masses()
    except MappingError:
        file_masses = None
    loaded = MappingScheme.load(path, file_masses)
    return loaded, str(path)


@dataclass(frozen=True, eq=False)
class TrajectoryInfo:
    """What an atomistic trajectory holds, in OpenMM units, found by
    :func:`inspect_trajectory` from its first frames without mapping it.

    ``n_atoms``, ``n_frames`` (of the file, before any stride), ``n_beads`` and
    ``bead_types`` of the scheme, ``box`` (3,) nm of the first frame, whether it has
    ``velocities`` and ``forces``, ``frame_interval`` in ps (None for a single frame),
    ``units`` (how the numbers were read), ``pair_force_cutoff`` in nm (None: no pair forces).
    """

    n_atoms: int
    n_frames: int
    n_beads: int
    bead_types: tuple[str, ...]
    box: np.ndarray
    velocities: bool
    forces: bool
    frame_interval: float | None
    units: str
    pair_force_cutoff: float | None


@dataclass(frozen=True, eq=False)
class _Input:
    """An opened trajectory, how to read it in OpenMM units, its scheme and pair forces."""

    traj: Path
    top: Path | None
    xml: Path | None
    universe: Any
    scheme: MappingScheme
    scheme_name: str
    nonbonded: Any | None
    length: float  # nm per length unit of the numbers MDAnalysis returns
    velocity: float  # nm/ps per velocity unit of them
    force: float  # kJ/(mol nm) per force unit of them
    units: str
    times: _FrameTimes

    def info(self) -> TrajectoryInfo:
        ts0 = self.universe.trajectory[0]
        n = len(self.universe.trajectory)
        return TrajectoryInfo(
            n_atoms=int(self.universe.atoms.n_atoms),
            n_frames=n,
            n_beads=self.scheme.n_beads,
            bead_types=tuple(self.scheme.bead_type_names or ["A"]),
            box=_box(ts0, self.traj, self.length),
            velocities=bool(ts0.has_velocities),
            forces=bool(ts0.has_forces),
            frame_interval=self.times.interval if n > 1 else None,
            units=self.units,
            pair_force_cutoff=None if self.nonbonded is None else float(self.nonbonded.cutoff),
        )


@dataclass(frozen=True)
class _FrameTimes:
    """Frame times in ps: the file's times times ``factor``, or, for a file without times,
    ``interval`` per ``step_interval`` steps (per frame if the file has no steps)."""

    from_file: bool
    factor: float
    interval: float | None
    step0: int | None
    step_interval: int | None
    #: the time of ``step0`` (ps), for times computed from steps
    time0: float = 0.0

    def __call__(self, ts: Any) -> float:
        if self.from_file:
            return float(ts.time) * self.factor
        assert self.interval is not None
        if self.step0 is not None and self.step_interval:
            steps = int(ts.data["step"]) - self.step0
            return self.time0 + steps / self.step_interval * self.interval
        return float(ts.frame) * self.interval


#: MDAnalysis formats whose frame times are stored in single precision (GROMACS TRR, XTC)
_SINGLE_PRECISION_TIMES = {"TRR", "XTC"}


_FRAME_INTERVAL_HINT = (
    'set trajectory.frame_interval (ps; tau for units = "lj"), or --frame-interval of mzdpd map'
)


def _h5md_declares_units(path: Path) -> bool:
    """Whether the H5MD group MDAnalysis reads gives its positions a ``unit`` attribute."""
    try:
        with h5py.File(path, "r") as f:
            g = f["particles"][sorted(f["particles"])[0]]
            return "unit" in g["position/value"].attrs or "unit" in g["position"].attrs
    except Exception:
        return False


def _as_units(units: TrajectoryUnits | str | None) -> TrajectoryUnits | None:
    if units is None or isinstance(units, TrajectoryUnits):
        return units
    return trajectory_units(str(units))


def _frame_times(u: Any, traj: Path, time_factor: float, frame_interval: float | None):
    """The :class:`_FrameTimes` of ``u``; ``frame_interval`` in ps or None.

    A file's own times are used where the format has them (MDAnalysis warns "Reader has no dt
    information" where not, and then assumes 1 ps: that guess is refused here). A given
    ``frame_interval`` must then agree with them.
    """
    reader = u.trajectory
    n = len(reader)
    # the times of the first two frames; a reader that computes them from a dt it does not
    # have warns (the LAMMPS dump reader, for one, while reading each frame)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            t = [float(reader[k].time) for k in range(min(n, 2))]
            reader[0]
        except Exception as exc:
            raise MappingError(
                f"{traj}: cannot read its first frames ({_err(exc)}); the file is truncated or "
                "corrupt, regenerate it"
            ) from None
    guessed = any("no dt information" in str(w.message) for w in caught)
    dt = t[1] - t[0] if len(t) == 2 else None
    if not guessed:
        file_interval = None if dt is None else dt * time_factor
        if frame_interval is not None and file_interval is not None:
            if not math.isclose(frame_interval, file_interval, rel_tol=1e-4):
                raise MappingError(
                    f"{traj}: frames are {file_interval:g} ps apart in the file but "
                    f"trajectory.frame_interval gives {frame_interval:g} ps; remove "
                    "trajectory.frame_interval (the file's times are used) or fix it"
                )
        fmt = getattr(reader, "format", "")
        fmt = {fmt} if isinstance(fmt, str) else set(fmt)
        if fmt & _SINGLE_PRECISION_TIMES and file_interval and "step" in reader[0].data:
            # GROMACS stores each frame's time in single precision: 0.07348 ps frames are
            # 2.6e-5 of an interval uneven by t = 30 ps, which the correlation estimators
            # refuse. The steps are exact: the time is the first interval per step interval.
            step0 = int(reader[0].data["step"])
            step_interval = int(reader[1].data["step"]) - step0
            reader[0]  # back to the first frame
            if step_interval > 0:
                return _FrameTimes(
                    False, 1.0, file_interval, step0, step_interval, t[0] * time_factor
                )
        return _FrameTimes(True, time_factor, file_interval, None, None)
    if frame_interval is None:
        if n > 1:
            raise MappingError(
                f"{traj}: the file does not store the time between its frames (MDAnalysis "
                f"would guess 1 ps); {_FRAME_INTERVAL_HINT}"
            )
        return _FrameTimes(False, 1.0, 0.0, None, None)
    step0 = step_interval = None
    if n > 1 and "step" in reader[0].data:
        step0 = int(reader[0].data["step"])
        step_interval = int(reader[1].data["step"]) - step0
        reader[0]  # back to the first frame
        if step_interval <= 0:
            step0 = step_interval = None  # the step check of the mapping loop says why
    return _FrameTimes(False, 1.0, float(frame_interval), step0, step_interval)


def _open_input(
    trajectory: str | os.PathLike[str],
    topology: str | os.PathLike[str] | None,
    scheme: MappingScheme | str | os.PathLike[str],
    *,
    system_xml: str | os.PathLike[str] | None,
    nonbonded: Any | None,
    pair_potential: PairPotential | None,
    units: TrajectoryUnits | str | None,
    frame_interval: float | None,
    trajectory_format: str | None,
) -> _Input:
    """Open the files, find the units and frame times, resolve the scheme and pair forces."""
    given = sum(x is not None for x in (system_xml, nonbonded, pair_potential))
    if given > 1:
        raise MappingError(
            "give the pair-force parameters once: a System XML (trajectory.system), "
            "trajectory.pair_potential or non-bonded parameters"
        )
    traj = _check_file(trajectory, "trajectory")
    top = _check_file(topology, "topology") if topology is not None else None
    xml = _check_file(system_xml, "System XML") if system_xml is not None else None
    system = load_system_xml(xml) if xml is not None else None
    tu = _as_units(units)
    if frame_interval is not None and not (math.isfinite(frame_interval) and frame_interval > 0):
        raise MappingError(f"trajectory.frame_interval = {frame_interval!r}: must be > 0")
    n_hint = None  # the atom count, for trajectories that do not tell it without a topology
    if isinstance(scheme, MappingScheme):
        n_hint = scheme.n_atoms
    elif top is None and not (isinstance(scheme, str) and scheme in SCHEME_NAMES):
        n_hint = _scheme_file_atoms(Path(scheme))
    if n_hint is None and system is not None:
        n_hint = system.getNumParticles()
    fmt = _trajectory_format(traj, trajectory_format)
    declared = fmt == "H5MD" and _h5md_declares_units(traj)
    if fmt == "H5MD" and tu is not None and declared:
        raise MappingError(
            f"{traj}: the H5MD file declares the units of its data (unit attributes), which are "
            f"used; remove trajectory.units = {tu.style!r} (mzdpd map: --units)"
        )
    if fmt == "H5MD" and tu is None and not declared:
        raise MappingError(
            f"{traj}: the H5MD file gives no units for its data; set trajectory.units "
            '("lj", "real", "metal" or "nm"; mzdpd map: --units)'
        )
    # with units given, MDAnalysis' own conversion (from what it assumes of the format) is off:
    # the numbers are the file's, converted here
    u = _universe(traj, top, n_hint, fmt, convert_units=tu is None)
    reader = u.trajectory
    if tu is None:
        if reader.units.get("length") is None:
            name = getattr(reader, "format", type(reader).__name__)
            raise MappingError(
                f"{traj}: a {name if isinstance(name, str) else name[0]} file does not say "
                'its units; set trajectory.units ("lj" with sigma, epsilon, mass; "real"; '
                '"metal"; "nm"), or --units of mzdpd map'
            )
        # MDAnalysis' base units: Å, ps, Å/ps, kJ/(mol Å)
        length, velocity, force, time_factor, mass = _ANGSTROM, _ANGSTROM, 1 / _ANGSTROM, 1.0, 1.0
        described = f"as MDAnalysis reads the format ({reader.units.get('length')})"
    else:
        length, velocity, force, time_factor = tu.length, tu.velocity, tu.force, tu.time
        mass = tu.mass
        described = tu.describe()
    interval = None
    if frame_interval is not None:
        interval = float(frame_interval) * (tu.time if tu is not None and tu.style == "lj" else 1)
    times = _frame_times(u, traj, time_factor, interval)
    n_atoms = int(u.atoms.n_atoms)
    if system is not None and system.getNumParticles() != n_atoms:
        raise MappingError(
            f"{xml}: the System has {system.getNumParticles()} particles but the trajectory "
            f"{traj} has {n_atoms} atoms; use the System of this run"
        )
    cg, scheme_name = _resolve_scheme(scheme, u, top, system, xml, mass)
    if cg.n_atoms != n_atoms:
        where = "" if isinstance(scheme, MappingScheme) else f" {scheme}"
        raise MappingError(
            f"{traj}: has {n_atoms} atoms but the mapping scheme{where} has {cg.n_atoms}; "
            "use the scheme of this system"
        )
    if system is not None:
        nonbonded = nonbonded_from_openmm(system, source=str(xml))
    if pair_potential is not None:
        nonbonded = _nonbonded_of_table(pair_potential, u, top, tu)
    return _Input(
        traj=traj,
        top=top,
        xml=xml,
        universe=u,
        scheme=cg,
        scheme_name=scheme_name,
        nonbonded=nonbonded,
        length=length,
        velocity=velocity,
        force=force,
        units=described,
        times=times,
    )


def _nonbonded_of_table(
    pair_potential: PairPotential, u: Any, top: Path | None, tu: TrajectoryUnits | None
) -> Any:
    """The NonbondedParameters of a pair-potential table for the atoms of ``u``."""
    if top is None:
        raise MappingError(
            "trajectory.pair_potential is per atom type: give a topology with the atom types "
            "(trajectory.topology, e.g. the LAMMPS data file)"
        )
    try:
        types = np.asarray(u.atoms.types)
    except Exception:
        raise MappingError(
            f"{top}: the topology has no atom types, which trajectory.pair_potential needs; "
            "give a topology with types (a LAMMPS data file, PSF, ...)"
        ) from None
    if pair_potential.data_file is None and top.suffix.lower() == ".data":
        pair_potential = replace(pair_potential, data_file=top)  # its Pair Coeffs, if any
    return nonbonded_from_pair_potential(
        pair_potential, types, _bonds_of_topology(u), tu or trajectory_units("nm")
    )


def inspect_trajectory(
    trajectory: str | os.PathLike[str],
    topology: str | os.PathLike[str] | None,
    scheme: MappingScheme | str | os.PathLike[str],
    *,
    system_xml: str | os.PathLike[str] | None = None,
    pair_potential: PairPotential | None = None,
    units: TrajectoryUnits | str | None = None,
    frame_interval: float | None = None,
    trajectory_format: str | None = None,
) -> TrajectoryInfo:
    """Open a trajectory as :func:`map_trajectory` would and say what it holds
    (:class:`TrajectoryInfo`), reading only its first frames: the check before a run.

    Raises
    ------
    MappingError
        Everything :func:`map_trajectory` refuses before its first frame (one line).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MappingWarning)
        warnings.filterwarnings("ignore", message="Reader has no dt information")
        opened = _open_input(
            trajectory,
            topology,
            scheme,
            system_xml=system_xml,
            nonbonded=None,
            pair_potential=pair_potential,
            units=units,
            frame_interval=frame_interval,
            trajectory_format=trajectory_format,
        )
        try:
            return opened.info()
        except MappingError:
            raise
        except Exception as exc:
            raise MappingError(
                f"{opened.traj}: cannot read its first frame ({_err(exc)}); the file is "
                "truncated or corrupt, regenerate it"
            ) from None


def map_trajectory(
    trajectory: str | os.PathLike[str],
    topology: str | os.PathLike[str] | None,
    scheme: MappingScheme | str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    *,
    system_xml: str | os.PathLike[str] | None = None,
    nonbonded: Any | None = None,
    pair_potential: PairPotential | None = None,
    units: TrajectoryUnits | str | None = None,
    frame_interval: float | None = None,
    cg_cutoff: float,
    stride: int = 1,
    progress: bool = False,
    trajectory_format: str | None = None,
    provenance: dict[str, Any] | None = None,
) -> MapResult:
    """Map an atomistic trajectory to a CG H5MD file (see the module docstring).

    Parameters
    ----------
    trajectory, topology
        Files for ``MDAnalysis.Universe(topology, trajectory)``; ``topology`` may be None if
        ``scheme`` fixes the atoms (a scheme object or file), the atom count then comes from the
        trajectory.
    scheme
        A :class:`MappingScheme`, a JSON scheme file, or ``"molecule"`` / ``"star_arms"``.
    out_path
        The CG H5MD file (written atomically; group ``trajectory``).
    system_xml
        A serialised ``openmm.System`` of the atomistic run: its NonbondedForce gives the pair
        forces (none without it), its bonds the molecules and its masses the atom masses.
    nonbonded
        Instead of ``system_xml``: the :class:`~mzdpd.mapping.nonbonded.NonbondedParameters`
        (or those of :mod:`mzdpd.md.systems`) for the pair forces.
    pair_potential
        Instead of ``system_xml``: the pair potential per atom-type pair
        (:class:`~mzdpd.mapping.pair_potential.PairPotential`, in the trajectory's units).
    units
        The trajectory's units (:class:`~mzdpd.mapping.trajectory_units.TrajectoryUnits`, or
        ``"real"``, ``"metal"``, ``"nm"``); None: as MDAnalysis reads the format (refused for
        a format that does not say its units, such as a LAMMPS dump).
    frame_interval
        Time between the file's frames, in ps (in τ for lj units); required if the file does
        not store its times (a LAMMPS dump), else it must agree with them.
    cg_cutoff
        Bead pairs closer than this (nm) get pair forces.
    stride
        Map every ``stride``-th frame.
    progress
        Show a progress bar.
    trajectory_format
        MDAnalysis format name if the suffix does not tell it.
    provenance
        Extra provenance stored in the output (config slice, input hashes...).

    Raises
    ------
    MappingError
        One line naming the file and the problem: a missing file, a trajectory MDAnalysis cannot
        read, unknown units or frame interval, atom counts of topology, trajectory, scheme or
        System that differ, a scheme that does not cover the atoms, a triclinic box, or
        non-increasing steps.
    """
    with warnings.catch_warnings():
        # frame times come from _FrameTimes: MDAnalysis' guess of 1 ps, which it warns about
        # for each frame of a file without times, is never used
        warnings.filterwarnings("ignore", message="Reader has no dt information")
        return _map_trajectory(
            trajectory,
            topology,
            scheme,
            out_path,
            system_xml=system_xml,
            nonbonded=nonbonded,
            pair_potential=pair_potential,
            units=units,
            frame_interval=frame_interval,
            cg_cutoff=cg_cutoff,
            stride=stride,
            progress=progress,
            trajectory_format=trajectory_format,
            provenance=provenance,
        )


def _map_trajectory(
    trajectory: str | os.PathLike[str],
    topology: str | os.PathLike[str] | None,
    scheme: MappingScheme | str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    *,
    system_xml: str | os.PathLike[str] | None = None,
    nonbonded: Any | None = None,
    pair_potential: PairPotential | None = None,
    units: TrajectoryUnits | str | None = None,
    frame_interval: float | None = None,
    cg_cutoff: float,
    stride: int = 1,
    progress: bool = False,
    trajectory_format: str | None = None,
    provenance: dict[str, Any] | None = None,
) -> MapResult:
    t0 = _time.perf_counter()
    stride = int(stride)
    if stride < 1:
        raise MappingError(f"stride must be >= 1, got {stride}")
    if Path(out_path).is_dir():  # found now, not after mapping every frame
        raise MappingError(
            f"{out_path}: is a directory; the output must be a file path, e.g. {Path(out_path)}"
            "/cg.h5md"
        )
    opened = _open_input(
        trajectory,
        topology,
        scheme,
        system_xml=system_xml,
        nonbonded=nonbonded,
        pair_potential=pair_potential,
        units=units,
        frame_interval=frame_interval,
        trajectory_format=trajectory_format,
    )
    traj, top, xml, u = opened.traj, opened.top, opened.xml, opened.universe
    cg, scheme_name, nonbonded = opened.scheme, opened.scheme_name, opened.nonbonded
    n_atoms = int(u.atoms.n_atoms)
    mapper = Mapper(cg, nonbonded, cg_cutoff)

    try:
        frames = u.trajectory[::stride]
        n_frames = len(frames)
        ts0 = u.trajectory[0] if n_frames else None
    except Exception as exc:
        raise MappingError(
            f"{traj}: cannot read its first frame ({_err(exc)}); the file is truncated or "
            "corrupt, regenerate it"
        ) from None
    if n_frames == 0 or ts0 is None:
        raise MappingError(f"{traj}: has no frames to map")
    has_vel, has_frc = bool(ts0.has_velocities), bool(ts0.has_forces)
    notes: list[str] = []
    partial = _partial_last_frame(u, traj)
    if partial:
        notes.append(
            f"{traj}: ends with {partial} bytes of an incomplete frame (the file is truncated, "
            f"e.g. a killed run); only its {len(u.trajectory)} complete frames are mapped"
        )
    if not has_frc:
        if nonbonded is not None:
            notes.append(
                f"{traj}: has no forces; the CG file {out_path} gets no bead forces, so force "
                'matching (estimate.potential = "fm") and the Green-Kubo time-scale check will '
                "not be possible from it (pair forces for Green-Kubo are still computed from the "
                "positions)"
            )
        else:
            notes.append(
                f"{traj}: has no forces; the CG file {out_path} gets no bead forces, so force "
                "matching and Green-Kubo will not be possible from it"
            )
    if not has_vel:
        notes.append(
            f"{traj}: has no velocities; the CG file {out_path} gets no bead velocities, so "
            "the velocity autocorrelation (VACF) and the Green-Kubo time-scale check (force "
            "against momentum relaxation) will not be possible from it; diffusion still comes "
            "from the positions (MSD)"
        )
    if nonbonded is None:
        notes.append(
            f"no System XML or pair potential (trajectory.system, trajectory.pair_potential) "
            f"given: the CG file {out_path} gets no pair forces, so Green-Kubo friction will "
            "not be possible from it"
        )
    for note in notes:
        warnings.warn(note, MappingWarning, stacklevel=3)

    store = ["position"] + (["velocity"] if has_vel else []) + (["force"] if has_frc else [])
    prov = {
        "stage": "map",
        "trajectory": str(traj),
        "topology": None if top is None else str(top),
        "system_xml": None if xml is None else str(xml),
        "scheme": scheme_name,
        "cg_cutoff": mapper.cg_cutoff,
        "stride": stride,
        "n_atoms": n_atoms,
        "units": opened.units,
        "nonbonded": None
        if nonbonded is None
        else {"kind": nonbonded.kind, "cutoff": nonbonded.cutoff, "shifted": nonbonded.shifted},
        **(provenance or {}),
    }
    box0 = _box(ts0, traj, opened.length)
    n_pairs = 0
    writer = H5MDWriter(
        out_path,
        n_particles=cg.n_beads,
        box=box0,
        group="trajectory",
        species=cg.bead_type,
        masses=cg.bead_masses,
        species_names=cg.bead_type_names,
        store=store,
        provenance=prov,
    )
    with writer:
        writer.write_extra("mapping/bead_of_atom", cg.bead_of_atom)
        writer.write_extra("mapping/molecule_of_bead", cg.molecule_of_bead)
        iterator: Any = frames
        if progress:
            from tqdm import tqdm

            iterator = tqdm(frames, total=n_frames, desc="map", unit="frame")
        last_step: int | None = None
        mapped = 0
        for ts in _frames_or_error(iterator, traj):
            mapped += 1
            step = int(ts.data.get("step", ts.frame))
            if last_step is not None and step <= last_step:
                raise MappingError(
                    f"{traj}: frame {ts.frame} has step {step} after step {last_step}; steps "
                    "must increase (concatenated or restarted runs: map the parts separately)"
                )
            last_step = step
            box = _box(ts, traj, opened.length)
            pos = ts.positions.astype(np.float64) * opened.length
            vel = _element(ts, "velocities", traj) * opened.velocity if has_vel else None
            frc = _element(ts, "forces", traj) * opened.force if has_frc else None
            try:
                cgf = mapper.map_frame(pos, box, vel, frc)
            except MappingError as exc:  # broken data of this frame (NaN, a bad box, ...)
                raise MappingError(f"{traj}: frame {ts.frame}: {exc}") from None
            t = opened.times(ts)
            writer.append(step, t, cgf.positions, cgf.velocities, cgf.forces, box=cgf.box)
            if cgf.pair_force is not None:
                writer.append_pair_forces(
                    step, t, cgf.pair_index, cgf.pair_force, cgf.pair_distance
                )
                n_pairs += cgf.n_pairs
    if mapped < n_frames:  # the reader stopped early: a truncated file MDAnalysis half-indexed
        note = (
            f"{traj}: only {mapped} of its {n_frames} frames could be read (the file is "
            f"truncated, e.g. a killed run); {writer.path} holds those {mapped}"
        )
        warnings.warn(note, MappingWarning, stacklevel=3)
        notes.append(note)
        n_frames = mapped
    return MapResult(
        path=writer.path,
        n_frames=n_frames,
        n_atoms=n_atoms,
        n_beads=cg.n_beads,
        has_velocities=has_vel,
        has_forces=has_frc,
        has_pair_forces=nonbonded is not None,
        n_pairs=n_pairs,
        warnings=tuple(notes),
        seconds=_time.perf_counter() - t0,
    )


def _partial_last_frame(u: Any, traj: Path) -> int:
    """Bytes after the last complete frame of a fixed-frame-size file (DCD), else 0."""
    f = getattr(u.trajectory, "_file", None)
    sizes = [getattr(f, name, None) for name in ("_header_size", "_firstframesize", "_framesize")]
    if f is None or not all(isinstance(x, int) and x > 0 for x in sizes):
        return 0
    header, first, frame = sizes
    n = len(u.trajectory)
    try:
        size = traj.stat().st_size
    except OSError:
        return 0
    expected = header + (first + (n - 1) * frame if n else 0)
    return max(size - expected, 0)


def _frames_or_error(frames: Any, traj: Path) -> Iterator[Any]:
    """The time steps of ``frames``; a frame MDAnalysis cannot read is a MappingError."""
    it = iter(frames)
    k = 0
    while True:
        try:
            ts = next(it)
        except StopIteration:
            return
        except Exception as exc:
            raise MappingError(
                f"{traj}: cannot read mapped frame {k} ({_err(exc)}); the file is truncated or "
                "corrupt, regenerate it (or map the frames before it with a smaller file)"
            ) from None
        k += 1
        yield ts


def _scheme_file_atoms(path: Path) -> int | None:
    """The atom count a scheme file implies (n_atoms, its masses, or its largest atom index),
    or None if unreadable; only a fallback for trajectories that do not tell their atom count."""
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if "n_atoms" in data:
            return int(data["n_atoms"])
        if "masses" in data:
            return len(data["masses"])
        return 1 + max(int(a) for g in data["beads"] for a in g)
    except Exception:
        return None


def _box(ts: Any, traj: Path, length: float) -> np.ndarray:
    dims = ts.dimensions
    if dims is None:
        raise MappingError(f"{traj}: frame {ts.frame} has no periodic box; the mapper needs one")
    dims = np.asarray(dims, dtype=np.float64)
    if np.any(np.abs(dims[3:] - 90.0) > 1e-3):
        raise MappingError(
            f"{traj}: frame {ts.frame} has a triclinic box (angles {dims[3:].tolist()}); the "
            "mapper supports orthorhombic boxes only"
        )
    edges = dims[:3] * length
    if not np.all(np.isfinite(edges)) or np.any(edges <= 0):
        raise MappingError(
            f"{traj}: frame {ts.frame} has box edges {edges.tolist()} nm; they must be positive "
            "and finite (a corrupt file or a broken run)"
        )
    return edges


def _element(ts: Any, name: str, traj: Path) -> np.ndarray:
    try:
        return np.asarray(getattr(ts, name), dtype=np.float64)
    except Exception as exc:
        raise MappingError(
            f"{traj}: frame {ts.frame} has no {name} although the first frame has them"
        ) from exc
