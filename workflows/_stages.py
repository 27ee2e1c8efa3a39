"""Stage definitions shared by the workflows (each workflow picks and wires them)."""

from __future__ import annotations

from mzdpd.pipeline.graph import Stage

_S = "mzdpd.pipeline.stages"
ESTIMATE = ("estimate.cutoff", "estimate.skip_ps")

# the libraries whose installed version enters a stage's cache key (the mzdpd code its entry
# function can use enters it as a source hash: mzdpd.pipeline.code_version)
NUMERIC = ("numpy", "scipy", "numba")


def md() -> Stage:
    return Stage(
        "md",
        f"{_S}.md:run",
        config=("scene.seed", "md", "mapping"),
        resumable=True,
        libraries=("openmm", "numpy", "numba"),
        description="OpenMM MD, mapped to beads on the fly",
    )


def map_() -> Stage:
    return Stage(
        "map",
        f"{_S}.map:run",
        config=("trajectory",),
        description="map an existing trajectory",
        libraries=("MDAnalysis", "numpy", "numba"),
    )


def estimators(source: str) -> tuple[Stage, ...]:
    """rdf, bi, fm, ibi and friction reading the CG trajectory of stage ``source``."""
    return (
        Stage(
            "rdf",
            f"{_S}.estimate:run_rdf",
            (source,),
            (*ESTIMATE, "estimate.rdf"),
            libraries=NUMERIC,
        ),
        Stage(
            "bi",
            f"{_S}.estimate:run_bi",
            (source, "rdf"),
            ESTIMATE,
            libraries=NUMERIC,
        ),
        Stage(
            "fm",
            f"{_S}.estimate:run_fm",
            (source,),
            (*ESTIMATE, "estimate.fm"),
            libraries=NUMERIC,
        ),
        Stage(
            "ibi",
            f"{_S}.estimate:run_ibi",
            (source, "rdf"),
            (*ESTIMATE, "estimate.ibi", "scene.seed"),
            resumable=True,
            libraries=NUMERIC,
        ),
        Stage(
            "friction",
            f"{_S}.estimate:run_friction",
            (source,),
            (*ESTIMATE, "estimate.friction"),
            libraries=NUMERIC,
        ),
    )


def _with_friction(scene) -> tuple[str, ...]:
    return ("friction",) if scene.estimate.friction.estimates_friction else ()


def _model_routes(scene) -> tuple[str, ...]:
    """The routes the model stage reads: the chosen one, or for ``potential = "best"`` the
    target RDF and every candidate (it runs each one briefly to choose)."""
    est = scene.estimate
    routes = ("rdf", *est.routes) if est.potential == "best" else (est.potential,)
    # the pressure correction runs the engine against the target RDF
    if est.pressure.route != "none" and "rdf" not in routes:
        routes = ("rdf", *routes)
    return routes


def model(source: str) -> Stage:
    # "best" runs the candidates briefly: its settings and the candidates enter the key, for
    # every potential, since the config keys are fixed per stage
    return Stage(
        "model",
        f"{_S}.estimate:run_model",
        lambda scene: (source, *_model_routes(scene), *_with_friction(scene)),
        (
            "estimate.potential",
            "estimate.compare",
            "estimate.select_ps",
            "estimate.select_dt",
            "estimate.friction",
            "estimate.pressure",
            "estimate.memory_correction",
            "scene.seed",
        ),
        description="the CG model: chosen potential (or the best of compare), friction, "
        "memory correction and pressure correction",
        libraries=NUMERIC,
    )


def potential(source: str) -> Stage:
    return Stage(
        "potential",
        f"{_S}.estimate:run_potential",
        lambda scene: (source, *scene.estimate.routes, *_with_friction(scene)),
        ("estimate.potential", "estimate.compare", "estimate.friction"),
        libraries=NUMERIC,
    )


def _with_timestep(scene) -> tuple[str, ...]:
    """The timestep stage, when the scene asks for the time step to be chosen."""
    return ("timestep",) if scene.dpd is not None and scene.dpd.dt == "auto" else ()


def dynamics(source: str) -> tuple[Stage, ...]:
    """timestep (for dpd.dt = "auto"), dpd, validate and report after the model."""
    return (
        Stage(
            "timestep",
            f"{_S}.timestep:run",
            (source, "rdf", "model"),
            ("dpd", "validate.sweep_dt", "validate.sweep_ps", "scene.seed"),
            description='the largest safe time step of the model (dpd.dt = "auto")',
            libraries=NUMERIC,
        ),
        Stage(
            "dpd",
            f"{_S}.dpd:run",
            lambda scene: (source, "rdf", "model", *_with_timestep(scene)),
            ("dpd", "scene.seed"),
            libraries=NUMERIC,
        ),
        Stage(
            "validate",
            f"{_S}.validate:run",
            lambda scene: (
                source,
                "rdf",
                "model",
                "dpd",
                *scene.estimate.routes,
                *_with_friction(scene),
                *_with_timestep(scene),
            ),
            ("validate", "dpd", "scene.seed", "estimate.compare", "estimate.friction"),
            libraries=NUMERIC,
        ),
        Stage(
            "report",
            f"{_S}.report:run",
            ("validate",),
            ("validate.tolerances",),
            libraries=("matplotlib",),
        ),
    )


def run_report(source: str) -> Stage:
    """The report of a run without an MD reference (workflows md and dpd)."""
    return Stage(
        "report",
        f"{_S}.run_report:run",
        (source,),
        libraries=("numpy", "matplotlib", "h5py"),
        description="the run report: thermo, g(r), MSD and VACF with block errors",
    )
