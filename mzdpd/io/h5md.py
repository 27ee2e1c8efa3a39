"""H5MD 1.1 trajectories: an atomic writer and a reader (docs/design.md §2).

Layout written by :class:`H5MDWriter` (units of :mod:`mzdpd.units`: nm, ps, amu, kJ/mol)::

    h5md/                    attrs version=[1, 1]; author/ and creator/ with name (and version)
    particles/<group>/
        box/                 attrs dimension=3, boundary=["periodic"]*3
            edges/           time-dependent: step (T,) int64, time (T,) ps, value (T, 3) nm
        position/            step, time (hard links to box/edges/), value (T, N, 3) nm
        velocity/            ... value (T, N, 3) nm ps-1
        force/               ... value (T, N, 3) kJ mol-1 nm-1
        species              (N,) int, attr ``names`` (species names) if given
        mass                 (N,) amu
    observables/<name>/      step (T,), time (T,) ps, value (T, ...) with a ``unit`` attribute
    parameters/mzdpd         group, attrs version (mzdpd) and provenance (JSON string)
    pair_forces/             CG bead-pair forces F_IJ (docs/design.md §4), written by
                             :meth:`H5MDWriter.append_pair_forces`, read by
                             :func:`read_pair_forces`; frames in increasing step:
        step                 (T,) int64
        time                 (T,) ps
        offset               (T + 1,) int64: frame t's pairs are rows offset[t]:offset[t + 1]
        pairs                (P_total, 2) int32 (int64 beyond 2^31 particles): bead indices I < J
        value                (P_total, 3) kJ mol-1 nm-1: the force on I from J
        distance             (P_total,) nm: |R_IJ| (minimum image)
    <extra paths>            fixed datasets of :meth:`H5MDWriter.write_extra` (e.g. ``rdf/g``)

Reading with MDAnalysis (checked with 2.11, :mod:`MDAnalysis.coordinates.H5MD`):

* ``mda.Universe(path)`` builds a minimal topology (N atoms, no names) only for a ``.h5md``
  file whose group is named ``trajectory`` (MDAnalysis hard-codes ``particles/trajectory`` in
  ``parse_n_atoms``). For any group name or file suffix, pass the atom count and format::

      u = mda.Universe(path, n_atoms=n, topology_format="MINIMAL", format="H5MD")

  or ``mda.Universe.empty(n, trajectory=True)`` and ``u.load_new(path, format="H5MD")``.
  :func:`open_universe` does this for you.
* MDAnalysis reads the *first* group under ``particles`` (alphabetical order) only.
* With the default ``convert_units=True`` positions and box come in Å, velocities in Å/ps and
  forces in kJ/(mol Å); ``convert_units=False`` gives the stored nm values.
* ``pair_forces/`` is a top-level group of its own, which MDAnalysis ignores: a frame holds a
  varying number of pairs, which ``observables/`` (one fixed-shape row per frame) cannot hold.
* Every ``observables/<name>`` is read into ``ts.data[name]`` indexed by the *trajectory frame*,
  so an observable must have one row per trajectory frame, or MDAnalysis fails on later frames.
  Extra datasets therefore never go under ``observables/``.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np

from mzdpd import __version__, units
from mzdpd.errors import one_line
from mzdpd.io.atomic import AtomicOutput, abandon_h5, dumps_json
from mzdpd.io.errors import H5MDError, hdf5_problem

__all__ = [
    "MOLECULE_DATASET",
    "CGFrames",
    "H5MDTrajectory",
    "H5MDWriter",
    "PairForceFrame",
    "PairForceSeries",
    "check_input_file",
    "open_cg_frames",
    "open_h5md",
    "open_universe",
    "read_extra",
    "read_h5md",
    "read_observable",
    "read_pair_forces",
]

_ELEMENTS = ("position", "velocity", "force")
_UNITS = {"position": units.LENGTH, "velocity": units.VELOCITY, "force": units.FORCE}
_RESERVED = ("h5md", "particles", "observables", "parameters")
_PAIRS = "pair_forces"
_PAIR_CHUNK = 16384  # rows per chunk of the flat pair arrays


def _why(exc: BaseException) -> str:
    """What h5py said, on one line and cut short."""
    return one_line(exc, collapse=True)[:200]


def _finite(file: Path, what: str, array: np.ndarray) -> None:
    """Raise :class:`H5MDError` if a floating ``array`` holds NaN or an infinity."""
    if np.issubdtype(array.dtype, np.inexact) and not np.all(np.isfinite(array)):
        bad = int(array.size - np.count_nonzero(np.isfinite(array)))
        raise H5MDError(
            f"{file}: refusing to write {what}: {bad} of {array.size} values are NaN or "
            "infinite; fix the data (e.g. a blown-up simulation) before writing it"
        )


def _as_float(name: str, array: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``array`` as float32 (if given so) or float64, checked against ``shape``."""
    a = np.asarray(array)
    if a.dtype != np.float32:
        a = a.astype(np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


#: Frames are kept in memory and written in blocks: one resize and one write per dataset per
#: block instead of per frame (a per-frame write costs ~0.2 ms per dataset in h5py).
_FLUSH_FRAMES = 64
_FLUSH_BYTES = 16 * 2**20


class _Pending:
    """Rows (or blocks of rows) waiting to be appended to one resizable dataset."""

    def __init__(self, ds: h5py.Dataset):
        self.ds = ds
        self.dtype = ds.dtype  # h5py property lookups cost microseconds each: keep it
        self.blocks: list[np.ndarray] = []

    def flush(self) -> None:
        if not self.blocks:
            return
        data = np.concatenate(self.blocks, axis=0)
        n = self.ds.shape[0]
        self.ds.resize(n + data.shape[0], axis=0)
        self.ds[n:] = data
        self.blocks.clear()


def _series(parent: h5py.Group, name: str, shape: tuple[int, ...], dtype: Any, **kw: Any):
    """A resizable dataset of rows of ``shape``; chunked by frame."""
    chunks = (1, *shape) if shape else (1024,)
    return parent.create_dataset(
        name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype, chunks=chunks, **kw
    )


class H5MDWriter:
    """Write an H5MD 1.1 trajectory of one particle group, atomically.

    The file is written under a temporary name next to ``path`` and renamed onto ``path`` by
    :meth:`close` (or on normal exit of a ``with`` block); :meth:`abort` (or an exception in the
    ``with`` block) deletes it, leaving any older file at ``path`` untouched.

    Parameters
    ----------
    path
        Final file name (``.h5md`` lets ``MDAnalysis`` guess the format).
    n_particles
        Number of particles N.
    box
        Orthorhombic box edge lengths (3,) in nm, used for frames appended without a box.
    group
        Name of the particle group under ``particles/``.
    species, masses, species_names
        Per-particle species indices (N,) int, masses (N,) in amu and the species names.
    store
        Time-dependent elements to write; must include ``"position"``.
    provenance
        JSON-serialisable dict stored in ``parameters/mzdpd`` (with the mzdpd version).
    author
        ``h5md/author`` name.
    compression
        ``None`` or ``"gzip"`` for the particle datasets.
    connectivity
        Bonds by bond-type name: (M, 2) particle indices each, written as the H5MD
        connectivity module's ``connectivity/<name>`` datasets (``particles_group`` attribute
        naming ``group``); read back with :func:`read_connectivity`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        n_particles: int,
        box: Sequence[float] | np.ndarray,
        group: str = "all",
        species: np.ndarray | None = None,
        masses: np.ndarray | None = None,
        species_names: Sequence[str] | None = None,
        store: Sequence[str] = _ELEMENTS,
        provenance: Mapping[str, Any] | None = None,
        author: str = "mzdpd",
        compression: str | None = None,
        connectivity: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        self.path = Path(os.path.abspath(path))
        if int(n_particles) < 1:
            raise ValueError(f"n_particles must be at least 1, got {n_particles}")
        self.n_particles = n = int(n_particles)
        self.store = tuple(store)
        if "position" not in self.store or not set(self.store) <= set(_ELEMENTS):
            raise ValueError(f"store must include 'position' and only {_ELEMENTS}, got {store}")
        if compression not in (None, "gzip"):
            raise ValueError(f"compression must be None or 'gzip', got {compression!r}")
        if not group or "/" in group:
            raise ValueError(f"group must be a non-empty name without '/', got {group!r}")
        self._box = self._check_box(box)
        prov_json = dumps_json(dict(provenance or {}), indent=None)
        arrays: dict[str, np.ndarray] = {}
        if species is not None:
            arrays["species"] = np.asarray(species)
            if arrays["species"].shape != (n,) or arrays["species"].dtype.kind not in "iu":
                raise ValueError(f"species must be an int array of shape ({n},)")
        if masses is not None:
            arrays["mass"] = _as_float("masses", masses, (n,)).astype(np.float64)
            _finite(self.path, "masses", arrays["mass"])
        if species_names is not None and species is None:
            raise ValueError("species_names needs species (the per-particle indices)")
        bonds: dict[str, np.ndarray] = {}
        for name, pairs in (connectivity or {}).items():
            pairs = np.asarray(pairs)
            if not name or "/" in name:
                raise ValueError(f"connectivity name must be non-empty without '/', got {name!r}")
            if pairs.ndim != 2 or pairs.shape[1] != 2 or pairs.dtype.kind not in "iu":
                raise ValueError(f"connectivity {name!r} must be an (M, 2) int array")
            if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
                raise ValueError(f"connectivity {name!r} names particles outside 0..{n - 1}")
            bonds[str(name)] = pairs.astype(np.int64)
        self._out = AtomicOutput(self.path)
        self._compression = compression
        self._last_step: dict[str, int] = {}
        self._pending: dict[str, _Pending] = {}
        self._pair_datasets: dict[str, h5py.Dataset] | None = None
        self._pending_frames = 0
        self._pending_bytes = 0
        self._pair_rows = 0
        try:
            self._file = h5py.File(self._out.tmp, "w")
            f = self._file
            h5 = f.create_group("h5md")
            h5.attrs["version"] = np.array([1, 1], dtype=np.int32)
            h5.create_group("author").attrs["name"] = author
            creator = h5.create_group("creator")
            creator.attrs["name"] = "mzdpd"
            creator.attrs["version"] = __version__
            params = f.create_group("parameters/mzdpd")
            params.attrs["version"] = __version__
            params.attrs["provenance"] = prov_json
            self._group = g = f.create_group(f"particles/{group}")
            self._group_path = f"/particles/{group}"
            box_group = g.create_group("box")
            box_group.attrs["dimension"] = 3
            box_group.attrs["boundary"] = ["periodic"] * 3
            edges = box_group.create_group("edges")
            self._step = _series(edges, "step", (), np.int64)
            self._time = _series(edges, "time", (), np.float64)
            self._time.attrs["unit"] = units.TIME
            self._edges = _series(edges, "value", (3,), np.float64)
            self._edges.attrs["unit"] = units.LENGTH
            for name, array in arrays.items():
                g[name] = array
            if "mass" in arrays:
                g["mass"].attrs["unit"] = units.MASS
            if species_names is not None:
                g["species"].attrs["names"] = [str(s) for s in species_names]
            for name, pairs in bonds.items():
                f[f"connectivity/{name}"] = pairs
                f[f"connectivity/{name}"].attrs["particles_group"] = g.ref
        except BaseException:
            self.abort()
            raise
        self._values: dict[str, h5py.Dataset] = {}

    def _check_box(self, box: Any) -> np.ndarray:
        b = _as_float("box", box, (3,)).astype(np.float64)
        _finite(self.path, "box", b)
        if np.any(b <= 0):
            raise ValueError(f"box edges must be positive (nm), got {b.tolist()}")
        return b

    def append(
        self,
        step: int,
        time: float,
        position: np.ndarray,
        velocity: np.ndarray | None = None,
        force: np.ndarray | None = None,
        box: np.ndarray | None = None,
    ) -> None:
        """Append one frame: integration ``step``, ``time`` in ps, arrays (N, 3) in nm,
        nm/ps and kJ/(mol nm), ``box`` (3,) in nm (default: the previous box).

        Nothing is written if any check fails: ``ValueError`` for a wrong shape, a missing or
        unexpected element or a non-increasing step; :class:`H5MDError` for NaN/inf data.
        """
        shape = (self.n_particles, 3)
        given = {"position": position, "velocity": velocity, "force": force}
        frame: dict[str, np.ndarray] = {}
        for name, value in given.items():
            if (value is None) == (name in self.store):
                need = "is required" if value is None else "was given but is not"
                raise ValueError(f"{name} {need} in store={self.store} of {self.path}")
            if value is not None:
                frame[name] = _as_float(name, value, shape)
                _finite(self.path, f"{name} at step {step}", frame[name])
        b = self._box if box is None else self._check_box(box)
        step = self._check_step("particles", step, time)
        for name, value in frame.items():
            if name not in self._values:
                sub = self._group.create_group(name)
                ds = _series(sub, "value", shape, value.dtype, compression=self._compression)
                ds.attrs["unit"] = _UNITS[name]
                sub["step"], sub["time"] = self._step, self._time
                self._values[name] = ds
            self._push(self._values[name], value, key=f"{self._group_path}/{name}/value")
        # paths given: an h5py name lookup costs ~15 us a row, on every MD frame
        edges = f"{self._group_path}/box/edges"
        self._push(self._edges, b, key=f"{edges}/value")
        self._push(self._step, step, key=f"{edges}/step")
        self._push(self._time, float(time), key=f"{edges}/time")
        self._box = b
        self._frame_done()

    # ---- buffered appends ------------------------------------------------------------------
    def _push(
        self, ds: h5py.Dataset, row: Any, *, block: bool = False, key: str | None = None
    ) -> None:
        """Queue one row (or, with ``block``, a block of rows) for ``ds``; copies the data.
        ``key`` is the dataset's path if the caller knows it (saves an h5py lookup per row)."""
        key = ds.name if key is None else key
        pending = self._pending.get(key)
        if pending is None:
            pending = self._pending[key] = _Pending(ds)
        a = np.array(row, dtype=pending.dtype)
        pending.blocks.append(a if block else a[None])
        self._pending_bytes += a.nbytes

    def _frame_done(self) -> None:
        self._pending_frames += 1
        if self._pending_frames >= _FLUSH_FRAMES or self._pending_bytes >= _FLUSH_BYTES:
            self._flush()

    def _flush(self) -> None:
        for pending in self._pending.values():
            pending.flush()
        self._pending_frames = 0
        self._pending_bytes = 0

    def _check_step(self, key: str, step: int, time: float) -> int:
        step = int(step)
        if key in self._last_step and step <= self._last_step[key]:
            raise ValueError(f"{key} steps must increase: step {step} after {self._last_step[key]}")
        _finite(self.path, f"time at step {step}", np.asarray(float(time)))
        self._last_step[key] = step
        return step

    def write_observable(
        self, name: str, step: int, time: float, value: Any, unit: str | None
    ) -> None:
        """Append ``value`` (scalar or array of fixed shape) at ``step``, ``time`` (ps) to the
        time series ``observables/<name>``; ``unit`` is an H5MD unit string or None.

        To stay readable by MDAnalysis, write one row per trajectory frame.
        """
        v = np.asarray(value)
        if v.dtype.kind not in "biuf":
            raise ValueError(f"observable {name} must be numeric, got dtype {v.dtype}")
        _finite(self.path, f"observable {name} at step {step}", v)
        obs = self._file.require_group("observables")
        if name in obs and (v.shape != obs[name]["value"].shape[1:]):
            raise ValueError(
                f"observable {name} must have shape {obs[name]['value'].shape[1:]}, got {v.shape}"
            )
        step = self._check_step(f"observables/{name}", step, time)
        if name not in obs:
            sub = obs.create_group(name)
            _series(sub, "step", (), np.int64)
            _series(sub, "time", (), np.float64).attrs["unit"] = units.TIME
            ds = _series(sub, "value", v.shape, v.dtype)
            if unit is not None:
                ds.attrs["unit"] = unit
        sub = obs[name]
        self._push(sub["value"], v)
        self._push(sub["step"], step)
        self._push(sub["time"], float(time))
        self._frame_done()

    def append_pair_forces(
        self,
        step: int,
        time: float,
        pairs: np.ndarray,
        values: np.ndarray,
        distances: np.ndarray,
    ) -> None:
        """Append one frame of bead-pair forces to ``pair_forces/`` (layout in the module doc).

        ``pairs`` (P, 2) ints I < J (particle indices of this file), ``values`` (P, 3) force on
        I from J in kJ/(mol nm), ``distances`` (P,) nm; P may be 0. Frames must come in
        increasing ``step`` (independently of :meth:`append`).

        Nothing is written if any check fails: ``ValueError`` for a wrong shape or pair index or
        a non-increasing step; :class:`H5MDError` for NaN/inf values or distances.
        """
        p = np.asarray(pairs)
        if p.size == 0:
            p = p.reshape(0, 2).astype(np.int64)
        if p.ndim != 2 or p.shape[1] != 2 or p.dtype.kind not in "iu":
            raise ValueError(f"pairs must be a (P, 2) int array, got shape {p.shape} {p.dtype}")
        n_pairs = p.shape[0]
        v = _as_float("pair force values", values, (n_pairs, 3))
        d = _as_float("pair distances", distances, (n_pairs,))
        _finite(self.path, f"pair forces at step {step}", v)
        _finite(self.path, f"pair distances at step {step}", d)
        if n_pairs:
            if p.min() < 0 or p.max() >= self.n_particles:
                raise ValueError(
                    f"pairs must index particles 0..{self.n_particles - 1} of {self.path}"
                )
            if np.any(p[:, 0] >= p[:, 1]):
                raise ValueError("pairs must be ordered I < J (force on I from J)")
            if np.any(d < 0):
                raise ValueError("pair distances must be >= 0 (nm)")
        step = self._check_step(_PAIRS, step, time)
        if self._pair_datasets is None and _PAIRS not in self._file:
            g = self._file.create_group(_PAIRS)
            _series(g, "step", (), np.int64)
            _series(g, "time", (), np.float64).attrs["unit"] = units.TIME
            offset = _series(g, "offset", (), np.int64)
            self._push(offset, 0)
            self._pair_rows = 0
            index_type = np.int32 if self.n_particles < 2**31 else np.int64
            kw = {"compression": self._compression}
            g.create_dataset(
                "pairs",
                (0, 2),
                maxshape=(None, 2),
                dtype=index_type,
                chunks=(_PAIR_CHUNK, 2),
                **kw,
            )
            g.create_dataset(
                "value",
                (0, 3),
                maxshape=(None, 3),
                dtype=v.dtype,
                chunks=(_PAIR_CHUNK, 3),
                **kw,
            ).attrs["unit"] = units.FORCE
            g.create_dataset(
                "distance",
                (0,),
                maxshape=(None,),
                dtype=d.dtype,
                chunks=(_PAIR_CHUNK,),
                **kw,
            ).attrs["unit"] = units.LENGTH
        if self._pair_datasets is None:  # one lookup per file, not per frame
            g = self._file[_PAIRS]
            self._pair_datasets = {name: g[name] for name in g}
        ds = self._pair_datasets
        for name, data in (("pairs", p), ("value", v), ("distance", d)):
            self._push(ds[name], data, block=True, key=f"/{_PAIRS}/{name}")
        self._pair_rows += n_pairs
        self._push(ds["offset"], self._pair_rows, key=f"/{_PAIRS}/offset")
        self._push(ds["step"], step, key=f"/{_PAIRS}/step")
        self._push(ds["time"], float(time), key=f"/{_PAIRS}/time")
        self._frame_done()

    def write_extra(
        self,
        path_in_file: str,
        array: Any,
        unit: str | None = None,
        attrs: Mapping[str, Any] | None = None,
    ) -> None:
        """Write a fixed dataset (e.g. ``rdf/g``, ``pairs/force``) with a ``unit`` attribute.

        The path must be outside ``h5md``, ``particles``, ``observables`` and ``parameters``.
        """
        top = path_in_file.strip("/").split("/")[0]
        if top in _RESERVED or not top:
            raise ValueError(
                f"extra dataset {path_in_file!r} must not be under {_RESERVED}; "
                "use a group of its own, e.g. 'rdf/g'"
            )
        a = np.asarray(array)
        _finite(self.path, f"extra dataset {path_in_file}", a)
        ds = self._file.create_dataset(path_in_file, data=a)
        if unit is not None:
            ds.attrs["unit"] = unit
        for key, value in (attrs or {}).items():
            ds.attrs[key] = value

    def close(self) -> None:
        """Flush, close and move the file onto :attr:`path`."""
        if self._out.finished:
            return
        if "position" not in self._values:
            self.abort()
            raise H5MDError(
                f"{self.path}: no frame was appended, so nothing was written; "
                "append at least one frame before closing"
            )
        try:
            self._flush()
            self._file.flush()
            self._file.close()
        except BaseException:
            self.abort()
            raise
        self._out.commit()

    def abort(self) -> None:
        """Close and delete the temporary file; an older file at :attr:`path` stays. The file
        is abandoned (:func:`mzdpd.io.atomic.abandon_h5`), not closed: after a failed write (a
        full disk) HDF5's close fails too and leaves the library crashing the interpreter at
        exit, after the run's error."""
        file = getattr(self, "_file", None)
        if file is not None:
            abandon_h5(file)
        self._out.discard()

    def __enter__(self) -> H5MDWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@dataclass(frozen=True, eq=False)
class H5MDTrajectory:
    """Frames of one particle group: step (T,) int64, time (T,) ps, box (T, 3) nm, position
    (T, N, 3) nm, velocity nm/ps and force kJ/(mol nm) (or None), species (N,), masses (N,) amu,
    species_names, ``units`` by element name and ``provenance`` (with ``mzdpd_version``)."""

    step: np.ndarray
    time: np.ndarray
    box: np.ndarray
    position: np.ndarray
    velocity: np.ndarray | None
    force: np.ndarray | None
    species: np.ndarray | None
    masses: np.ndarray | None
    species_names: list[str] | None
    units: dict[str, str]
    provenance: dict[str, Any]

    @property
    def n_frames(self) -> int:
        return int(self.step.shape[0])


def check_input_file(path: str | os.PathLike[str], what: str, error: type[Exception]) -> Path:
    """``path`` as a Path if it is a non-empty regular file, else ``error`` naming it.

    ``what`` names the file's role in the message ("H5MD file", "topology file", ...).
    """
    p = Path(path)
    a = "an" if what[:1] in "aeiouAEFHILMNORSX" else "a"  # an H5MD, an RDF, a topology
    if p.is_dir():
        raise error(f"{p}: is a directory, not {a} {what}; give the path of the file itself")
    if not p.exists():
        raise error(
            f"{p}: no such file; check the path of the {what} or run the stage that writes it"
        )
    if not p.is_file():
        raise error(f"{p}: not a regular file; give the path of {a} {what}")
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    if size == 0:
        raise error(f"{p}: is empty (0 bytes), not {a} {what}; regenerate it or check the path")
    return p


def open_h5md(path: str | os.PathLike[str]) -> h5py.File:
    """An H5MD file opened read-only, or :class:`H5MDError` saying why it cannot be: missing,
    a directory, empty, not HDF5, truncated, or HDF5 without the ``/h5md`` group."""
    p = check_input_file(path, "H5MD file", H5MDError)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        problem = hdf5_problem(p, exc)
        if problem.startswith("not an HDF5"):
            raise H5MDError(
                f"{p}: {problem}; pass an H5MD trajectory (written by mzdpd or another H5MD writer)"
            ) from None
        raise H5MDError(f"{p}: {problem}; regenerate the file") from None
    try:
        is_h5md = "h5md" in f
    except _READ_ERRORS as exc:  # corrupt metadata: h5py raises RuntimeError, OSError...
        f.close()
        raise H5MDError(f"{p}: corrupt HDF5 metadata ({_why(exc)}); regenerate the file") from None
    if not is_h5md:
        f.close()
        raise H5MDError(
            f"{p}: has no /h5md group, so it is not an H5MD file (an HDF5 file of another kind); "
            "pass an H5MD trajectory (written by mzdpd or another H5MD writer)"
        )
    return f


_open = open_h5md

#: What h5py raises on a corrupt or malformed file (RuntimeError for damaged metadata).
_READ_ERRORS = (OSError, KeyError, RuntimeError, ValueError, TypeError, IndexError, AttributeError)


@contextlib.contextmanager
def _reading(p: Path, what: str) -> Iterator[h5py.File]:
    """``open_h5md(p)``; any h5py failure inside the block becomes one :class:`H5MDError`."""
    try:
        with _open(p) as f:
            yield f
    except (H5MDError, _FrameSelectionError):
        raise
    except _READ_ERRORS as exc:
        raise H5MDError(
            f"{p}: cannot read {what} ({_why(exc)}); the file is corrupt or malformed, "
            "regenerate it"
        ) from None


def _unit(ds: h5py.Dataset | h5py.Group) -> str | None:
    u = ds.attrs.get("unit")
    return u.decode() if isinstance(u, bytes) else (None if u is None else str(u))


class _FrameSelectionError(ValueError):
    """``frames`` does not select frames of the file (a caller's error, not the file's)."""


def _frames(n: int, frames: Any) -> np.ndarray:
    if isinstance(frames, list | tuple):
        frames = np.asarray(frames, dtype=np.int64)
    try:
        return np.atleast_1d(np.arange(n)[slice(None) if frames is None else frames])
    except IndexError as exc:
        raise _FrameSelectionError(f"frames {frames!r} out of range for {n} frames") from exc


def _take(ds: h5py.Dataset, idx: np.ndarray) -> np.ndarray:
    uniq, inverse = np.unique(idx, return_inverse=True)
    if uniq.size == 0:
        return ds[0:0]
    if uniq[-1] - uniq[0] + 1 == uniq.size:
        return ds[int(uniq[0]) : int(uniq[-1]) + 1][inverse]
    return ds[uniq][inverse]


def read_h5md(
    path: str | os.PathLike[str], group: str | None = "all", frames: Any = None
) -> H5MDTrajectory:
    """Read particle group ``group`` of an H5MD file (units as stored, see ``units``);
    ``group=None`` reads the first group (in the order MDAnalysis reads them).

    ``frames`` selects frames like a NumPy index (int, slice, or array of ints).

    Raises
    ------
    H5MDError
        For a missing, non-HDF5, truncated or non-H5MD file, a missing group or element.
    """
    p = Path(path)
    with _reading(p, f"particles/{group or '<first group>'}") as f:
        try:
            if group is None:
                particles = f.get("particles")
                groups = sorted(particles) if isinstance(particles, h5py.Group) else []
                if not groups:
                    raise H5MDError(f"{p}: has no particles/<group>, so it holds no trajectory")
                group = groups[0]
            if f"particles/{group}" not in f:
                have = sorted(f["particles"]) if "particles" in f else []
                raise H5MDError(
                    f"{p}: no particle group particles/{group} (groups: {have}); "
                    "pass group= one of those"
                )
            g = f[f"particles/{group}"]
            if "position/value" not in g:
                raise H5MDError(f"{p}: particles/{group} has no position; not a trajectory")
            pos = g["position/value"]
            where = f"particles/{group}"
            if not isinstance(pos, h5py.Dataset) or pos.ndim != 3 or pos.shape[2] != 3:
                shape = getattr(pos, "shape", None)
                raise H5MDError(
                    f"{p}: {where}/position/value has shape {shape}, not (frames, particles, 3); "
                    "the file is malformed, regenerate it"
                )
            for name in _ELEMENTS[1:]:
                if name in g and g[f"{name}/value"].shape != pos.shape:
                    raise H5MDError(
                        f"{p}: {where}/{name}/value has shape {g[f'{name}/value'].shape} but "
                        f"position/value has {pos.shape} (frames, particles, 3); the file is "
                        "truncated or malformed, regenerate it"
                    )
            for name in ("step", "time"):
                shape = g[f"position/{name}"].shape
                if shape == ():
                    raise H5MDError(
                        f"{p}: {where}/position/{name} is a fixed interval (a scalar, allowed by "
                        "H5MD), which mzdpd does not read; write one step and time per frame"
                    )
                if shape[:1] != pos.shape[:1]:
                    raise H5MDError(
                        f"{p}: {where}/position/{name} has {shape[0]} entries for "
                        f"{pos.shape[0]} frames; the file is truncated or malformed, regenerate it"
                    )
            idx = _frames(pos.shape[0], frames)
            data = {name: _take(g[f"{name}/value"], idx) for name in _ELEMENTS if name in g}
            step = _take(g["position/step"], idx).astype(np.int64)
            time = _take(g["position/time"], idx).astype(np.float64)
            if "box/edges" not in g:
                raise H5MDError(f"{p}: particles/{group} has no box edges; need a periodic box")
            edges = g["box/edges"]
            if isinstance(edges, h5py.Group):
                box = _take(edges["value"], idx)
                edge_unit = _unit(edges["value"])
            else:
                box, edge_unit = np.broadcast_to(edges[()], (idx.size, 3)).copy(), _unit(edges)
            found = {name: _unit(g[f"{name}/value"]) for name in data}
            found |= {"time": _unit(g["position/time"]), "box": edge_unit}
            species = g["species"][()] if "species" in g else None
            names = None
            if species is not None and "names" in g["species"].attrs:
                names = [str(s) for s in g["species"].attrs["names"]]
            masses = g["mass"][()] if "mass" in g else None
            if masses is not None:
                found["mass"] = _unit(g["mass"])
            prov: dict[str, Any] = {}
            if "parameters/mzdpd" in f:
                attrs = f["parameters/mzdpd"].attrs
                prov = json.loads(attrs.get("provenance", "{}"))
                prov["mzdpd_version"] = str(attrs.get("version", ""))
        except _FrameSelectionError:
            raise
        except _READ_ERRORS as exc:
            raise H5MDError(
                f"{p}: cannot read particles/{group} ({_why(exc)}); the file is "
                "truncated or malformed, regenerate it"
            ) from None
    return H5MDTrajectory(
        step=step,
        time=time,
        box=np.asarray(box),
        position=data["position"],
        velocity=data.get("velocity"),
        force=data.get("force"),
        species=species,
        masses=masses,
        species_names=names,
        units={k: v for k, v in found.items() if v is not None},
        provenance=prov,
    )


# --------------------------------------------------------------------------------------------
# CG trajectories, frame by frame

#: Dataset of a CG file that holds each bead's molecule id (written by the offline mapper).
MOLECULE_DATASET = "mapping/molecule_of_bead"

#: :meth:`CGFrames.iter_frames` reads frames in chunks of about this many bytes.
_CG_CHUNK_BYTES = 32 * 2**20


@dataclass(frozen=True, eq=False)
class CGFrames:
    """What a reader of a CG H5MD file needs to know before streaming its frames
    (:func:`open_cg_frames`); :meth:`iter_frames` streams them in bounded memory."""

    path: Path
    group: str
    frames: np.ndarray  # selected frame indices
    box: np.ndarray  # (T_selected, 3) nm
    n_beads: int
    types: np.ndarray  # (N,) int64
    type_names: tuple[str, ...]
    molecule: np.ndarray | None  # (N,) int64 from mapping/molecule_of_bead
    has_force: bool

    def iter_frames(
        self, *, force: bool = False
    ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
        """Yield ``(position (N, 3) nm, box (3,) nm, force (N, 3) kJ mol⁻¹ nm⁻¹ or None)`` of
        the selected frames (the force if ``force`` and the file has one), reading
        ``_CG_CHUNK_BYTES``-sized chunks."""
        per_frame = self.n_beads * 3 * 8 * (3 if force else 2)  # read_h5md reads every element
        chunk = max(1, _CG_CHUNK_BYTES // max(per_frame, 1))
        for start in range(0, self.frames.size, chunk):
            sel = self.frames[start : start + chunk]
            traj = read_h5md(self.path, group=self.group, frames=sel)
            forces = traj.force if force else None
            for t in range(sel.size):
                yield (
                    np.asarray(traj.position[t], dtype=np.float64),
                    np.asarray(traj.box[t], dtype=np.float64),
                    forces if forces is None else np.asarray(forces[t], dtype=np.float64),
                )


def _attr_str(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def open_cg_frames(
    path: str | os.PathLike[str],
    group: str | None = None,
    frames: Any = None,
    *,
    error: type[Exception] = H5MDError,
    allow_empty: bool = False,
) -> CGFrames:
    """Inspect a CG H5MD file: particle group (``None``: the only one, or ``trajectory``),
    selected frames (like a NumPy index; ``None``: all), boxes, bead types and their names,
    molecule ids (:data:`MOLECULE_DATASET`), whether it holds forces. Every problem raises
    ``error`` (the caller's layer's error class) with one line naming the file, a selection
    of no frames too unless ``allow_empty``."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: no such file; check the path or run the stage that writes it")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise error(f"{p}: not a readable HDF5 file ({exc}); regenerate it") from None
    with f:
        groups = sorted(f["particles"]) if "particles" in f else []
        if group is None:
            if len(groups) == 1:
                group = groups[0]
            elif "trajectory" in groups:
                group = "trajectory"
            else:
                raise error(
                    f"{p}: particle groups {groups}; pass group= one of them (a CG trajectory "
                    "has one group)"
                )
        if group not in groups:
            raise error(f"{p}: no particle group {group!r} (groups: {groups})")
        g = f[f"particles/{group}"]
        if "position/value" not in g or "box/edges" not in g:
            raise error(f"{p}: particles/{group} has no position or box edges; not a CG trajectory")
        pos = g["position/value"]
        unit = pos.attrs.get("unit")
        if unit is not None and _attr_str(unit) != "nm":
            raise error(
                f"{p}: positions are in {_attr_str(unit)!r}, mzdpd reads nm; "
                "convert the file (mzdpd writes nm)"
            )
        n_total, n_beads = int(pos.shape[0]), int(pos.shape[1])
        try:
            idx = np.atleast_1d(np.arange(n_total)[slice(None) if frames is None else frames])
        except IndexError:
            raise error(f"{p}: frames {frames!r} out of range for its {n_total} frames") from None
        if idx.size == 0 and not allow_empty:
            raise error(f"{p}: frames {frames!r} selects no frame; select at least one")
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
                raise error(
                    f"{p}: particles/{group}/species has {n_types} types but {len(names)} names; "
                    "regenerate the file"
                )
        else:
            names = tuple(str(t) for t in range(n_types))
        molecule = None
        if MOLECULE_DATASET in f:
            molecule = np.asarray(f[MOLECULE_DATASET][()]).astype(np.int64)
            if molecule.shape != (n_beads,):
                raise error(
                    f"{p}: {MOLECULE_DATASET} has shape {molecule.shape}, the trajectory "
                    f"{n_beads} beads; regenerate the file"
                )
        has_force = "force/value" in g
        if has_force:
            unit = g["force/value"].attrs.get("unit")
            if unit is not None and _attr_str(unit) != "kJ mol-1 nm-1":
                raise error(
                    f"{p}: forces are in {_attr_str(unit)!r}, mzdpd reads "
                    "'kJ mol-1 nm-1'; convert the file (mzdpd writes kJ mol-1 nm-1)"
                )
    return CGFrames(p, group, idx, box, n_beads, types, names, molecule, has_force)


def read_observable(
    path: str | os.PathLike[str], name: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str | None]:
    """Return ``(step, time, value, unit)`` of ``observables/<name>`` (time in ps)."""
    p = Path(path)
    with _reading(p, f"observables/{name}") as f:
        key = f"observables/{name}"
        if f"{key}/value" not in f:
            have = sorted(f["observables"]) if "observables" in f else []
            raise H5MDError(f"{p}: no observable {name} (observables: {have}); check the name")
        try:
            g = f[key]
            return g["step"][()], g["time"][()], g["value"][()], _unit(g["value"])
        except _READ_ERRORS as exc:
            raise H5MDError(f"{p}: cannot read {key} ({_why(exc)}); regenerate the file") from None


def read_extra(path: str | os.PathLike[str], path_in_file: str) -> tuple[np.ndarray, str | None]:
    """Return ``(array, unit)`` of a dataset written by :meth:`H5MDWriter.write_extra`."""
    p = Path(path)
    with _reading(p, path_in_file) as f:
        if not isinstance(f.get(path_in_file), h5py.Dataset):
            raise H5MDError(f"{p}: no dataset {path_in_file}; check the name")
        try:
            return f[path_in_file][()], _unit(f[path_in_file])
        except _READ_ERRORS as exc:
            raise H5MDError(
                f"{p}: cannot read {path_in_file} ({_why(exc)}); regenerate it"
            ) from None


@dataclass(frozen=True, eq=False)
class PairForceFrame:
    """Bead-pair forces of one frame (the arguments of :meth:`H5MDWriter.append_pair_forces`):
    ``pairs`` (P, 2) int64 I < J, ``values`` (P, 3) force on I from J in kJ/(mol nm),
    ``distances`` (P,) nm."""

    step: int
    time: float
    pairs: np.ndarray
    values: np.ndarray
    distances: np.ndarray


@dataclass(frozen=True, eq=False)
class PairForceSeries:
    """Bead-pair forces of T frames in flat arrays (the ``pair_forces/`` layout).

    ``step`` (T,) int64, ``time`` (T,) ps, ``offset`` (T + 1,) int64 (frame t is rows
    ``offset[t]:offset[t + 1]``, starting at 0), ``pairs`` (P, 2) int64, ``values`` (P, 3)
    kJ/(mol nm) (dataset ``value``), ``distances`` (P,) nm (dataset ``distance``), ``units``
    by field name. Index or iterate it for :class:`PairForceFrame` objects.
    """

    step: np.ndarray
    time: np.ndarray
    offset: np.ndarray
    pairs: np.ndarray
    values: np.ndarray
    distances: np.ndarray
    units: dict[str, str]

    @property
    def n_frames(self) -> int:
        return int(self.step.shape[0])

    def __len__(self) -> int:
        return self.n_frames

    def frame(self, t: int) -> PairForceFrame:
        """Frame ``t`` (negative counts from the end); arrays are views."""
        n = self.n_frames
        if not -n <= t < n:
            raise IndexError(f"frame {t} out of range for {n} frames")
        t %= n
        a, b = int(self.offset[t]), int(self.offset[t + 1])
        return PairForceFrame(
            step=int(self.step[t]),
            time=float(self.time[t]),
            pairs=self.pairs[a:b],
            values=self.values[a:b],
            distances=self.distances[a:b],
        )

    def __getitem__(self, t: int) -> PairForceFrame:
        return self.frame(t)

    def __iter__(self):
        return (self.frame(t) for t in range(self.n_frames))


def read_connectivity(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The bonds of an H5MD file by name (``connectivity/<name>``, (M, 2) particle indices
    each); empty when the file has no connectivity."""
    p = Path(path)
    with _reading(p, "connectivity") as f:
        group = f.get("connectivity")
        if group is None:
            return {}
        out = {}
        for name, ds in group.items():
            if not isinstance(ds, h5py.Dataset) or ds.ndim != 2 or ds.shape[1] != 2:
                raise H5MDError(f"{p}: connectivity/{name} is not an (M, 2) array of indices")
            if ds.dtype.kind not in "iu":
                raise H5MDError(f"{p}: connectivity/{name} holds {ds.dtype}, not integers")
            out[name] = np.asarray(ds[()], dtype=np.int64)
        return out


def read_bonds(
    path: str | os.PathLike[str], bond_types: Sequence[str], n_particles: int
) -> tuple[np.ndarray, np.ndarray]:
    """The bonds of an H5MD file, (M, 2) particle indices, and the index of each bond's type
    in ``bond_types`` (M,): its ``connectivity/<name>`` datasets, each name one of
    ``bond_types``. An :class:`H5MDError` names a bond type not in the list or a particle
    index outside ``0 .. n_particles − 1``."""
    names = list(bond_types)
    pairs, kinds = [np.zeros((0, 2), dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    for name, bonds in read_connectivity(path).items():
        if name not in names:
            raise H5MDError(
                f"{path}: its connectivity/{name} names a bond type the model does not have "
                f"(model bond types: {names or 'none'})"
            )
        if bonds.size and (bonds.min() < 0 or bonds.max() >= n_particles):
            raise H5MDError(
                f"{path}: connectivity/{name} names particles outside 0..{n_particles - 1}; "
                "the bonds are of another system"
            )
        pairs.append(bonds)
        kinds.append(np.full(bonds.shape[0], names.index(name), dtype=np.int64))
    return np.concatenate(pairs), np.concatenate(kinds)


def read_pair_forces(path: str | os.PathLike[str], frames: Any = None) -> PairForceSeries:
    """Read ``pair_forces/`` of an H5MD file; ``frames`` selects frames like a NumPy index.

    Raises
    ------
    H5MDError
        For a missing or malformed file, or a file without pair forces.
    """
    p = Path(path)
    with _reading(p, f"{_PAIRS}/") as f:
        if _PAIRS not in f:
            raise H5MDError(
                f"{p}: has no {_PAIRS}/ group; map the trajectory with the System's non-bonded "
                "parameters (a System XML) to store pair forces"
            )
        try:
            g = f[_PAIRS]
            offset = g["offset"][()].astype(np.int64)
            n = int(g["step"].shape[0])
            if offset.shape != (n + 1,) or int(offset[-1]) != g["pairs"].shape[0]:
                raise H5MDError(
                    f"{p}: {_PAIRS}/offset does not match the {n} frames and "
                    f"{g['pairs'].shape[0]} pairs; the file is truncated, regenerate it"
                )
            idx = _frames(n, frames)
            step = _take(g["step"], idx).astype(np.int64)
            time = _take(g["time"], idx).astype(np.float64)
            counts = offset[idx + 1] - offset[idx]
            new_offset = np.zeros(idx.size + 1, dtype=np.int64)
            np.cumsum(counts, out=new_offset[1:])
            data = {}
            contiguous = idx.size == 0 or np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size))
            for name in ("pairs", "value", "distance"):
                ds = g[name]
                if contiguous:
                    a = int(offset[idx[0]]) if idx.size else 0
                    data[name] = ds[a : a + int(new_offset[-1])]
                else:
                    data[name] = np.concatenate(
                        [ds[int(offset[t]) : int(offset[t + 1])] for t in idx]
                    )
            found = {
                "time": _unit(g["time"]),
                "values": _unit(g["value"]),
                "distances": _unit(g["distance"]),
            }
        except _FrameSelectionError:
            raise
        except _READ_ERRORS as exc:
            raise H5MDError(
                f"{p}: cannot read {_PAIRS}/ ({_why(exc)}); the file is truncated or "
                "malformed, regenerate it"
            ) from None
    return PairForceSeries(
        step=step,
        time=time,
        offset=new_offset,
        pairs=data["pairs"].astype(np.int64).reshape(-1, 2),
        values=data["value"].reshape(-1, 3),
        distances=data["distance"].reshape(-1),
        units={k: v for k, v in found.items() if v is not None},
    )


def open_universe(path: str | os.PathLike[str], convert_units: bool = True) -> Any:
    """An ``MDAnalysis.Universe`` of the file (minimal topology, any group name or suffix).

    MDAnalysis reads the first particle group; with ``convert_units`` (its default) lengths
    come in Å and forces in kJ/(mol Å), otherwise in the stored nm units.
    """
    import MDAnalysis as mda  # heavy import, needed only here

    p = Path(path)
    with _reading(p, "particles/") as f:
        groups = list(f["particles"]) if "particles" in f else []  # MDAnalysis order
        if not groups or "position/value" not in f["particles"][groups[0]]:
            raise H5MDError(f"{p}: no particles/<group>/position for MDAnalysis to read")
        n_atoms = int(f["particles"][groups[0]]["position/value"].shape[1])
    return mda.Universe(
        str(p),
        n_atoms=n_atoms,
        topology_format="MINIMAL",
        format="H5MD",
        convert_units=convert_units,
        to_guess=(),
    )
