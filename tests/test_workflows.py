"""A workflow is defined in one file: its stages and the scene tables it needs; a stage name
that does not resolve is refused when the workflow is loaded, naming the file and line."""

from __future__ import annotations

import importlib.util
import sys

import pytest

from mzdpd.config import WORKFLOW_NAMES, WORKFLOW_TABLES, ConfigError, Scene
from mzdpd.config.schema import WORKFLOW_OPTIONAL_TABLES
from mzdpd.config.workflow_tables import read_workflow_tables, workflows_folder
from mzdpd.pipeline.graph import load_workflow

SCENE_TABLES = {info.alias or name for name, info in Scene.model_fields.items()}


def test_the_config_knows_every_workflow_file_and_its_tables():
    files = sorted(p.stem for p in workflows_folder().glob("[!_]*.py"))
    assert list(WORKFLOW_NAMES) == files
    for name in WORKFLOW_NAMES:
        workflow = load_workflow(name)
        assert workflow.name == name
        assert WORKFLOW_TABLES[name] == workflow.tables
        assert WORKFLOW_OPTIONAL_TABLES[name] == workflow.optional_tables
        assert set(workflow.tables) | set(workflow.optional_tables) <= SCENE_TABLES


GOOD_STAGE = 'Stage("a", "mzdpd.pipeline.stages.md:run")'


def _workflow_file(tmp_path, name, stages, default="a", tables='("md",)'):
    path = tmp_path / f"{name}.py"
    path.write_text(
        "from mzdpd.pipeline.graph import Stage, Workflow\n"
        "\n"
        "WORKFLOW = Workflow(\n"
        f'    name="{name}",\n'
        '    description="a test graph",\n'
        f"    tables={tables},\n"
        "    stages=(\n" + "".join(f"        {stage},\n" for stage in stages) + "    ),\n"
        f'    default_outputs=("{default}",),\n'
        ")\n"
    )
    return path


def _load(monkeypatch, path):
    """load_workflow of a workflow file outside workflows/, imported as mzdpd.workflows.<name>."""
    load_workflow("md")  # mzdpd.workflows is imported
    name = f"mzdpd.workflows.{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return load_workflow(path.stem)


def test_a_well_formed_file_loads_and_its_tables_are_read(tmp_path, monkeypatch):
    path = _workflow_file(tmp_path, "tiny", [GOOD_STAGE])
    assert _load(monkeypatch, path).stage_names == ("a",)
    tables = read_workflow_tables(path)
    assert (tables.name, tables.tables, tables.optional_tables) == ("tiny", ("md",), ())
    assert tables.source == f"{path}:3"


def test_a_dependency_that_does_not_resolve_names_file_and_line(tmp_path, monkeypatch):
    path = _workflow_file(
        tmp_path, "broken", [GOOD_STAGE, 'Stage("b", "mzdpd.pipeline.stages.md:run", ("rdff",))']
    )
    with pytest.raises(ConfigError) as err:
        _load(monkeypatch, path)
    assert str(err.value).startswith(f"{path}:9: workflow broken: stage b needs 'rdff', which")
    assert "its stages: a, b" in str(err.value)


def test_a_dependency_listed_after_the_stage_is_refused(tmp_path, monkeypatch):
    path = _workflow_file(
        tmp_path, "backwards", ['Stage("b", "mzdpd.pipeline.stages.md:run", ("a",))', GOOD_STAGE]
    )
    with pytest.raises(ConfigError, match=rf"^{path}:8: .*stage b needs a, which comes after"):
        _load(monkeypatch, path)


def test_an_unknown_default_output_or_entry_module_is_refused(tmp_path, monkeypatch):
    path = _workflow_file(tmp_path, "nodefault", [GOOD_STAGE], default="report")
    with pytest.raises(ConfigError, match=rf"^{path}:3: .*default output 'report' is not a"):
        _load(monkeypatch, path)
    path = _workflow_file(tmp_path, "norun", ['Stage("a", "mzdpd.pipeline.stages.nope:run")'])
    with pytest.raises(ConfigError, match=rf"^{path}:8: .*runs 'mzdpd.pipeline.stages.nope:run'"):
        _load(monkeypatch, path)


def test_tables_that_are_not_literals_are_refused_naming_the_line(tmp_path):
    path = _workflow_file(tmp_path, "computed", [GOOD_STAGE], tables="TABLES")
    with pytest.raises(ConfigError, match=rf"^{path}:3: tables must be written as a literal"):
        read_workflow_tables(path)
