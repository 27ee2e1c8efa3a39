"""The scene schema: typed, frozen pydantic models of a scene TOML file (docs/design.md §8).

A scene has one table per concern; the ``[scene]`` table names the workflow, and
:data:`WORKFLOW_TABLES` (read from the ``tables`` of each ``workflows/<name>.py``) says which
other tables that workflow needs. To add a table: write a ``_Table`` subclass, add it as an
optional field of :class:`Scene` (the field name is the TOML table name), list it in the
``tables`` of the workflows that need it, and put the
cross-table checks in :meth:`Scene._cross_checks`. Error messages, the list of allowed keys and
:meth:`Scene.slice` follow from the field definitions.

Conventions of this module:

* every model is frozen and refuses unknown keys;
* numbers are strict: a bool or a string is never a number, a float is never an integer (an
  integer is accepted where a float is expected) and NaN/inf are refused;
* a field's ``description`` says what the value means and its unit; it ends every error message
  about that field;
* a validator that finds a problem raises :class:`_Problem` (or :class:`_Problems`) with the key
  path relative to the model it validates; :mod:`mzdpd.config.loader` turns them into
  :class:`~mzdpd.config.errors.ConfigError` lines.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    Strict,
    StrictBool,
    StrictInt,
    StrictStr,
    ValidationInfo,
    field_validator,
    model_validator,
)

from mzdpd.config.workflow_tables import workflow_tables
from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

__all__ = [
    "BEAD_NAME_PATTERN",
    "MAX_PARTICLES",
    "SCENE_NAME_PATTERN",
    "WORKFLOW_NAMES",
    "WORKFLOW_OPTIONAL_TABLES",
    "WORKFLOW_TABLES",
    "BeadSpec",
    "DpdTable",
    "EstimateTable",
    "FmTable",
    "FrictionTable",
    "IbiTable",
    "LjPairCoefficients",
    "MappingTable",
    "MdTable",
    "ModelTable",
    "ObservablesTable",
    "PairPotentialTable",
    "PairSpec",
    "Scene",
    "SceneTable",
    "SystemTable",
    "ToleranceTable",
    "TrajectoryTable",
    "ValidateTable",
    "Workflow",
]

#: Allowed characters of a scene name (it becomes a directory name).
SCENE_NAME_PATTERN = r"[A-Za-z0-9_.-]+"
#: Allowed characters of a bead type name (``-`` separates the two names of a pair key).
BEAD_NAME_PATTERN = r"[A-Za-z0-9_]+"
#: Largest number of particles a scene may ask for.
MAX_PARTICLES = 10**9
#: Largest integer any key accepts (TOML integers are signed 64-bit).
_INT_MAX = 2**63 - 1

#: Workflows a scene may name in ``scene.workflow``: the files of ``workflows/``, each defining
#: its stage graph and the tables it needs (:mod:`mzdpd.config.workflow_tables`).
WORKFLOW_NAMES: tuple[str, ...] = tuple(workflow_tables())
Workflow = Literal[WORKFLOW_NAMES]  # type: ignore[valid-type]
#: The top-level tables (besides ``[scene]``) each workflow needs.
WORKFLOW_TABLES: dict[str, tuple[str, ...]] = {
    name: w.tables for name, w in workflow_tables().items()
}
#: Tables a workflow may take but does not need (their defaults apply when absent).
WORKFLOW_OPTIONAL_TABLES: dict[str, tuple[str, ...]] = {
    name: w.optional_tables for name, w in workflow_tables().items()
}

# A strict finite float: ints are accepted (and stored as float), bools, strings, NaN and inf are
# not.
Real = Annotated[float, Strict(), AllowInfNan(False)]


class _Problem(ValueError):
    """One problem at ``path`` (relative to the model being validated).

    ``text`` says what is wrong and what is allowed; ``value`` is the offending value, shown in
    the message unless ``show`` is false (missing keys, bad key names).
    """

    def __init__(self, path: Sequence[str | int], text: str, value: Any = None, *, show=True):
        super().__init__(text)
        self.path = tuple(path)
        self.text = text
        self.value = value
        self.show_value = show


class _Problems(ValueError):
    """Several :class:`_Problem` found by one validator."""

    def __init__(self, problems: Iterable[_Problem]):
        self.problems = list(problems)
        super().__init__("; ".join(p.text for p in self.problems))


def _raise(problems: list[_Problem]) -> None:
    if len(problems) == 1:
        raise problems[0]
    if problems:
        raise _Problems(problems)


def _finite_number(value: Any) -> float | None:
    """``value`` as a float if it is a finite int or float (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        x = float(value)
    except OverflowError:
        return None
    return x if math.isfinite(x) else None


def _path_string(value: Any) -> Any:
    if not isinstance(value, str) or not value.strip() or "\x00" in value:
        raise _Problem((), "must be a non-empty string (a file path)", value)
    return value


#: A path given as a non-empty string; relative paths are relative to the current directory.
PathString = Annotated[Path, BeforeValidator(_path_string)]

#: What ``dpd.dt = "auto"`` means, ending its error messages.
AUTO_DT_MEANING = (
    '"auto": the largest time step of a short engine sweep over validate.sweep_dt whose errors '
    "stay within the MD noise"
)


def _time_step(value: Any) -> Any:
    """A time step in ps (a finite number > 0, stored as float) or ``"auto"``."""
    if value == "auto" and isinstance(value, str):
        return value
    x = _finite_number(value)
    if x is None:
        raise _Problem(
            (), f'must be a number (time step in ps) or "auto" ({AUTO_DT_MEANING})', value
        )
    if not x > 0.0:
        raise _Problem((), 'must be > 0 (time step in ps) or "auto"', value)
    return x


#: A time step in ps, or ``"auto"`` (chosen by the pipeline's ``timestep`` stage).
TimeStep = Annotated[float | Literal["auto"], BeforeValidator(_time_step)]


class _Table(BaseModel):
    """Base of every scene model: frozen, unknown keys refused."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    def canonical(self) -> dict[str, Any]:
        """The table as a JSON-able dict under its TOML keys, defaults filled in."""
        return self.model_dump(mode="json", by_alias=True, exclude_none=True)


# --------------------------------------------------------------------------------------------
# [scene]


class SceneTable(_Table):
    """``[scene]``: what the scene is called, which workflow it runs, its seed."""

    name: StrictStr = Field(
        pattern=f"^{SCENE_NAME_PATTERN}$", description="scene name, used for the output directory"
    )
    workflow: Workflow = Field(description="the stage graph the scene runs")
    seed: StrictInt = Field(ge=0, le=_INT_MAX, description="seed of every random number stream")
    output_dir: PathString = Field(
        description="output directory, default runs/<name>, relative to the current directory"
    )
    outputs: tuple[StrictStr, ...] | None = Field(
        None,
        min_length=1,
        description="the stages whose outputs the scene wants (default: the workflow's last "
        "stage); only the stages these need run",
    )

    @model_validator(mode="before")
    @classmethod
    def _default_output_dir(cls, data: Any) -> Any:
        if isinstance(data, dict) and "output_dir" not in data:
            name = data.get("name")
            if not isinstance(name, str) or not re.fullmatch(SCENE_NAME_PATTERN, name):
                name = "_"  # placeholder: the error about the name is what gets reported
            data = {**data, "output_dir": f"runs/{name}"}
        return data

    @field_validator("name")
    @classmethod
    def _not_dots(cls, name: str) -> str:
        if set(name) == {"."}:
            raise _Problem((), "must not consist of dots only (it names a directory)", name)
        return name


# --------------------------------------------------------------------------------------------
# [system]


class BeadSpec(_Table):
    """``[system.beads.<name>]``: one bead type."""

    mass: Real = Field(gt=0, description="bead mass in amu")
    count: StrictInt | None = Field(
        None, ge=1, le=MAX_PARTICLES, description="number of beads of this type"
    )
    density: Real | None = Field(None, gt=0, description="number of beads of this type per nm^3")

    @model_validator(mode="after")
    def _count_or_density(self) -> BeadSpec:
        if self.count is not None and self.density is not None:
            raise _Problem(
                ("density",),
                "give exactly one of count (number of beads) or density (beads per nm^3), not both",
                self.density,
            )
        if self.count is None and self.density is None:
            raise _Problem(
                ("count",),
                "missing; give exactly one of count (number of beads, an integer >= 1) or "
                "density (beads per nm^3, a number > 0)",
                show=False,
            )
        return self

    def expected_particles(self, box: float | Sequence[float]) -> float:
        """``count``, or ``density * volume`` before rounding (may be huge or inf)."""
        if self.count is not None:
            return float(self.count)
        assert self.density is not None
        return self.density * _volume(box)

    def n_particles(self, box: float | Sequence[float]) -> int:
        """Number of beads of this type in ``box`` (nm): ``count`` or round(density * volume)."""
        if self.count is not None:
            return self.count
        return round(self.expected_particles(box))


def _volume(box: float | Sequence[float]) -> float:
    if isinstance(box, int | float):
        return float(box) ** 3
    edges = [float(x) for x in box]
    if len(edges) != 3:
        raise ValueError(f"box must have 3 edges, got {len(edges)}")
    return edges[0] * edges[1] * edges[2]


class SystemTable(_Table):
    """``[system]``: temperature, box, initial state and bead types."""

    kT_given: Real | None = Field(
        None, alias="kT", ge=0, description="thermal energy k_B T in kJ/mol"
    )
    temperature: Real | None = Field(None, ge=0, description="temperature in K")
    box: tuple[float, float, float] = Field(
        description="3 box edges in nm, or one number for a cubic box"
    )
    initial_state: PathString | None = Field(
        None, description="H5MD file with the initial positions (and velocities)"
    )
    beads: dict[str, BeadSpec] = Field(description="bead types, one table per type")

    @field_validator("box", mode="before")
    @classmethod
    def _box(cls, value: Any) -> Any:
        if not isinstance(value, bool) and isinstance(value, int | float):
            x = _finite_number(value)
            if x is None or x <= 0:  # name the key as written, not an edge the file lacks
                raise _Problem((), "must be a positive finite number (cubic box edge in nm)", value)
            value = [value] * 3
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise _Problem(
                (),
                "must be 3 box edges in nm, e.g. [10.0, 10.0, 10.0], or one number for a cubic box",
                value,
            )
        edges = []
        for i, edge in enumerate(value):
            x = _finite_number(edge)
            if x is None or x <= 0:
                raise _Problem((i,), "must be a positive finite number (box edge in nm)", edge)
            edges.append(x)
        return tuple(edges)

    @field_validator("beads", mode="before")
    @classmethod
    def _bead_names(cls, value: Any) -> Any:
        if not isinstance(value, dict):
            return value  # pydantic reports "must be a table"
        if not value:
            raise _Problem(
                (),
                "must define at least one bead type, e.g. [system.beads.A] with mass and count",
                show=False,
            )
        for name in value:
            if not isinstance(name, str) or not re.fullmatch(BEAD_NAME_PATTERN, name):
                raise _Problem(
                    (name,),
                    f"invalid bead type name; names must match {BEAD_NAME_PATTERN}",
                    show=False,
                )
        return value

    @model_validator(mode="after")
    def _checks(self) -> SystemTable:
        problems = []
        if self.kT_given is not None and self.temperature is not None:
            problems.append(
                _Problem(
                    ("temperature",),
                    "give exactly one of kT (kJ/mol) or temperature (K), not both",
                    self.temperature,
                )
            )
        elif self.kT_given is None and self.temperature is None:
            problems.append(
                _Problem(
                    ("kT",),
                    "missing; give exactly one of kT (thermal energy in kJ/mol, >= 0) or "
                    "temperature (K, >= 0)",
                    show=False,
                )
            )
        expected = [spec.expected_particles(self.box) for spec in self.beads.values()]
        total = sum(expected)
        if not math.isfinite(total) or total > MAX_PARTICLES:
            problems.append(
                _Problem(
                    ("beads",),
                    f"asks for {total:.3g} particles in a box of {_volume(self.box):.6g} nm^3; "
                    f"at most {MAX_PARTICLES} are allowed",
                    show=False,
                )
            )
        elif sum(round(x) for x in expected) == 0:
            name = next(iter(self.beads))
            problems.append(
                _Problem(
                    ("beads", name, "density"),
                    f"gives 0 particles in a box of {_volume(self.box):.6g} nm^3 "
                    "(round(density * volume), summed over bead types); the scene needs at "
                    "least one particle",
                    self.beads[name].density,
                )
            )
        _raise(problems)
        return self

    @property
    def kT(self) -> float:
        """Thermal energy k_B T in kJ/mol (from ``kT`` or ``temperature``)."""
        if self.kT_given is not None:
            return self.kT_given
        assert self.temperature is not None
        return BOLTZMANN_KJ_PER_MOL_K * self.temperature

    @property
    def temperature_K(self) -> float:
        """Temperature in K (from ``kT`` or ``temperature``)."""
        if self.temperature is not None:
            return self.temperature
        assert self.kT_given is not None
        return self.kT_given / BOLTZMANN_KJ_PER_MOL_K

    @property
    def volume(self) -> float:
        """Box volume in nm^3."""
        return _volume(self.box)

    @property
    def bead_types(self) -> tuple[str, ...]:
        """Bead type names in the order of the file."""
        return tuple(self.beads)

    @property
    def particle_counts(self) -> dict[str, int]:
        """Number of particles of each bead type in the box."""
        return {name: spec.n_particles(self.box) for name, spec in self.beads.items()}

    @property
    def n_particles(self) -> int:
        """Total number of particles in the box."""
        return sum(self.particle_counts.values())


# --------------------------------------------------------------------------------------------
# [model]


def _split_pair_key(key: Any) -> tuple[str, str] | None:
    """``("X", "Y")`` for a pair key ``"X-Y"`` of two valid bead names, else None."""
    if not isinstance(key, str):
        return None
    parts = key.split("-")
    if len(parts) != 2 or not all(re.fullmatch(BEAD_NAME_PATTERN, p) for p in parts):
        return None
    return parts[0], parts[1]


def _pair_key(value: Any) -> tuple[str, str]:
    parts = _split_pair_key(value)
    if parts is None:
        raise _Problem(
            (),
            'invalid pair key; write "X-Y" with X and Y bead type names '
            f"(each matching {BEAD_NAME_PATTERN})",
            show=False,
        )
    return (parts[0], parts[1]) if parts[0] <= parts[1] else (parts[1], parts[0])


#: A pair key ``"X-Y"`` read as the sorted tuple of the two bead names.
PairKey = Annotated[tuple[str, str], BeforeValidator(_pair_key)]


def pair_key_text(pair: tuple[str, str]) -> str:
    """The TOML key ``"X-Y"`` of a pair."""
    return f"{pair[0]}-{pair[1]}"


class PairSpec(_Table):
    """``[model.pairs."X-Y"]``: the DPD interaction of one unordered pair of bead types.

    ``a`` is None unless ``conservative = "groot_warren"``; ``friction_parallel`` is None unless
    ``friction = "groot_warren"``. After loading, ``cutoff`` is always set (the model's default
    cutoff when the pair gives none).
    """

    conservative: Literal["groot_warren", "none"] = Field(
        description="conservative force: groot_warren f(r) = a (1 - r/rc), or none"
    )
    a: Real | None = Field(
        None, ge=0, description="Groot-Warren repulsion in kJ/mol/nm, f(r) = a (1 - r/rc)"
    )
    friction: Literal["groot_warren", "none"] = Field(
        description="friction kernel: groot_warren gamma(r) = gamma0 (1 - r/rc)^2, or none"
    )
    friction_parallel: Real | None = Field(
        None, ge=0, description="parallel friction gamma0 in amu/ps, gamma0 (1 - r/rc)^2"
    )
    friction_perpendicular: Real = Field(
        0.0, ge=0, description="perpendicular friction in amu/ps, same (1 - r/rc)^2 weight"
    )
    cutoff: Real | None = Field(None, gt=0, description="cutoff of this pair in nm")

    @model_validator(mode="after")
    def _parameters(self) -> PairSpec:
        problems = []
        if self.conservative == "groot_warren" and self.a is None:
            problems.append(
                _Problem(
                    ("a",),
                    'missing; required with conservative = "groot_warren": a number >= 0 '
                    "(repulsion in kJ/mol/nm)",
                    show=False,
                )
            )
        if self.conservative == "none" and self.a is not None:
            problems.append(
                _Problem(("a",), 'only allowed with conservative = "groot_warren"', self.a)
            )
        if self.friction == "groot_warren" and self.friction_parallel is None:
            problems.append(
                _Problem(
                    ("friction_parallel",),
                    'missing; required with friction = "groot_warren": a number >= 0 '
                    "(parallel friction in amu/ps)",
                    show=False,
                )
            )
        if self.friction == "none":
            for key in ("friction_parallel", "friction_perpendicular"):
                if key in self.model_fields_set:
                    problems.append(
                        _Problem(
                            (key,),
                            'only allowed with friction = "groot_warren"',
                            getattr(self, key),
                        )
                    )
        _raise(problems)
        return self

    @property
    def has_friction(self) -> bool:
        """True if the pair has a friction (and so a random force) that is not zero."""
        return self.friction == "groot_warren" and (
            (self.friction_parallel or 0.0) > 0 or self.friction_perpendicular > 0
        )


class ModelTable(_Table):
    """``[model]``: the pair interactions, inline or from a saved CGModel file."""

    file: PathString | None = Field(None, description="a saved CGModel file")
    cutoff: Real | None = Field(None, gt=0, description="default pair cutoff in nm")
    table_points: StrictInt = Field(
        2001, ge=3, le=10**6, description="number of points of the tabulated forces"
    )
    pairs: dict[PairKey, PairSpec] = Field(
        default_factory=dict, description='one table per unordered pair of bead types, "X-Y"'
    )

    @field_validator("pairs", mode="before")
    @classmethod
    def _unique_pairs(cls, value: Any, info: ValidationInfo) -> Any:
        if not isinstance(value, dict):
            return value
        written: dict[tuple[str, str], str] = {}
        for key in value:
            parts = _split_pair_key(key)
            if parts is None:
                continue  # the key validator reports it
            pair = tuple(sorted(parts))
            if pair in written:
                raise _Problem(
                    (key,),
                    f'duplicate of "{written[pair]}": give each unordered pair of bead types once',
                    show=False,
                )
            written[pair] = key
        if isinstance(info.context, dict):
            info.context["pair_keys"] = written  # lets Scene name keys as they were written
        return value

    @model_validator(mode="after")
    def _file_or_pairs(self) -> ModelTable:
        problems = []
        if self.file is not None and "pairs" in self.model_fields_set:
            problems.append(
                _Problem(
                    ("pairs",),
                    "must be absent when model.file is given (the saved model defines the pairs)",
                    show=False,
                )
            )
        if self.file is None and self.cutoff is None:
            problems.append(
                _Problem(
                    ("cutoff",),
                    "missing; required unless model.file is given: a number > 0 "
                    "(default pair cutoff in nm)",
                    show=False,
                )
            )
        _raise(problems)
        if self.cutoff is not None:
            resolved = {
                key: pair
                if pair.cutoff is not None
                else pair.model_copy(update={"cutoff": self.cutoff})
                for key, pair in self.pairs.items()
            }
            object.__setattr__(self, "pairs", resolved)  # still being built: fill defaults
        return self

    def canonical(self) -> dict[str, Any]:
        out = self.model_dump(mode="json", by_alias=True, exclude_none=True, exclude={"pairs"})
        if self.pairs:
            out["pairs"] = {pair_key_text(k): v.canonical() for k, v in sorted(self.pairs.items())}
        return out

    def pair(self, a: str, b: str) -> PairSpec:
        """The interaction of bead types ``a`` and ``b``, in either order (KeyError if none)."""
        return self.pairs[(a, b) if a <= b else (b, a)]

    @property
    def max_cutoff(self) -> float | None:
        """Largest pair cutoff in nm (``cutoff`` if no pairs are given; None if neither)."""
        cutoffs = [p.cutoff for p in self.pairs.values() if p.cutoff is not None]
        if self.cutoff is not None:
            cutoffs.append(self.cutoff)
        return max(cutoffs) if cutoffs else None


# --------------------------------------------------------------------------------------------
# [dpd]


class ObservablesTable(_Table):
    """``[dpd.observables]``: what the engine measures during production."""

    rdf: StrictBool = Field(True, description="measure the radial distribution functions")
    rdf_bins: StrictInt = Field(100, ge=1, le=_INT_MAX, description="number of RDF bins")
    rdf_r_max: Real | None = Field(
        None,
        gt=0,
        description="RDF range in nm, default min(3 cutoff, 0.49 smallest box edge)",
    )
    rdf_interval: StrictInt = Field(10, ge=1, le=_INT_MAX, description="steps between RDF samples")
    msd: StrictBool = Field(True, description="measure the mean squared displacement")
    vacf: StrictBool = Field(True, description="measure the velocity autocorrelation")
    correlation_interval: StrictInt = Field(
        1, ge=1, le=_INT_MAX, description="steps between MSD/VACF samples"
    )
    correlation_lags: StrictInt = Field(
        200,
        ge=2,
        le=_INT_MAX,
        description="the longest MSD/VACF lag is correlation_lags - 1 samples",
    )
    correlation_linear_lags: StrictInt | None = Field(
        32,
        ge=16,
        le=_INT_MAX,
        description="MSD/VACF lags at the sampling resolution; beyond them a multiple-tau "
        "correlator (block averages, about 8 lags per doubling of the lag, a cost per sample "
        "independent of correlation_lags); none = every lag exactly (cost ~ correlation_lags)",
    )


TrajectoryField = Literal["position", "velocity", "force"]


class DpdTable(_Table):
    """``[dpd]``: integrator and run lengths of the DPD engine."""

    integrator: Literal["vv", "shardlow", "nve"] = Field(
        description="vv = Groot-Warren velocity Verlet, shardlow = Shardlow splitting, "
        "nve = no thermostat"
    )
    dt: TimeStep = Field(
        description='time step in ps, or "auto": the largest step of a short engine sweep over '
        "validate.sweep_dt whose errors stay within the MD noise (workflows that have an MD "
        "reference); steps and intervals stay step counts"
    )
    lambda_: Real = Field(
        0.5, alias="lambda", ge=0, le=1, description="Groot-Warren velocity-Verlet lambda"
    )
    steps: StrictInt = Field(ge=0, le=_INT_MAX, description="production steps")
    equilibration_steps: StrictInt = Field(
        0, ge=0, le=_INT_MAX, description="steps run and discarded before production"
    )
    threads: StrictInt = Field(0, ge=0, le=_INT_MAX, description="threads, 0 = all cores")
    thermo_interval: StrictInt = Field(
        10, ge=1, le=_INT_MAX, description="steps between thermodynamic samples"
    )
    trajectory_interval: StrictInt = Field(
        100, ge=0, le=_INT_MAX, description="steps between trajectory frames, 0 = no trajectory"
    )
    trajectory_store: tuple[TrajectoryField, ...] = Field(
        ("position", "velocity"),
        min_length=1,
        description="per-particle arrays written to the trajectory: position, velocity, force",
    )
    max_temperature_ratio: Real = Field(
        10.0,
        gt=1,
        description="runaway detection: stop when the kinetic kT exceeds this ratio times kT",
    )
    conservative_substeps: StrictInt = Field(
        1,
        ge=1,
        le=1000,
        description="velocity-Verlet substeps of the conservative force per step (shardlow, nve)",
    )
    sweep_at: Literal["start", "middle"] = Field(
        "start",
        description="shardlow: the pair sweep before the velocity-Verlet step (start, as "
        "LAMMPS) or at the midpoint of its drift (middle, B A O A B: configurational "
        "temperature closer to kT, kinetic temperature measured after the sweep)",
    )
    observables: ObservablesTable = Field(
        default_factory=ObservablesTable, description="observables measured in production"
    )

    @model_validator(mode="after")
    def _substeps_need_splitting(self) -> DpdTable:
        if self.conservative_substeps > 1 and self.sweep_at == "middle":
            raise _Problems(
                [
                    _Problem(
                        ("conservative_substeps",),
                        'must be 1 with sweep_at = "middle" (the sweep splits the one '
                        'velocity-Verlet step); use sweep_at = "start" to substep',
                        self.conservative_substeps,
                    )
                ]
            )
        if self.conservative_substeps > 1 and self.integrator == "vv":
            raise _Problems(
                [
                    _Problem(
                        ("conservative_substeps",),
                        'must be 1 with integrator = "vv" (its friction acts inside the '
                        'velocity-Verlet step); use integrator = "shardlow" to substep',
                        self.conservative_substeps,
                    )
                ]
            )
        return self

    @field_validator("trajectory_store")
    @classmethod
    def _distinct(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for i, item in enumerate(value):
            if item in value[:i]:
                raise _Problem(
                    (i,),
                    "duplicate entry; list each of position, velocity, force at most once",
                    item,
                )
        return value


# --------------------------------------------------------------------------------------------
# [md] and [mapping]


class StarMeltTable(_Table):
    """``[md.star_melt]``: a Grest–Kremer star melt in reduced LJ units (σ = 1 nm,
    ε = 1 kJ/mol, m = 1 amu, so τ = 1 ps): WCA between all beads, FENE bonds."""

    n_stars: StrictInt = Field(ge=1, le=10**6, description="number of stars")
    arms: StrictInt = Field(12, ge=1, le=1000, description="arms per star (functionality f)")
    beads_per_arm: StrictInt = Field(5, ge=1, le=10**4, description="beads per arm n")
    density: Real = Field(0.85, gt=0, le=1.5, description="monomer number density rho sigma^3")
    kT: Real = Field(1.0, gt=0, description="thermal energy k_B T in kJ/mol (= epsilon)")


class NeopentaneTable(_Table):
    """``[md.neopentane]``: TraPPE-UA neopentane at a liquid state point."""

    n_molecules: StrictInt = Field(ge=2, le=10**6, description="number of molecules")
    temperature: Real = Field(gt=0, description="temperature in K")
    density_kg_m3: Real = Field(gt=0, le=2000, description="mass density in kg/m^3")
    cutoff: Real = Field(1.4, gt=0, description="Lennard-Jones cutoff in nm")


class MdTable(_Table):
    """``[md]``: the OpenMM run (minimise, Langevin equilibration, momentum-conserving
    production) of one system, ``[md.star_melt]`` or ``[md.neopentane]``."""

    system: Literal["star_melt", "neopentane"] = Field(description="which system to build")
    star_melt: StarMeltTable | None = Field(None, description="star melt parameters")
    neopentane: NeopentaneTable | None = Field(None, description="neopentane parameters")
    dt: Real = Field(gt=0, description="MD time step in ps")
    equilibration_steps: StrictInt = Field(ge=0, le=_INT_MAX, description="Langevin steps")
    production_steps: StrictInt = Field(ge=1, le=_INT_MAX, description="production steps")
    friction: Real = Field(
        1.0,
        gt=0,
        description="Langevin collision rate of equilibration in 1/ps (a rate: the friction on "
        "an atom of mass m is m times it, in amu/ps; every other friction of a scene is a pair "
        "friction in amu/ps)",
    )
    production: Literal["nve", "nose_hoover"] = Field(
        "nve", description="production dynamics: nve (velocity Verlet) or nose_hoover"
    )
    collision_frequency: Real = Field(
        1.0, gt=0, description="Nose-Hoover collision frequency in 1/ps"
    )
    minimize: StrictBool = Field(True, description="minimise the energy before equilibration")
    cg_interval: StrictInt = Field(10, ge=1, le=_INT_MAX, description="steps between CG frames")
    atom_interval: StrictInt = Field(
        1000, ge=1, le=_INT_MAX, description="steps between atomistic frames"
    )
    thermo_interval: StrictInt = Field(
        100, ge=1, le=_INT_MAX, description="steps between energy/pressure samples"
    )
    checkpoint_interval: StrictInt = Field(
        10000, ge=1, le=_INT_MAX, description="production steps between checkpoints"
    )
    platform: Literal["CPU", "Reference", "CUDA", "OpenCL", "HIP"] = Field(
        "CPU", description="OpenMM platform"
    )
    threads: StrictInt = Field(0, ge=0, le=1024, description="CPU threads, 0 = OpenMM's default")
    precision: Literal["single", "mixed", "double"] = Field(
        "mixed", description="precision on GPU platforms"
    )
    drift_warning: Real = Field(
        0.01, gt=0, description="warn above this NVE energy drift in k_BT per atom per ns"
    )
    constraint_tolerance: Real = Field(
        1e-7,
        gt=0,
        lt=1,
        description="relative constraint tolerance of the integrators (OpenMM's 1e-5 makes "
        "a constrained NVE run drift)",
    )

    @model_validator(mode="after")
    def _system_table(self) -> MdTable:
        chosen = getattr(self, self.system)
        other = "neopentane" if self.system == "star_melt" else "star_melt"
        if chosen is None:
            raise _Problem(
                (self.system,),
                f'missing; md.system = "{self.system}" needs a [md.{self.system}] table',
                show=False,
            )
        if getattr(self, other) is not None:
            raise _Problem(
                (other,),
                f'must be absent with md.system = "{self.system}"',
                show=False,
            )
        return self


def _scheme_string(value: Any) -> Any:
    if not isinstance(value, str) or not value.strip() or "\x00" in value:
        raise _Problem(
            (), 'must be "molecule", "star_arms" or the path of a scheme JSON file', value
        )
    return value


#: A mapping scheme: a named scheme or a scheme file (a non-empty string).
SchemeString = Annotated[str, BeforeValidator(_scheme_string)]


class MappingTable(_Table):
    """``[mapping]``: atoms to beads and the bead pair forces kept for Green–Kubo."""

    scheme: SchemeString = Field(
        "molecule",
        description='"molecule" (one bead per molecule), "star_arms" (one bead per arm and '
        "one per core), or a scheme JSON file",
    )
    cg_cutoff: Real = Field(gt=0, description="bead pair distance in nm up to which F_IJ is kept")


class LjPairCoefficients(_Table):
    """``[trajectory.pair_potential.pairs."I-J"]``: the potential of one pair of atom types, in
    the trajectory's units: Lennard-Jones coefficients (as LAMMPS's ``pair_coeff I J epsilon
    sigma``) for style lj/wca, a table file (as ``pair_coeff I J file keyword`` of ``pair_style
    table``) for style table."""

    epsilon: Real | None = Field(
        None, ge=0, description="well depth in the trajectory's energy unit (lj, wca)"
    )
    sigma: Real | None = Field(
        None, gt=0, description="zero of the potential in the trajectory's length unit (lj, wca)"
    )
    table: PathString | None = Field(
        None,
        description="style table: a file of r, U, F (a LAMMPS pair_style table file with "
        "keyword, or three columns r U F), uniform in r, in the trajectory's units",
    )
    keyword: str | None = Field(
        None, min_length=1, description="section of a LAMMPS table file (none: 3-column file)"
    )


class PairPotentialTable(_Table):
    """``[trajectory.pair_potential]``: the atomistic pair potential, for pair forces without
    an OpenMM System (a LAMMPS run); values in the trajectory's units (``trajectory.units``).
    Atom types missing from ``pairs`` are read from the ``Pair Coeffs`` of a LAMMPS data
    topology."""

    style: Literal["lj", "wca", "table"] = Field(
        description="lj = 4 eps [(sigma/r)^12 - (sigma/r)^6] cut at cutoff; wca = the same cut "
        "at 2^(1/6) sigma and shifted; table = F(r) from a table file per pair, zero beyond its "
        "last r"
    )
    cutoff: Real | None = Field(
        None, gt=0, description="cutoff of style lj in the trajectory's length unit"
    )
    shift: StrictBool = Field(
        False, description="energy shifted to zero at the cutoff (pair_modify shift yes)"
    )
    exclude: Literal["none", "1-2", "1-3", "1-4"] = Field(
        "1-2",
        description="bonded atom pairs without pair force: 1-2 = bonded (special_bonds lj 0 1 "
        "1), 1-3, 1-4 (LAMMPS's default special_bonds lj 0 0 0) or none",
    )
    mixing: Literal["geometric", "arithmetic"] = Field(
        "geometric", description="mixing of cross pairs not in pairs (pair_modify mix)"
    )
    pairs: dict[PairKey, LjPairCoefficients] = Field(
        default_factory=dict,
        description='coefficients per pair of atom types, "I-J" (types as in the topology)',
    )

    @model_validator(mode="after")
    def _lj_needs_cutoff(self) -> PairPotentialTable:
        if self.style == "lj" and self.cutoff is None:
            raise _Problem(
                ("cutoff",),
                'missing; style = "lj" needs the cutoff (pair_style lj/cut r_c, in the '
                "trajectory's length unit)",
                show=False,
            )
        if self.style == "wca" and self.cutoff is not None:
            raise _Problem(
                ("cutoff",), 'style = "wca" is cut at 2^(1/6) sigma; remove cutoff', self.cutoff
            )
        if self.style == "table":
            if self.cutoff is not None:
                raise _Problem(
                    ("cutoff",), 'style = "table" ends at each table\'s last r; remove cutoff'
                )
            if not self.pairs:
                raise _Problem(
                    ("pairs",),
                    'missing; style = "table" needs a table per pair of atom types, '
                    'pairs."I-J" = {table = "file", keyword = "..."}',
                    show=False,
                )
        for key, pair in self.pairs.items():
            name = "-".join(key)
            if self.style == "table":
                if pair.table is None:
                    raise _Problem(("pairs", name, "table"), 'missing; style = "table"', show=False)
                given = [k for k in ("epsilon", "sigma") if getattr(pair, k) is not None]
                if given:
                    raise _Problem(
                        ("pairs", name, given[0]), 'is for style lj/wca; style = "table"'
                    )
            else:
                for k in ("table", "keyword"):
                    if getattr(pair, k) is not None:
                        raise _Problem(("pairs", name, k), 'is for style = "table" only')
                for k in ("epsilon", "sigma"):
                    if getattr(pair, k) is None:
                        raise _Problem(
                            ("pairs", name, k), f"missing; style = {self.style!r}", show=False
                        )
        return self


class TrajectoryTable(_Table):
    """``[trajectory]``: an existing atomistic trajectory to map (workflow
    ``from_trajectory``); any format MDAnalysis reads, with velocities and forces for the
    dynamic estimators."""

    file: PathString = Field(description="trajectory file (H5MD, TRR, LAMMPS dump, ...)")
    topology: PathString | None = Field(None, description="topology file MDAnalysis reads")
    system: PathString | None = Field(
        None, description="serialized OpenMM System XML with the non-bonded parameters"
    )
    units: Literal["lj", "real", "metal", "nm"] | None = Field(
        None,
        description="units of the file's numbers: lj (with sigma, epsilon, mass), real, metal "
        "(LAMMPS) or nm (nm, ps, kJ/mol, amu); default: as MDAnalysis reads the format, "
        "required for a LAMMPS dump",
    )
    sigma: Real | None = Field(None, gt=0, description="lj length unit sigma in nm")
    epsilon: Real | None = Field(None, gt=0, description="lj energy unit epsilon in kJ/mol")
    mass: Real | None = Field(None, gt=0, description="lj mass unit m in amu")
    frame_interval: Real | None = Field(
        None,
        gt=0,
        description="time between the file's frames in ps (tau for units = lj); required if "
        "the file stores no times (a LAMMPS dump)",
    )
    pair_potential: PairPotentialTable | None = Field(
        None, description="pair potential per atom-type pair, instead of an OpenMM System"
    )
    scheme: SchemeString = Field("molecule", description='"molecule", "star_arms" or a JSON file')
    cg_cutoff: Real = Field(gt=0, description="bead pair distance in nm up to which F_IJ is kept")
    stride: StrictInt = Field(1, ge=1, le=_INT_MAX, description="map every n-th frame")
    kT: Real = Field(gt=0, description="thermal energy k_B T of the trajectory in kJ/mol")
    pressure: Real | None = Field(
        None, description="MD pressure in kJ/mol/nm^3, for the pressure comparison"
    )

    @model_validator(mode="after")
    def _units_scales(self) -> TrajectoryTable:
        scales = {"sigma": self.sigma, "epsilon": self.epsilon, "mass": self.mass}
        if self.units == "lj":
            missing = [k for k, v in scales.items() if v is None]
            if missing:
                raise _Problem(
                    (missing[0],),
                    'missing; units = "lj" needs sigma (nm), epsilon (kJ/mol) and mass (amu)',
                    show=False,
                )
        else:
            given = [k for k, v in scales.items() if v is not None]
            if given:
                raise _Problem(
                    (given[0],),
                    'is the scale of units = "lj" only; set units = "lj" or remove it',
                    scales[given[0]],
                )
        if self.system is not None and self.pair_potential is not None:
            raise _Problem(
                ("pair_potential",),
                "give the pair forces once: trajectory.system (an OpenMM System XML) or "
                "trajectory.pair_potential",
                show=False,
            )
        return self


class RdfEstimateTable(_Table):
    """``[estimate.rdf]``: the target RDF of the mapped trajectory."""

    bins: StrictInt = Field(100, ge=4, le=100000, description="number of RDF bins")
    r_max: Real | None = Field(
        None, gt=0, description="RDF range in nm, default min(1.5 cutoff, 0.49 box edge)"
    )
    blocks: StrictInt = Field(5, ge=2, le=32, description="blocks behind the error bars")


class IbiTable(_Table):
    """``[estimate.ibi]``: iterative Boltzmann inversion with the built-in engine."""

    alpha: Real = Field(
        1.0,
        gt=0,
        le=1,
        description="update damping alpha, halved per bin where the update oscillates",
    )
    max_iterations: StrictInt = Field(20, ge=1, le=1000, description="iteration limit")
    steps: StrictInt = Field(
        20000, ge=100, le=_INT_MAX, description="production steps of the first iteration"
    )
    max_steps: StrictInt | None = Field(
        None,
        ge=100,
        le=_INT_MAX,
        description="longest production run of an iteration, default 2 x steps (runs double "
        "when the error's step is within the noise)",
    )
    max_total_steps: StrictInt | None = Field(
        None,
        ge=100,
        le=_INT_MAX,
        description="engine-step budget of all iterations (production and equilibration), "
        "default max_iterations x (steps + equilibration_steps): runs that grow do not add "
        "engine time",
    )
    equilibration_steps: StrictInt = Field(
        2000, ge=0, le=_INT_MAX, description="engine steps discarded per iteration"
    )
    dt: Real = Field(0.02, gt=0, description="engine time step of the IBI runs in ps")
    friction_parallel: Real = Field(
        10.0,
        gt=0,
        description="parallel DPD thermostat friction of the IBI runs in amu/ps (statics only)",
    )
    pressure_correction: StrictBool = Field(
        False, description="linear pressure correction toward the MD pressure"
    )
    smooth_window: StrictInt = Field(
        7,
        ge=0,
        le=1000,
        description="window in bins of the local-cubic (Savitzky-Golay) smoothing of the "
        "update, blended per bin with the raw update by its signal to noise (a bin whose update "
        "is many sigma keeps it), <= 3 = none",
    )

    @model_validator(mode="after")
    def _max_steps_not_below_steps(self) -> IbiTable:
        if self.max_steps is not None and self.max_steps < self.steps:
            raise _Problem(("max_steps",), f"must be >= steps ({self.steps})", self.max_steps)
        return self


class FmTable(_Table):
    """``[estimate.fm]``: force matching (MS-CG) with cubic B-splines."""

    knots: StrictInt = Field(24, ge=4, le=10000, description="number of spline knots")
    smoothing: Real = Field(0.0, ge=0, description="relative Tikhonov strength")
    r_min: Real = Field(0.0, ge=0, description="smallest distance of the basis in nm")


#: The most memory modes ``[estimate.friction] modes`` may ask for.
MAX_MEMORY_MODES = 8
#: The modes tried by ``modes = "auto"`` (the fit's selection rule picks the fewest that fit).
AUTO_MEMORY_MODES = 4


def _memory_modes(value: Any) -> Any:
    if value == "auto":
        return value
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_MEMORY_MODES:
        return value
    raise _Problem(
        (), f'must be "auto" or a whole number of memory modes from 1 to {MAX_MEMORY_MODES}', value
    )


#: ``modes``: a number of modes or "auto", checked before pydantic's union (whose errors would
#: name its tags instead of the key)
MemoryModesSetting = Annotated[int | Literal["auto"], BeforeValidator(_memory_modes)]
#: the keys of [estimate.friction] that only method = "memory" reads
MEMORY_KEYS = ("modes", "fit_max_lag_ps")


class FrictionTable(_Table):
    """``[estimate.friction]``: the pair friction of the CG model."""

    method: Literal["green_kubo", "memory", "given", "none"] = Field(
        "green_kubo",
        description="green_kubo = estimate from the pair forces; memory = the Green-Kubo "
        "friction and the pair memory kernel K(r, t) from the pair forces, the model carrying "
        "the kernel as exponential modes; given = the friction_* keys; none = no friction "
        "(statics only)",
    )
    modes: MemoryModesSetting = Field(
        "auto",
        description='method = "memory": the most exponential memory modes, n (at most n: '
        "the fit takes the fewest of 1 … n consistent with the kernel's block errors, so it "
        f"may choose fewer), or auto (the same rule up to {AUTO_MEMORY_MODES})",
    )
    fit_max_lag_ps: Real | None = Field(
        None,
        gt=0,
        description='method = "memory": the longest lag in ps the memory-kernel fit uses '
        "(default max_lag_ps; shorter leaves out a negative or noisy tail)",
    )
    friction_parallel: Real | None = Field(
        None, ge=0, description="given parallel friction in amu/ps"
    )
    friction_perpendicular: Real = Field(
        0.0, ge=0, description="given perpendicular friction in amu/ps"
    )
    bins: StrictInt = Field(20, ge=2, le=10000, description="distance bins of gamma(r)")
    max_lag_ps: Real = Field(1.0, gt=0, description="longest correlation time in ps")
    fit: Literal["weight", "spline"] = Field(
        "weight", description="weight = gamma0 (1 - r/r_c)^s, spline = smoothing spline"
    )
    plateau: Literal["first_flat", "maximum", "knee"] = Field(
        "first_flat",
        description="plateau rule of the running integral: first_flat (first lag where it "
        "stops rising within its noise), maximum (its largest value) or knee (where it grows "
        "least after the fast rise, for a slow tail without a flat plateau)",
    )

    @model_validator(mode="after")
    def _given_needs_friction(self) -> FrictionTable:
        if self.method == "given" and self.friction_parallel is None:
            raise _Problem(
                ("friction_parallel",),
                'missing; method = "given" needs friction_parallel (amu/ps)',
                show=False,
            )
        if self.method != "memory":
            # a default value is allowed (the canonical slices carry every key)
            for key in MEMORY_KEYS:
                if getattr(self, key) != type(self).model_fields[key].default:
                    raise _Problem(
                        (key,),
                        f'is only read with method = "memory" (method is "{self.method}"): '
                        'remove it or set method = "memory"',
                        getattr(self, key),
                    )
        if self.fit_max_lag_ps is not None and self.fit_max_lag_ps > self.max_lag_ps:
            raise _Problem(
                ("fit_max_lag_ps",),
                f"must be <= max_lag_ps ({self.max_lag_ps:g} ps): the kernel is measured only "
                "up to that lag",
                self.fit_max_lag_ps,
            )
        return self

    @property
    def estimates_friction(self) -> bool:
        """True when the friction is estimated from the pair forces (green_kubo, memory)."""
        return self.method in ("green_kubo", "memory")


class MemoryCorrectionTable(_Table):
    """``[estimate.memory_correction]``: the iterative memory reconstruction the model stage
    applies to a memory model (opt-in; mzdpd.estimators.memory_correction, docs/design.md
    §11.6). Its own table, so that the friction stage's cache key does not depend on it."""

    iterations: StrictInt = Field(
        0,
        ge=0,
        le=50,
        description='with estimate.friction.method = "memory": at most this many IOMK updates '
        "of the memory amplitudes from the CG VACF against the MD's, K <- K G_CG(t)/G_MD(t) "
        "with G the running integral of the VACF, each followed by a CG run; stops when "
        "|D_CG/D_MD - 1| is within its error. 0 (default) = none: the first-principles kernel. "
        "The model then carries a reconstruction (labelled so), a fit to the MD's dynamics",
    )
    ps: Real = Field(
        200.0,
        gt=0,
        description="ps of CG production per iteration (the MSD and VACF lags go to a fifth)",
    )
    dt: Real = Field(0.02, gt=0, description="engine time step of its runs in ps (Shardlow)")


