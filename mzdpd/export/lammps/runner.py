"""Running an exported deck with LAMMPS (the PyPI ``lammps`` wheel, or ``lmp`` on PATH)."""

from __future__ import annotations

import ctypes
import importlib.metadata
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mzdpd.export.errors import ExportError

if TYPE_CHECKING:
    from mzdpd.export.lammps.export import LammpsExport

__all__ = [
    "LammpsRun",
    "lammps_command",
    "lammps_executable",
    "open_lammps_library",
    "run_lammps",
]


def _lammps_package_dir() -> Path | None:
    import importlib.util

    spec = importlib.util.find_spec("lammps")
    if spec is None or spec.origin is None:
        return None
    return Path(spec.origin).parent


def lammps_executable() -> Path | None:
    """The ``lmp`` binary of the installed ``lammps`` wheel, else ``lmp`` on PATH, else None."""
    pkg = _lammps_package_dir()
    if pkg is not None and (pkg / "lmp").is_file():
        return pkg / "lmp"
    found = shutil.which("lmp")
    return Path(found) if found else None


def mpirun() -> str | None:
    """The ``mpirun`` of this environment (the ``mpich`` wheel), else on PATH, else None."""
    local = Path(sys.prefix) / "bin" / "mpirun"
    if local.is_file():
        return str(local)
    return shutil.which("mpirun")


def _lammps_env() -> dict[str, str]:
    """Environment for the wheel's binary: the MPI library of the ``mpich`` wheel (installed
    with ``lammps[mpi]`` into ``<prefix>/lib``) on the loader path, one OpenMP thread."""
    env = dict(os.environ)
    lib = str(Path(sys.prefix) / "lib")
    env["LD_LIBRARY_PATH"] = lib + (
        os.pathsep + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else ""
    )
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _libmpi_candidates() -> list[Path]:
    names = ("libmpi.so.12", "libmpi.so")
    found: list[Path] = []
    try:
        dist = importlib.metadata.distribution("mpich")
        files = dist.files or []
        for name in names:
            found += [Path(dist.locate_file(f)) for f in files if Path(str(f)).name == name]
    except importlib.metadata.PackageNotFoundError:
        pass
    return found + [Path(sys.prefix) / "lib" / name for name in names]


def open_lammps_library(cmdargs: Sequence[str] = ("-log", "none", "-screen", "none")):
    """A ``lammps.lammps`` instance of the wheel in this process (one MPI rank).

    The wheel's ``liblammps.so`` links ``libmpi.so.12``, which the ``mpich`` wheel puts into
    ``<prefix>/lib``, off the loader path: it is loaded first (RTLD_GLOBAL) so that LAMMPS
    finds it. The library is looked up in the files the ``mpich`` distribution installed, then
    in ``sys.prefix/lib`` (a venv that takes its packages from another environment, e.g. by a
    ``.pth`` file, has none of its own). Raises ``OSError`` if LAMMPS cannot be loaded.
    """
    for lib in _libmpi_candidates():
        if lib.is_file():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            break
    from lammps import lammps

    return lammps(cmdargs=list(cmdargs))


def lammps_command(input_script: str, n_ranks: int = 1) -> list[str]:
    """The command line that runs ``input_script`` from its directory (under ``mpirun -np
    n_ranks`` if n_ranks > 1)."""
    exe = lammps_executable()
    lmp = str(exe) if exe is not None else "lmp"
    cmd = [lmp, "-in", input_script, "-log", "log.lammps", "-screen", "none"]
    if n_ranks > 1:
        cmd = [mpirun() or "mpirun", "-np", str(n_ranks), *cmd]
    return cmd


@dataclass(frozen=True)
class LammpsRun:
    """A finished LAMMPS run: command, ranks, wall time (s) and its log."""

    command: tuple[str, ...]
    n_ranks: int
    wall_time: float
    log_file: Path


def run_lammps(
    export: LammpsExport, *, n_ranks: int = 1, timeout: float | None = None
) -> LammpsRun:
    """Run an export with the wheel's ``lmp`` binary (under ``mpirun -np n_ranks`` if > 1) in
    its directory. Raises :class:`ExportError` with the end of the log if LAMMPS fails."""
    if lammps_executable() is None:
        raise ExportError("no LAMMPS binary: pip install 'lammps[mpi]' (or put lmp on PATH)")
    if n_ranks > 1 and mpirun() is None:
        raise ExportError(f"n_ranks = {n_ranks} needs mpirun, which is not installed")
    cmd = export.command(n_ranks)
    log = export.directory / "log.lammps"
    started = time.perf_counter()
    proc = subprocess.run(
        cmd,
        cwd=export.directory,
        env=_lammps_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        tail = ""
        if log.is_file():
            tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
        raise ExportError(
            f"LAMMPS failed (exit {proc.returncode}) in {export.directory}: "
            f"{(proc.stderr or proc.stdout)[-2000:]}\n{tail}"
        )
    return LammpsRun(command=tuple(cmd), n_ranks=n_ranks, wall_time=wall, log_file=log)
