"""The ``md`` workflow: build an OpenMM system from the scene, run the MD protocol and map it
on the fly to CG beads (DESIGN §3, §4). Outputs go to ``<run>/md/`` (see :mod:`mzdpd.md.run`),
with ``scheme.json`` (the mapping) and ``system.xml`` (the serialized OpenMM System, for
``mzdpd map md/atoms.h5md --system md/system.xml``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mzdpd.config.errors import ConfigError
from mzdpd.io.atomic import atomic_write_json, finite_or_none


def build_md_system(scene):
    """The :class:`mzdpd.md.systems.MDSystem` of ``[md]`` (imports OpenMM)."""
    from mzdpd.md.systems import build_neopentane, build_star_melt

    md = scene.md
    if md.system == "star_melt":
        p = md.star_melt
        return build_star_melt(
            n_stars=p.n_stars,
            arms=p.arms,
            beads_per_arm=p.beads_per_arm,
            density=p.density,
            kT=p.kT,
            seed=scene.scene.seed,
        )
    p = md.neopentane
    return build_neopentane(
        n_molecules=p.n_molecules,
        temperature=p.temperature,
        density_kg_m3=p.density_kg_m3,
        seed=scene.scene.seed,
        cutoff=p.cutoff,
    )


def build_scheme(scene, md_system):
    """The mapping scheme of ``[mapping]``: a named scheme or a JSON scheme file."""
    from mzdpd.mapping import SCHEME_NAMES, MappingScheme

    name = scene.mapping.scheme
    if name in SCHEME_NAMES:
        return MappingScheme.named(
            name,
            molecule_of_atom=md_system.molecule_of_atom,
            masses=md_system.masses,
            arm_of_atom=md_system.arm_of_atom,
        )
    path = Path(name)
    if not path.is_absolute() and not path.exists():
        path = Path(scene.source).parent / path
    if not path.is_file():
        raise ConfigError(
            f"{scene.source}: mapping.scheme = {name!r}: neither a named scheme "
            f"({', '.join(SCHEME_NAMES)}) nor a scheme file; give one of those"
        )
    return MappingScheme.load(path, masses=md_system.masses)


def run_md_scene(scene, out_dir: Path, *, progress: bool = True, log=print) -> dict[str, Any]:
    """Run the ``md`` workflow into ``out_dir / "md"``; returns the MD summary."""
    from mzdpd.mapping import Mapper
    from mzdpd.md.run import MDSettings, run_md

    md = scene.md
    half_box = None
    md_system = build_md_system(scene)
    half_box = 0.5 * float(np.min(md_system.box))
    if scene.mapping.cg_cutoff >= half_box:
        raise ConfigError(
            f"{scene.source}: mapping.cg_cutoff = {scene.mapping.cg_cutoff:g}: must be < half "
            f"the MD box edge ({half_box:g} nm); use a shorter cutoff or a larger system"
        )
    scheme = build_scheme(scene, md_system)
    mapper = Mapper(scheme, md_system.nonbonded, scene.mapping.cg_cutoff)
    settings = MDSettings(
        dt=md.dt,
        equilibration_steps=md.equilibration_steps,
        production_steps=md.production_steps,
        friction=md.friction,
        production=md.production,
        collision_frequency=md.collision_frequency,
        minimize=md.minimize,
        cg_interval=md.cg_interval,
        atom_interval=md.atom_interval,
        thermo_interval=md.thermo_interval,
        checkpoint_interval=md.checkpoint_interval,
        platform=md.platform,
        threads=md.threads,
        precision=md.precision,
        seed=scene.scene.seed,
        drift_warning=md.drift_warning,
    )
    log(
        f"mzdpd md: {scene.scene.name}: {md_system.n_atoms} atoms, {scheme.n_beads} beads, "
        f"box {' x '.join(f'{x:.4g}' for x in md_system.box)} nm, {md.production} production "
        f"of {md.production_steps} steps of {md.dt:g} ps on {md.platform}"
    )
    stage_dir = Path(out_dir) / "md"
    result = run_md(md_system, settings, mapper, stage_dir, progress=progress)
    scheme.save(stage_dir / "scheme.json")
    # the System itself, so `mzdpd map` can recompute pair forces from the stored atoms
    import openmm

    from mzdpd.io.atomic import atomic_write_text

    atomic_write_text(stage_dir / "system.xml", openmm.XmlSerializer.serialize(md_system.system))
    summary = dict(result.summary)
    summary["scene"] = scene.scene.name
    atomic_write_json(stage_dir / "md_summary.json", finite_or_none(summary))
    return summary


def format_md_summary(summary: dict[str, Any]) -> str:
    def pm(entry):
        return f"{entry['mean']:.4g} ± {entry['error']:.2g}"

    lines = [
        f"{summary['scene']}: {summary['n_atoms']} atoms, {summary['production_steps']} steps "
        f"of {summary['dt_ps']:g} ps, {summary['cg_frames']} CG frames",
        f"  temperature  {pm(summary['temperature'])} K",
        f"  pressure     {pm(summary['pressure'])} kJ/mol/nm^3",
    ]
    if "energy_drift_kT_per_atom_per_ns" in summary:
        lines.append(
            f"  NVE drift    {summary['energy_drift_kT_per_atom_per_ns']:.3g} k_BT/atom/ns"
        )
    for warning in summary.get("warnings", []):
        lines.append(f"  warning: {warning}")
    return "\n".join(lines)
