"""mzdpd.config: schema and loading of scenes (docs/design.md §8).

A scene is a TOML file validated completely, before anything runs, into frozen typed objects::

    from mzdpd.config import load_scene
    scene = load_scene("configs/dpd_fluid.toml")
    scene.dpd.dt, scene.system.kT, scene.model.pair("A", "A").a

Every problem raises :class:`ConfigError` with a one-line message naming the file and key.
"""

from mzdpd.config.errors import ConfigError
from mzdpd.config.loader import format_key_path, format_value, load_scene, parse_scene
from mzdpd.config.schema import (
    WORKFLOW_NAMES,
    WORKFLOW_TABLES,
    BeadSpec,
    DpdTable,
    ModelTable,
    ObservablesTable,
    PairSpec,
    Scene,
    SceneTable,
    SystemTable,
    Workflow,
)

__all__ = [
    "WORKFLOW_NAMES",
    "WORKFLOW_TABLES",
    "BeadSpec",
    "ConfigError",
    "DpdTable",
    "ModelTable",
    "ObservablesTable",
    "PairSpec",
    "Scene",
    "SceneTable",
    "SystemTable",
    "Workflow",
    "format_key_path",
    "format_value",
    "load_scene",
    "parse_scene",
]