class PressureTable(_Table):
    """``[estimate.pressure]``: the pressure correction the model stage applies after the
    structural route (mzdpd.estimators.ibi.pressure_matching; docs/design.md §5)."""

    route: Literal["none", "ramp", "volume"] = Field(
        "none",
        description="none; ramp = a linear ramp A (1 - r/r_c) on every pair, A driven by the "
        "MD pressure (Newton steps from the ramp's virial derivative) with IBI steps that "
        "restore g(r); volume = a volume term U0(V) whose -dU0/dV is fitted to the MD "
        "pressure at this state point (no forces; says nothing about compressibility)",
    )
    iterations: StrictInt = Field(6, ge=1, le=100, description="ramp: most engine runs")
    tolerance: Real = Field(
        0.05, gt=0, lt=1, description="ramp: relative pressure error that ends the iterations"
    )
    restore_structure: StrictBool = Field(
        True, description="ramp: an IBI step on g(r) with every pressure step"
    )
    relaxation: Real = Field(1.0, gt=0, le=1, description="ramp: factor on the Newton step of A")
    steps: StrictInt = Field(
        5000, ge=100, le=_INT_MAX, description="production steps of each engine run"
    )
    equilibration_steps: StrictInt = Field(
        500, ge=0, le=_INT_MAX, description="engine steps discarded before each run"
    )
    dt: Real = Field(0.02, gt=0, description="engine time step of the runs in ps (Shardlow)")


