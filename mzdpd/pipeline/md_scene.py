"""The ``md`` workflow: build an OpenMM system from the scene, run the MD protocol and map it
on the fly to CG beads (docs/design.md §3, §4). Outputs go to ``<run>/md/`` (see
:mod:`mzdpd.md.run`), with ``scheme.json`` (the mapping) and ``system.xml`` (the serialized
OpenMM System, for ``mzdpd map md/atoms.h5md --system md/system.xml``).
"""

from __future__ import annotations

import json
import shutil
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


def scene_kT(scene) -> float:
    """k_BT of the ``[md]`` system, kJ/mol."""
    from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

    if scene.md.system == "star_melt":
        return float(scene.md.star_melt.kT)
    return float(scene.md.neopentane.temperature) * BOLTZMANN_KJ_PER_MOL_K


def run_md_scene(scene, out_dir: Path, *, progress: bool = True, log=print) -> dict[str, Any]:
    """Run the MD of ``scene`` into ``out_dir / "md"``; returns the MD summary."""
    return run_md_into(scene, Path(out_dir) / "md", progress=progress, log=log)


def run_md_into(scene, stage_dir: Path, *, progress: bool = True, log=print) -> dict[str, Any]:
    """Build, run and map the MD of ``scene`` in ``stage_dir`` (resuming what is there);
    returns the MD summary, with the state point the later stages need under
    ``"state_point"``."""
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
        constraint_tolerance=md.constraint_tolerance,
    )
    log(
        f"mzdpd md: {scene.scene.name}: {md_system.n_atoms} atoms, {scheme.n_beads} beads, "
        f"box {' x '.join(f'{x:.4g}' for x in md_system.box)} nm, {md.production} production "
        f"of {md.production_steps} steps of {md.dt:g} ps on {md.platform}"
    )
    stage_dir = Path(stage_dir)
    done = stage_dir / "md_summary.json"
    if done.is_file():
        # run_md writes md_summary.json after every other output of the MD: a run stopped after
        # it, before the stage's manifest, left a finished MD (the runner keeps this folder only
        # for the same cache key), so only the cheap steps below are redone
        shutil.rmtree(stage_dir / "work", ignore_errors=True)
        md_summary = json.loads(done.read_text())
        md_summary = {k: v for k, v in md_summary.items() if k not in ("scene", "state_point")}
        log("the MD had finished before the last run stopped; its outputs are kept")
    else:
        md_summary = run_md(md_system, settings, mapper, stage_dir, progress=progress).summary
    scheme.save(stage_dir / "scheme.json")
    # the System itself, so `mzdpd map` can recompute pair forces from the stored atoms
    import openmm

    from mzdpd.io.atomic import atomic_write_text

    atomic_write_text(stage_dir / "system.xml", openmm.XmlSerializer.serialize(md_system.system))
    summary = dict(md_summary)
    summary["scene"] = scene.scene.name
    kT, kT_measured = state_point_kT(summary, md.production, scene_kT(scene))
    summary["state_point"] = {
        "kT": kT,
        "kT_nominal": scene_kT(scene),
        "kT_md_measured": kT_measured,
        "box": [float(x) for x in md_system.box],
        "bead_types": list(scheme.bead_type_names),
        "bead_type_masses": _type_masses(scheme),
        "bead_counts": np.bincount(scheme.bead_type, minlength=len(scheme.bead_type_names))
        .astype(int)
        .tolist(),
        "cg_sample_dt": md.cg_interval * md.dt,
        "simulated_ps": md.production_steps * md.dt,
        "pressure": summary["pressure"],
        "temperature": summary["temperature"],
        "n_atoms": int(md_system.n_atoms),
    }
    atomic_write_json(stage_dir / "md_summary.json", finite_or_none(summary))
    return summary


def state_point_kT(
    summary: dict[str, Any], production: str, kT_nominal: float
) -> tuple[float, dict[str, float] | None]:
    """The k_BT every later stage uses (kJ/mol), and the MD's measured one (mean, error).

    The measured k_BT = k_B ⟨T_kin⟩ of the production (``kT_measured`` of the MD summary, or its
    ``temperature`` from an MD summary written before that key existed). An NVE production has
    no thermostat: its temperature is whatever its energy gives (the production starts at the
    canonical mean energy, but a finite run still lands ± its fluctuation off), so the
    estimators (U = −k_BT ln g, γ = ∫⟨δF δF⟩/k_BT), the CG engine's target and the validation
    take the measured k_BT, the state point the MD data describe. A Nosé–Hoover production holds
    the nominal k_BT, which its measured mean only estimates: the nominal one is used.
    """
    from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

    measured = summary.get("kT_measured")
    if measured is None and summary.get("temperature"):
        t = summary["temperature"]
        measured = {
            "mean": t["mean"] * BOLTZMANN_KJ_PER_MOL_K,
            "error": t["error"] * BOLTZMANN_KJ_PER_MOL_K,
        }
    usable = (
        measured is not None
        and measured.get("mean") is not None
        and np.isfinite(measured["mean"])
        and measured["mean"] > 0.0
    )
    if production == "nve" and usable:
        return float(measured["mean"]), measured
    return float(kT_nominal), measured if usable else None


def _type_masses(scheme) -> list[float]:
    """The mass of each bead type (amu); a type whose beads differ in mass is refused."""
    masses = np.asarray(scheme.bead_masses, dtype=np.float64)
    types = np.asarray(scheme.bead_type)
    out = []
    for t, name in enumerate(scheme.bead_type_names):
        m = masses[types == t]
        if m.size and not np.allclose(m, m[0], rtol=1e-9):
            raise ConfigError(
                f"mapping: the beads of type {name!r} differ in mass ({m.min():g} to "
                f"{m.max():g} amu); a CG model needs one mass per bead type: give them "
                "different types in the scheme"
            )
        out.append(float(m[0]) if m.size else 0.0)
    return out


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
