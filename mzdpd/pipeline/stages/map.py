"""Stage ``map`` (workflow ``from_trajectory``): map an existing atomistic trajectory that
MDAnalysis reads. OpenMM is imported only to read a System XML, when one is given."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mzdpd.config.errors import ConfigError
from mzdpd.io.h5md import read_h5md
from mzdpd.pipeline.stages.state_point import CG_TRAJECTORY, write_state_point


def _inputs(scene) -> dict[str, Any]:
    """The files, units, frame interval and pair potential of ``[trajectory]``, as
    :func:`mzdpd.mapping.map_trajectory` takes them; a missing trajectory file is a
    :class:`ConfigError` naming the key."""
    from mzdpd.mapping import PairPotential, trajectory_units

    t = scene.trajectory
    trajectory = _resolve(scene, t.file)
    if not trajectory.is_file():
        what = "is a directory, not a file" if trajectory.is_dir() else "no such file"
        raise ConfigError(
            f"{scene.source}: trajectory.file = {str(t.file)!r}: {what}; give "
            "the path of the atomistic trajectory (relative to the scene file or absolute)"
        )
    scheme = t.scheme
    if scheme not in ("molecule", "star_arms"):
        scheme = str(_resolve(scene, scheme))
    units = None
    if t.units is not None:
        units = trajectory_units(t.units, sigma=t.sigma, epsilon=t.epsilon, mass=t.mass)
    pair_potential = None
    if t.pair_potential is not None:
        pp = t.pair_potential
        tabulated = pp.style == "table"
        pair_potential = PairPotential(
            style=pp.style,
            coefficients={}
            if tabulated
            else {k: (v.epsilon, v.sigma) for k, v in pp.pairs.items()},
            tables={k: (_resolve(scene, v.table), v.keyword) for k, v in pp.pairs.items()}
            if tabulated
            else {},
            cutoff=pp.cutoff,
            shift=pp.shift,
            exclude=pp.exclude,
            mixing=pp.mixing,
        )
    return {
        "trajectory": trajectory,
        "topology": _resolve(scene, t.topology),
        "scheme": scheme,
        "system_xml": _resolve(scene, t.system),
        "pair_potential": pair_potential,
        "units": units,
        "frame_interval": t.frame_interval,
    }


def _resolve(scene, path) -> Path | None:
    """``path`` of a scene key: as given if absolute or existing, else beside the scene file."""
    if path is None:
        return None
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return Path(scene.source).parent / p


def check_scene(scene, stages: Iterable[str] | None = None) -> list[str]:
    """Prove that a ``from_trajectory`` scene can run before any work.

    Opens its files, reads the first frames in their units, and checks that each stage it
    asks for has what it needs (pair forces, velocities and forces for Green–Kubo, forces for
    force matching, cutoffs below half the box). Returns lines to show: what was read (frames,
    interval, atoms, box, units) and notes on what will be left out. Raises one line naming
    the key and the fix (:class:`ConfigError`, or :class:`~mzdpd.mapping.MappingError` naming
    a file). ``stages``: the names of the stages that will run (default: all the workflow's).
    """
    from mzdpd.mapping import inspect_trajectory

    wanted = None if stages is None else set(stages)

    def runs(stage: str) -> bool:
        return wanted is None or stage in wanted

    t = scene.trajectory
    inputs = _inputs(scene)
    trajectory = inputs.pop("trajectory")
    info = inspect_trajectory(trajectory, inputs.pop("topology"), inputs.pop("scheme"), **inputs)
    src = scene.source
    half = 0.5 * float(min(info.box))
    if t.cg_cutoff >= half:
        raise ConfigError(
            f"{src}: trajectory.cg_cutoff = {t.cg_cutoff:g} nm is not below half the smallest "
            f"box edge of {trajectory} ({half:g} nm, units {info.units}); use a smaller cutoff "
            "(or check trajectory.units)"
        )
    if info.pair_force_cutoff is not None and info.pair_force_cutoff >= half:
        key = "trajectory.pair_potential" if t.pair_potential is not None else "trajectory.system"
        raise ConfigError(
            f"{src}: {key}: the pair-potential cutoff {info.pair_force_cutoff:g} nm is not below "
            f"half the smallest box edge of {trajectory} ({half:g} nm); check trajectory.units "
            "and the cutoff"
        )
    interval = "" if info.frame_interval is None else f", {info.frame_interval:g} ps apart"
    pair_forces = (
        "none" if info.pair_force_cutoff is None else f"atom cutoff {info.pair_force_cutoff:g} nm"
    )
    box = " x ".join(f"{x:g}" for x in info.box)
    lines = [
        f"{trajectory}: {info.n_frames} frames{interval} of {info.n_atoms} atoms "
        f"({info.n_beads} beads), box {box} nm, units {info.units}; velocities "
        f"{'yes' if info.velocities else 'no'}, forces {'yes' if info.forces else 'no'}, "
        f"pair forces {pair_forces}"
    ]
    est = scene.estimate
    if est is not None and est.friction.estimates_friction and runs("friction"):
        method = est.friction.method
        fix = 'or give the friction (estimate.friction.method = "given" with gamma)'
        if info.pair_force_cutoff is None:
            raise ConfigError(
                f'{src}: estimate.friction.method = "{method}" needs the bead pair forces: '
                "give trajectory.system (an OpenMM System XML) or trajectory.pair_potential "
                f"(LJ/WCA per atom-type pair), {fix}"
            )
        for what, present in (("velocities", info.velocities), ("forces", info.forces)):
            if not present:
                raise ConfigError(
                    f'{src}: estimate.friction.method = "{method}" needs the {what} of the '
                    f"atoms (time-scale check) but {trajectory} has none; write them to the "
                    f"trajectory, {fix}"
                )
        if len(info.bead_types) != 1:
            raise ConfigError(
                f'{src}: estimate.friction.method = "{method}" handles one bead type, the '
                f"scheme {t.scheme!r} makes {len(info.bead_types)} "
                f"({', '.join(info.bead_types)}); {fix}"
            )
        if info.n_frames < 2:
            raise ConfigError(
                f'{src}: estimate.friction.method = "{method}" needs a time series but '
                f"{trajectory} has {info.n_frames} frame; {fix}"
            )
    if est is not None and "fm" in est.routes and runs("fm") and not info.forces:
        raise ConfigError(
            f'{src}: estimate.potential/compare "fm" (force matching) needs the forces of the '
            f'atoms but {trajectory} has none; write them to the trajectory or use "bi"/"ibi"'
        )
    if not info.velocities:
        lines.append(f"note: {trajectory} has no velocities; the VACF will not be compared")
    return lines


def run(context) -> dict[str, Any]:
    from mzdpd.mapping import map_trajectory

    t = context.scene.trajectory
    inputs = _inputs(context.scene)
    trajectory = inputs.pop("trajectory")
    topology, scheme = inputs.pop("topology"), inputs.pop("scheme")
    result = map_trajectory(
        trajectory,
        topology,
        scheme,
        context.folder / CG_TRAJECTORY,
        **inputs,
        cg_cutoff=t.cg_cutoff,
        stride=t.stride,
        progress=context.progress,
        provenance={"stage": "map", "trajectory": str(trajectory)},
    )
    for warning in result.warnings:
        context.log(f"warning: {warning}")
    cg = read_h5md(context.folder / CG_TRAJECTORY, group="trajectory", frames=slice(0, 2))
    names = cg.species_names or ["A"]
    species = cg.species if cg.species is not None else np.zeros(result.n_beads, dtype=int)
    masses = cg.masses if cg.masses is not None else np.ones(result.n_beads)
    with h5py.File(context.folder / CG_TRAJECTORY, "r") as f:
        times = f["particles/trajectory/position/time"][()]
    dt = float(np.median(np.diff(times))) if times.size > 1 else 0.0
    write_state_point(
        context.folder,
        kT=t.kT,
        box=[float(x) for x in cg.box[0]],
        bead_types=list(names),
        bead_type_masses=[float(masses[species == k][0]) for k in range(len(names))],
        bead_counts=np.bincount(species, minlength=len(names)).astype(int).tolist(),
        cg_sample_dt=dt,
        simulated_ps=dt * max(times.size - 1, 0),
        pressure={"mean": t.pressure, "error": 0.0} if t.pressure is not None else None,
        temperature=None,
        n_atoms=result.n_atoms,
        md_cpu_seconds=None,
        md_wall_seconds=None,
    )
    return {
        "frames": result.n_frames,
        "beads": result.n_beads,
        "has_forces": result.has_forces,
        "has_pair_forces": result.has_pair_forces,
    }