PotentialRoute = Literal["bi", "ibi", "fm"]


class EstimateTable(_Table):
    """``[estimate]``: from the mapped trajectory to the CG model (docs/design.md §5)."""

    potential: Literal["bi", "ibi", "fm", "best"] = Field(
        "bi",
        description="conservative potential of the model: bi, ibi, fm, or best = the route of "
        "compare with the lowest RDF error in a short engine run (ties within the errors broken "
        "by the D error)",
    )
    compare: tuple[PotentialRoute, ...] = Field(
        (),
        description="further potentials made and compared in the report (with potential = best: "
        "the candidates)",
    )
    select_ps: Real = Field(
        100.0,
        gt=0,
        description="potential = best: simulated time in ps of each candidate's selection run",
    )
    select_dt: Real = Field(
        0.02,
        gt=0,
        description="potential = best: time step in ps of the selection runs (Shardlow "
        "integrator, stable at the Green-Kubo friction)",
    )
    cutoff: Real | None = Field(
        None, gt=0, description="CG cutoff r_c in nm, default the mapping's cg_cutoff"
    )
    skip_ps: Real = Field(0.0, ge=0, description="MD time at the start left out, ps")
    rdf: RdfEstimateTable = Field(default_factory=RdfEstimateTable, description="target RDF")
    ibi: IbiTable = Field(default_factory=IbiTable, description="IBI settings")
    fm: FmTable = Field(default_factory=FmTable, description="force-matching settings")
    friction: FrictionTable = Field(default_factory=FrictionTable, description="friction")
    pressure: PressureTable = Field(
        default_factory=PressureTable, description="pressure correction of the model"
    )
    memory_correction: MemoryCorrectionTable = Field(
        default_factory=MemoryCorrectionTable,
        description="iterative memory reconstruction of a memory model (opt-in)",
    )

    @model_validator(mode="after")
    def _best_needs_candidates(self) -> EstimateTable:
        if self.potential == "best" and not self.compare:
            # a compare the file leaves out is missing, not empty: the message names a key the
            # file has, or says that it lacks one
            given = "compare" in self.model_fields_set
            raise _Problem(
                ("compare",),
                ("is empty" if given else "missing")
                + '; potential = "best" chooses among the routes of compare: list them, '
                'e.g. compare = ["bi", "ibi", "fm"]',
                show=False,
            )
        if self.memory_correction.iterations > 0 and self.friction.method != "memory":
            raise _Problem(
                ("memory_correction", "iterations"),
                f'corrects memory modes, and estimate.friction.method is "{self.friction.method}"'
                ': set method = "memory" or iterations = 0',
                self.memory_correction.iterations,
            )
        return self

    @property
    def routes(self) -> tuple[str, ...]:
        """The potential routes to make: the model's first, then those compared (with
        potential = best: the candidates of compare)."""
        first = () if self.potential == "best" else (self.potential,)
        return tuple(dict.fromkeys((*first, *self.compare)))


