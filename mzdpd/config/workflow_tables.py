"""The workflows a scene may name, the tables each needs, from ``workflows/`` (docs/design.md §8).

A workflow is defined in one place, its file ``workflows/<name>.py``::

    WORKFLOW = Workflow(
        name="md",
        tables=("md", "mapping"),          # the scene tables it needs besides [scene]
        optional_tables=(),                # tables it takes, their defaults applying if absent
        stages=(...),
        ...
    )

The config layer sits below the pipeline and must not import the workflows (they import the
pipeline), so it reads these three literals from the files' syntax trees: the file names give
the allowed ``scene.workflow`` values and the literals the tables each needs.
"""

from __future__ import annotations

import ast
import functools
from dataclasses import dataclass
from pathlib import Path

from mzdpd.config.errors import ConfigError


@dataclass(frozen=True)
class WorkflowTables:
    """What the config needs to know of one workflow: its name and tables."""

    name: str
    tables: tuple[str, ...]
    optional_tables: tuple[str, ...]
    source: str  # "<file>:<line>" of its WORKFLOW definition


def workflows_folder() -> Path:
    """The folder of the stage graphs: the top-level ``workflows/`` of a source tree, or
    ``mzdpd/workflows/`` where the package is installed."""
    package = Path(__file__).resolve().parent.parent
    for folder in (package.parent / "workflows", package / "workflows"):
        if (folder / "__init__.py").is_file():
            return folder
    raise ConfigError(f"no workflows folder next to {package} (the stage graphs of mzdpd)")


def _literal(node: ast.expr, what: str, where: str) -> tuple[str, ...] | str:
    try:
        value = ast.literal_eval(node)
    except ValueError:
        raise ConfigError(f"{where}: {what} must be written as a literal") from None
    if isinstance(value, str) and what == "name":
        return value
    if not isinstance(value, tuple) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: {what} must be a tuple of table names")
    return value


def read_workflow_tables(path: Path) -> WorkflowTables:
    """The name and tables of the ``WORKFLOW = Workflow(...)`` definition in ``path``."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and any(isinstance(t, ast.Name) and t.id == "WORKFLOW" for t in node.targets)
            and isinstance(node.value, ast.Call)
        ):
            where = f"{path}:{node.lineno}"
            keywords = {k.arg: k.value for k in node.value.keywords if k.arg}
            for needed in ("name", "tables"):
                if needed not in keywords:
                    raise ConfigError(f"{where}: WORKFLOW = Workflow(...) needs {needed}=")
            name = _literal(keywords["name"], "name", where)
            if name != path.stem:
                raise ConfigError(f"{where}: workflow name {name!r} is not its file name")
            optional = keywords.get("optional_tables")
            return WorkflowTables(
                name=name,
                tables=_literal(keywords["tables"], "tables", where),
                optional_tables=() if optional is None else _literal(optional, "tables", where),
                source=where,
            )
    raise ConfigError(f"{path}: defines no WORKFLOW = Workflow(...)")


@functools.cache
def workflow_tables() -> dict[str, WorkflowTables]:
    """Every workflow of ``workflows/`` (files not starting with ``_``), by name."""
    folder = workflows_folder()
    out = {}
    for path in sorted(folder.glob("*.py")):
        if not path.name.startswith("_"):
            out[path.stem] = read_workflow_tables(path)
    return out
