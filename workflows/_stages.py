"""Stage definitions shared by the workflows (each workflow picks and wires them)."""

from __future__ import annotations

from mzdpd.pipeline.graph import Stage

_S = "mzdpd.pipeline.stages"
ESTIMATE = ("estimate.cutoff", "estimate.skip_ps")

# the code each stage runs (its source hash enters the cache key) and the libraries behind it
MD_CODE = (
    "mzdpd.md",
    "mzdpd.mapping",
    "mzdpd.kernels.mapping",
    "mzdpd.kernels.cells",
    "mzdpd.io",
    "mzdpd.pipeline.md_scene",
    f"{_S}.md",
)
MAP_CODE = (
    "mzdpd.mapping",
    "mzdpd.kernels.mapping",
    "mzdpd.kernels.cells",
    "mzdpd.io",
    f"{_S}.map",
)
ESTIMATOR_CODE = (
    "mzdpd.estimators",
    "mzdpd.kernels",
    "mzdpd.dpd",
    "mzdpd.model",
    "mzdpd.io",
    f"{_S}.estimate",
    f"{_S}.common",
)
ENGINE_CODE = (
    "mzdpd.dpd",
    "mzdpd.kernels",
    "mzdpd.model",
    "mzdpd.io",
    "mzdpd.pipeline.dpd_scene",
    f"{_S}.dpd",
    f"{_S}.common",
)
VALIDATE_CODE = (
    *ESTIMATOR_CODE,
    "mzdpd.validation.metrics",
    "mzdpd.validation.sweep",
    f"{_S}.validate",
)
REPORT_CODE = ("mzdpd.validation.report", "mzdpd.validation.figures", f"{_S}.report")
NUMERIC = ("numpy", "scipy", "numba")


def md() -> Stage:
    return Stage(
        "md",
        f"{_S}.md:run",
        config=("scene.seed", "md", "mapping"),
        resumable=True,
        code=MD_CODE,
        libraries=("openmm", "numpy", "numba"),
        description="OpenMM MD, mapped to beads on the fly",
    )


def map_() -> Stage:
    return Stage(
        "map",
        f"{_S}.map:run",
        config=("trajectory",),
        description="map an existing trajectory",
        code=MAP_CODE,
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
            code=ESTIMATOR_CODE,
            libraries=NUMERIC,
        ),
        Stage(
            "bi",
            f"{_S}.estimate:run_bi",
            (source, "rdf"),
            ESTIMATE,
            code=ESTIMATOR_CODE,
            libraries=NUMERIC,
        ),
        Stage(
            "fm",
            f"{_S}.estimate:run_fm",
            (source,),
            (*ESTIMATE, "estimate.fm"),
            code=ESTIMATOR_CODE,
            libraries=NUMERIC,
        ),
        Stage(
            "ibi",
            f"{_S}.estimate:run_ibi",
            (source, "rdf"),
            (*ESTIMATE, "estimate.ibi", "scene.seed"),
            resumable=True,
            code=ESTIMATOR_CODE,
            libraries=NUMERIC,
        ),
        Stage(
            "friction",
            f"{_S}.estimate:run_friction",
            (source,),
            (*ESTIMATE, "estimate.friction"),
            code=ESTIMATOR_CODE,
            libraries=NUMERIC,
        ),
    )


def _with_friction(scene) -> tuple[str, ...]:
    return ("friction",) if scene.estimate.friction.method == "green_kubo" else ()


def model(source: str) -> Stage:
    return Stage(
        "model",
        f"{_S}.estimate:run_model",
        lambda scene: (source, scene.estimate.potential, *_with_friction(scene)),
        ("estimate.potential", "estimate.friction"),
        description="the CG model: chosen potential and friction",
        code=ESTIMATOR_CODE,
        libraries=NUMERIC,
    )


def potential(source: str) -> Stage:
    return Stage(
        "potential",
        f"{_S}.estimate:run_potential",
        lambda scene: (source, *scene.estimate.routes, *_with_friction(scene)),
        ("estimate.potential", "estimate.compare", "estimate.friction"),
        code=ESTIMATOR_CODE,
        libraries=NUMERIC,
    )


def dynamics(source: str) -> tuple[Stage, ...]:
    """dpd, validate and report after the model."""
    return (
        Stage(
            "dpd",
            f"{_S}.dpd:run",
            (source, "rdf", "model"),
            ("dpd", "scene.seed"),
            code=ENGINE_CODE,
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
            ),
            ("validate", "dpd", "scene.seed", "estimate.compare", "estimate.friction"),
            code=VALIDATE_CODE,
            libraries=NUMERIC,
        ),
        Stage(
            "report",
            f"{_S}.report:run",
            ("validate",),
            (),
            code=REPORT_CODE,
            libraries=("matplotlib",),
        ),
    )