# "radial+transverse", "radial" and "rescaled" name friction variants of the model (both
# frictions, friction_parallel only, both rescaled), not quantities: they stay as they are
FrictionVariant = Literal["radial+transverse", "radial", "rescaled"]


class ToleranceTable(_Table):
    """``[validate.tolerances]``: the tolerances of the report's verdict (docs/design.md §7).

    A headline error ε ± σ *passes* when ε ≤ its tolerance τ; it *warns* when τ < ε ≤
    ``warn_factor`` × τ, or when ε − ``n_sigma`` σ ≤ τ (the excess is within the uncertainty:
    the run cannot tell); otherwise it *fails*. The speed-up passes at or above ``speedup_min``,
    warns between 1 and it, and fails below 1 (the CG model is slower than the MD)."""

    rdf_error: Real = Field(
        0.05, gt=0, description="tolerance of the RDF error ∫|g_CG − g_MD| dr / ∫g_MD dr"
    )
    diffusion_rel_error: Real = Field(
        0.10, gt=0, description="tolerance of |D_CG/D_MD − 1|, the diffusion coefficient"
    )
    vacf_error: Real = Field(
        0.10, gt=0, description="tolerance of the L1 error of the normalised VACF"
    )
    pressure_rel_error: Real = Field(
        0.05, gt=0, description="tolerance of |P_CG/P_MD − 1|, the virial pressure"
    )
    compressibility_rel_error: Real = Field(
        0.2,
        gt=0,
        description="tolerance of |κ_CG/κ_MD − 1|, the isothermal compressibility (a larger "
        "error only warns: the pressure routes fit P, not κ_T)",
    )
    speedup_min: Real = Field(
        10.0, gt=0, description="the smallest speed-up (MD CPU s/ps over CG CPU s/ps) that passes"
    )
    warn_factor: Real = Field(
        2.0, ge=1, description="an error up to warn_factor × its tolerance warns instead of failing"
    )
    n_sigma: Real = Field(
        2.0, ge=0, description="an error within n_sigma standard errors of its tolerance warns"
    )


