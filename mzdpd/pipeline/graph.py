"""Stage graphs: what a workflow runs, what each stage needs, and which config keys it reads.

A :class:`Workflow` is a tuple of :class:`Stage` in an order where every stage comes after
the stages it needs. The graphs themselves live in the top-level ``workflows/`` folder (the
package ``mzdpd.workflows``); this module only says what a graph is and how the stages a
scene's outputs need are found.

A stage names the dotted config paths it reads (``"dpd"``, ``"estimate.rdf"``,
``"scene.seed"``): those values, the cache keys of its inputs and the stage's code version make
its cache key (docs/design.md §8), so changing a key reruns exactly the stages that read it and what
depends on them. ``needs`` may be a function of the scene, so a stage can do without an input
the scene makes unnecessary (no friction estimate when the friction is given).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mzdpd.config.errors import ConfigError

Needs = tuple[str, ...] | Callable[[Any], tuple[str, ...]]


@dataclass(frozen=True)
class Stage:
    """One stage: ``run`` is ``"module:function"``, called as ``function(context)`` with a
    :class:`mzdpd.pipeline.runner.StageContext`, returning a JSON-able summary dict.

    ``version`` is bumped when the stage's outputs change meaning for the same inputs, so old
    caches are not trusted. The SHA-256 of the source of the mzdpd code the ``run`` function
    can use (its slice, :mod:`mzdpd.pipeline.code_version`) enters the key, so a fix in that
    code reruns the stage (and a change elsewhere does not); ``libraries`` names distributions
    whose installed version enters it.
    ``resumable`` stages keep a half-finished folder for the next run to continue (MD
    checkpoints, IBI iterations); others start again from an empty folder.
    """

    name: str
    run: str
    needs: Needs = ()
    config: tuple[str, ...] = ()
    version: int = 1
    resumable: bool = False
    description: str = ""
    libraries: tuple[str, ...] = ()
    #: "<file>:<line>" of the workflow file line that made the stage (for load-time errors)
    defined_at: str = field(default="", compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.defined_at:
            object.__setattr__(self, "defined_at", _caller())

    def inputs(self, scene) -> tuple[str, ...]:
        return tuple(self.needs(scene)) if callable(self.needs) else tuple(self.needs)

    @property
    def module(self) -> str:
        """The module of the ``run`` entry point."""
        return self.run.partition(":")[0]

    def function(self) -> Callable[[Any], dict[str, Any]]:
        module, _, name = self.run.partition(":")
        return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Workflow:
    """A stage graph. ``default_outputs`` are the stages run when a scene names none;
    ``tables`` the scene tables (besides ``[scene]``) the workflow needs and
    ``optional_tables`` those it takes when given. The config reads ``name``, ``tables`` and
    ``optional_tables`` from the workflow file's text (:mod:`mzdpd.config.workflow_tables`),
    so in ``workflows/<name>.py`` they are literals."""

    name: str
    description: str
    stages: tuple[Stage, ...]
    default_outputs: tuple[str, ...]
    tables: tuple[str, ...] = ()
    optional_tables: tuple[str, ...] = ()
    defined_at: str = field(default="", compare=False, repr=False)
    _index: dict[str, Stage] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.defined_at:
            object.__setattr__(self, "defined_at", _caller())
        index = {s.name: s for s in self.stages}
        if len(index) != len(self.stages):
            raise ConfigError(f"{self.defined_at}: workflow {self.name}: duplicate stage names")
        object.__setattr__(self, "_index", index)

    @property
    def stage_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    def stage(self, name: str) -> Stage:
        try:
            return self._index[name]
        except KeyError:
            raise ConfigError(
                f"stage {name!r} is not in workflow {self.name!r}; its stages: "
                f"{', '.join(self.stage_names)}"
            ) from None

    def needed(self, scene, outputs: tuple[str, ...]) -> tuple[Stage, ...]:
        """The stages ``outputs`` need, themselves included, in graph order."""
        wanted: set[str] = set()
        todo = list(outputs)
        while todo:
            name = todo.pop()
            if name in wanted:
                continue
            wanted.add(name)
            todo.extend(self.stage(name).inputs(scene))
        return tuple(s for s in self.stages if s.name in wanted)

    def descendants(self, scene, names: set[str], among: tuple[Stage, ...]) -> set[str]:
        """``names`` and every stage of ``among`` that depends on one of them."""
        out = set(names)
        for stage in among:  # graph order: inputs come first
            if any(i in out for i in stage.inputs(scene)):
                out.add(stage.name)
        return out


def _caller() -> str:
    """ "<file>:<line>" of the code defining a stage or workflow: the line of a workflow file
    (``mzdpd.workflows.<name>``) if one is on the stack, else the first caller outside this
    module and the dataclass machinery."""
    frame = sys._getframe(2)
    first = ""
    while frame is not None:
        module = frame.f_globals.get("__name__", "")
        filename = frame.f_code.co_filename
        if module == "mzdpd.workflows" or (
            module.startswith("mzdpd.workflows.") and not module.rpartition(".")[2].startswith("_")
        ):
            return f"{filename}:{frame.f_lineno}"
        if not first and filename != __file__ and not filename.startswith("<"):
            first = f"{filename}:{frame.f_lineno}"
        frame = frame.f_back
    return first


def check_workflow(workflow: Workflow, name: str, path: str) -> None:
    """Every stage name a workflow refers to resolves: ``needs`` (where not a function of the
    scene) name earlier stages, ``default_outputs`` stages, ``run`` an existing function."""
    order = {s.name: i for i, s in enumerate(workflow.stages)}
    stages = ", ".join(workflow.stage_names)
    where = workflow.defined_at or path
    if workflow.name != name:
        raise ConfigError(f"{where}: workflow {workflow.name!r} is defined in {name}.py")
    for stage in workflow.stages:
        at = stage.defined_at or where
        for needed in stage.needs if not callable(stage.needs) else ():
            if needed not in order:
                raise ConfigError(
                    f"{at}: workflow {name}: stage {stage.name} needs {needed!r}, which is not a "
                    f"stage of the workflow (its stages: {stages})"
                )
            if order[needed] >= order[stage.name]:
                raise ConfigError(
                    f"{at}: workflow {name}: stage {stage.name} needs {needed}, which comes after "
                    "it: list the stages in an order where each comes after what it needs"
                )
        module, _, function = stage.run.partition(":")
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if not found or not function:
            raise ConfigError(
                f"{at}: workflow {name}: stage {stage.name} runs {stage.run!r}: no module "
                f'{module!r} (give run as "package.module:function")'
            )
    for output in workflow.default_outputs:
        if output not in order:
            raise ConfigError(
                f"{where}: workflow {name}: default output {output!r} is not a stage of the "
                f"workflow (its stages: {stages})"
            )


def _source_workflows() -> None:
    """Run from a source checkout (``python -m mzdpd.cli`` in the repository, so ``mzdpd`` is
    the source folder, not the installed package): register the top-level ``workflows/`` as
    ``mzdpd.workflows``, as the installed package maps it."""
    import importlib.util
    import sys

    import mzdpd

    folder = Path(mzdpd.__file__).resolve().parent.parent / "workflows"
    init = folder / "__init__.py"
    if "mzdpd.workflows" in sys.modules or not init.is_file():
        return
    spec = importlib.util.spec_from_file_location(
        "mzdpd.workflows", init, submodule_search_locations=[str(folder)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["mzdpd.workflows"] = module
    spec.loader.exec_module(module)


def load_workflow(name: str) -> Workflow:
    """The workflow ``name`` from ``workflows/<name>.py`` (package ``mzdpd.workflows``)."""
    try:
        importlib.import_module("mzdpd.workflows")
    except ModuleNotFoundError as exc:
        if exc.name != "mzdpd.workflows":
            raise
        _source_workflows()
    try:
        module = importlib.import_module(f"mzdpd.workflows.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"mzdpd.workflows.{name}":
            raise ConfigError(f"no workflow {name!r} in workflows/") from None
        raise
    workflow = module.WORKFLOW
    check_workflow(workflow, name, str(module.__file__))
    return workflow


def config_value(scene, path: str) -> Any:
    """The canonical JSON value of a dotted config path (``None`` where the scene has none)."""
    table, _, rest = path.partition(".")
    try:
        value: Any = scene.slice(table)
    except KeyError:
        return None
    for part in rest.split(".") if rest else ():
        if not isinstance(value, dict):
            return None
        value = value.get(part)
    return value


def library_versions(names: tuple[str, ...]) -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out