class ValidateTable(_Table):
    """``[validate]``: what the validation compares and sweeps (docs/design.md §7)."""

    tolerances: ToleranceTable = Field(
        default_factory=ToleranceTable, description="tolerances of the report's verdict"
    )

    friction_variants: tuple[FrictionVariant, ...] = Field(
        ("radial+transverse", "radial", "rescaled"),
        min_length=1,
        description="friction variants run and compared: radial+transverse, radial, "
        "rescaled (friction scaled so that D_CG matches D_MD)",
    )
    sweep_integrators: tuple[Literal["vv", "shardlow"], ...] = Field(
        ("vv", "shardlow"), description="integrators of the error-against-run-time sweep"
    )
    sweep_dt: tuple[Real, ...] = Field(
        (),
        description="time steps of the sweep in ps, default dpd.dt x (0.5, 1, 2, 4); with "
        'dpd.dt = "auto" also the candidates it is chosen among (default 0.005 to 0.16 ps, '
        "doubling)",
    )
    sweep_ps: Real | None = Field(
        None,
        gt=0,
        description="simulated time of each sweep run in ps, default dpd steps x dt (for "
        'dpd.dt = "auto": x the smallest candidate)',
    )
    md_fractions: tuple[Real, ...] = Field(
        (0.125, 0.25, 0.5, 1.0),
        min_length=1,
        description="fractions of the MD trajectory for the estimator error-against-length table",
    )

    @field_validator("md_fractions")
    @classmethod
    def _fractions(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        for i, x in enumerate(value):
            if not 0 < x <= 1:
                raise _Problem((i,), "must be a fraction in (0, 1]", x)
        return value


# --------------------------------------------------------------------------------------------
# the scene


def _quote(pair: str) -> str:
    return f'"{pair}"'


class Scene(_Table):
    """A validated scene. Tables a workflow does not need may be None.

    ``source`` is the file the scene was read from. :meth:`slice` gives the canonical JSON-able
    dict of one table (for cache keys and provenance).
    """

    scene: SceneTable = Field(description="[scene] table: name, workflow and seed")
    system: SystemTable | None = Field(None, description="[system] table: box and bead types")
    model: ModelTable | None = Field(None, description="[model] table: pair interactions")
    dpd: DpdTable | None = Field(None, description="[dpd] table: the DPD engine run")
    md: MdTable | None = Field(None, description="[md] table: the OpenMM run")
    mapping: MappingTable | None = Field(None, description="[mapping] table: atoms to beads")
    trajectory: TrajectoryTable | None = Field(
        None, description="[trajectory] table: an existing trajectory to map"
    )
    estimate: EstimateTable | None = Field(None, description="[estimate] table: estimators")
    validate_: ValidateTable | None = Field(
        None, alias="validate", description="[validate] table: validation runs"
    )

    _source: str = PrivateAttr("<memory>")

    @model_validator(mode="after")
    def _cross_checks(self, info: ValidationInfo) -> Scene:
        needed = WORKFLOW_TABLES[self.scene.workflow]
        missing = [t for t in needed if getattr(self, t) is None]
        if missing:
            tables = ", ".join(f"[{t}]" for t in needed)
            raise _Problems(
                _Problem(
                    (t,),
                    f'missing; workflow "{self.scene.workflow}" needs the tables {tables}',
                    show=False,
                )
                for t in missing
            )
        context = info.context if isinstance(info.context, dict) else {}
        written: dict[tuple[str, str], str] = context.get("pair_keys", {})
        problems: list[_Problem] = []
        if self.system is not None and self.model is not None:
            problems += self._check_pairs(self.system, self.model, written)
        if self.dpd is not None and self.dpd.dt == "auto" and self.estimate is None:
            # "auto" is chosen against the MD reference the estimators read
            problems.append(
                _Problem(
                    ("dpd", "dt"),
                    f'"auto" needs an MD reference (workflow "mzdpd" or "from_trajectory"), '
                    f'not workflow "{self.scene.workflow}": give the time step in ps',
                    self.dpd.dt,
                )
            )
        if self.system is not None and self.dpd is not None:
            half = min(self.system.box) / 2
            r_max = self.dpd.observables.rdf_r_max
            if r_max is not None and r_max >= half:
                problems.append(
                    _Problem(
                        ("dpd", "observables", "rdf_r_max"),
                        f"must be < half the smallest box edge ({half:g} nm = "
                        f"{min(self.system.box):g} / 2)",
                        r_max,
                    )
                )
        source = self.mapping or self.trajectory
        if self.estimate is not None and source is not None:
            where = "mapping" if self.mapping is not None else "trajectory"
            cutoff = self.estimate.cutoff
            if cutoff is not None and cutoff > source.cg_cutoff:
                problems.append(
                    _Problem(
                        ("estimate", "cutoff"),
                        f"must be <= {where}.cg_cutoff ({source.cg_cutoff:g} nm): pair forces "
                        "are kept only within it",
                        cutoff,
                    )
                )
            friction = self.estimate.friction
            if self.dpd is not None and friction.method == "none" and self.dpd.integrator != "nve":
                problems.append(
                    _Problem(
                        ("estimate", "friction", "method"),
                        f'"none" leaves the CG model without a thermostat; dpd.integrator = '
                        f'"{self.dpd.integrator}" needs friction: use "green_kubo", "memory" or '
                        '"given"',
                        "none",
                    )
                )
        if self.model is not None and self.dpd is not None and self.dpd.integrator == "nve":
            for key, pair in self.model.pairs.items():
                if pair.has_friction:
                    name = written.get(key, pair_key_text(key))
                    problems.append(
                        _Problem(
                            ("dpd", "integrator"),
                            f"nve has no thermostat but model.pairs.{_quote(name)} has friction "
                            f"(friction_parallel = {pair.friction_parallel:g}, "
                            f"friction_perpendicular = {pair.friction_perpendicular:g}); set both "
                            "to 0 or use vv/shardlow",
                            "nve",
                        )
                    )
                    break
        _raise(problems)
        self._fill_defaults()
        return self

    @staticmethod
    def _check_pairs(
        system: SystemTable, model: ModelTable, written: dict[tuple[str, str], str]
    ) -> list[_Problem]:
        problems = []
        types = system.bead_types
        for key in model.pairs:
            name = written.get(key, pair_key_text(key))
            undefined = [t for t in dict.fromkeys(key) if t not in system.beads]
            if undefined:
                problems.append(
                    _Problem(
                        ("model", "pairs", name),
                        f'bead type "{undefined[0]}" is not defined in [system.beads]; '
                        f"defined bead types: {', '.join(types)}",
                        show=False,
                    )
                )
        if model.file is None:
            for i, a in enumerate(types):
                for b in types[i:]:
                    pair = (a, b) if a <= b else (b, a)
                    if pair not in model.pairs:
                        problems.append(
                            _Problem(
                                ("model", "pairs", pair_key_text(pair)),
                                "missing; every unordered pair of bead types needs a "
                                f"[model.pairs.{_quote(pair_key_text(pair))}] table "
                                "(or give model.file)",
                                show=False,
                            )
                        )
        half = min(system.box) / 2
        edges = f"({half:g} nm = {min(system.box):g} / 2)"
        if model.cutoff is not None and model.cutoff >= half:
            problems.append(
                _Problem(
                    ("model", "cutoff"),
                    f"must be < half the smallest box edge {edges}",
                    model.cutoff,
                )
            )
        for key, pair in model.pairs.items():
            if pair.cutoff is not None and pair.cutoff != model.cutoff and pair.cutoff >= half:
                problems.append(
                    _Problem(
                        ("model", "pairs", written.get(key, pair_key_text(key)), "cutoff"),
                        f"must be < half the smallest box edge {edges}",
                        pair.cutoff,
                    )
                )
        return problems

    def _fill_defaults(self) -> None:
        """Resolve defaults that depend on several tables (the scene is still being built)."""
        if self.scene.workflow in ("mzdpd", "from_trajectory") and self.validate_ is None:
            object.__setattr__(self, "validate_", ValidateTable())
        if self.estimate is not None and self.estimate.cutoff is None:
            source = self.mapping or self.trajectory
            if source is not None:
                estimate = self.estimate.model_copy(update={"cutoff": source.cg_cutoff})
                object.__setattr__(self, "estimate", estimate)
        if self.dpd is not None and self.dpd.observables.rdf_r_max is None and self.system:
            r_max = 0.49 * min(self.system.box)
            if self.model is not None and self.model.max_cutoff is not None:
                r_max = min(3.0 * self.model.max_cutoff, r_max)
            observables = self.dpd.observables.model_copy(update={"rdf_r_max": r_max})
            dpd = self.dpd.model_copy(update={"observables": observables})
            object.__setattr__(self, "dpd", dpd)

    @property
    def source(self) -> str:
        """The file the scene was read from (``"<memory>"`` if it was built from a dict)."""
        return self._source

    @property
    def tables(self) -> tuple[str, ...]:
        """Names of the top-level tables present in the scene."""
        return tuple(
            info.alias or name
            for name, info in type(self).model_fields.items()
            if getattr(self, name) is not None
        )

    def slice(self, name: str) -> dict[str, Any]:
        """The canonical JSON-able dict of top-level table ``name`` (keys as in TOML, sorted;
        defaults filled in, including those that depend on other tables).

        Feeding the slices back to :func:`~mzdpd.config.loader.parse_scene` gives the same scene.
        Raises KeyError if the scene has no such table.
        """
        fields = {info.alias or n: n for n, info in type(self).model_fields.items()}
        if name not in fields:
            raise KeyError(f"no top-level table {name!r}; tables: {', '.join(self.tables)}")
        table = getattr(self, fields[name])
        if table is None:
            raise KeyError(f"this scene has no [{name}] table")
        return json.loads(json.dumps(table.canonical(), sort_keys=True, allow_nan=False))
