"""Scene schema and loader (mzdpd.config)."""

from __future__ import annotations

import copy
import math
import pickle
import re
import tomllib
from pathlib import Path
from typing import Any

import pydantic
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mzdpd.cli import exit_status
from mzdpd.config import (
    WORKFLOW_TABLES,
    ConfigError,
    Scene,
    Workflow,
    format_key_path,
    format_value,
    load_scene,
    parse_scene,
)
from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "dpd_fluid.toml"
SRC = "configs/x.toml"


@pytest.fixture(scope="module")
def base() -> dict[str, Any]:
    with open(DEFAULT, "rb") as fh:
        return tomllib.load(fh)


def mutate(base: dict[str, Any], path: tuple, value: Any = None, *, delete: bool = False):
    data = copy.deepcopy(base)
    node = data
    for key in path[:-1]:
        node = node.setdefault(key, {})
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


def refused(data: Any, source: str = SRC) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_scene(data, source)
    err = info.value
    assert isinstance(err, Exception)
    assert exit_status(err) == 2  # the CLI exits with status 2 (bad input)
    assert err.errors and str(err) == err.errors[0]
    for line in err.errors:
        assert len(line.splitlines()) == 1 and "\n" not in line
        assert line.startswith(f"{source}: ")
    return err


# --------------------------------------------------------------------------------------------
# the default scene


def test_default_scene_loads_with_the_groot_warren_numbers():
    scene = load_scene(DEFAULT)
    assert isinstance(scene, Scene)
    assert scene.source == str(DEFAULT)
    assert scene.scene.name == "dpd_fluid"
    assert scene.scene.workflow == "dpd"
    assert scene.scene.seed == 2026
    assert scene.scene.output_dir == Path("runs/dpd_fluid")
    system = scene.system
    assert system.kT == 1.0
    assert system.temperature_K == pytest.approx(120.272, abs=1e-3)
    assert system.box == (10.0, 10.0, 10.0)
    assert system.volume == 1000.0
    assert system.initial_state is None
    assert system.bead_types == ("A",)
    assert system.beads["A"].mass == 1.0
    assert system.beads["A"].density == 3.0
    assert system.beads["A"].n_particles(system.box) == 3000
    assert system.particle_counts == {"A": 3000}
    assert system.n_particles == 3000
    model = scene.model
    assert model.file is None and model.cutoff == 1.0 and model.table_points == 2001
    assert list(model.pairs) == [("A", "A")]
    pair = model.pairs[("A", "A")]
    assert pair is model.pair("A", "A")
    assert pair.conservative == "groot_warren" and pair.a == 25.0
    assert pair.friction == "groot_warren" and pair.friction_parallel == 4.5
    assert pair.friction_perpendicular == 0.0 and pair.cutoff == 1.0
    dpd = scene.dpd
    assert dpd.integrator == "shardlow"
    assert dpd.dt == 0.04 and dpd.lambda_ == 0.5
    assert dpd.steps == 10000 and dpd.equilibration_steps == 2000
    assert dpd.trajectory_store == ("position", "velocity")
    obs = dpd.observables
    assert obs.rdf and obs.msd and obs.vacf
    assert obs.rdf_r_max == 3.0 and obs.rdf_bins == 100
    assert obs.correlation_lags == 200


def test_scene_is_frozen(base):
    scene = parse_scene(base, SRC)
    with pytest.raises(pydantic.ValidationError):
        scene.dpd.dt = 1.0
    with pytest.raises(pydantic.ValidationError):
        scene.model.pairs[("A", "A")].a = 1.0


def test_defaults_and_alternative_spellings(base):
    data = mutate(base, ("system", "kT"), delete=True)
    data["system"]["temperature"] = 300.0
    data["system"]["box"] = 12
    data["system"]["beads"]["B"] = {"mass": 2.0, "count": 10}
    data["model"]["pairs"]["B-A"] = dict(base["model"]["pairs"]["A-A"], cutoff=1.5)
    data["model"]["pairs"]["B-B"] = {"conservative": "none", "friction": "none"}
    data["dpd"] = {"integrator": "vv", "dt": 0.01, "steps": 5}
    scene = parse_scene(data, SRC)
    assert scene.system.kT == pytest.approx(300.0 * BOLTZMANN_KJ_PER_MOL_K)
    assert scene.system.temperature_K == 300.0
    assert scene.system.box == (12.0, 12.0, 12.0)
    assert scene.system.particle_counts == {"A": round(3.0 * 12**3), "B": 10}
    assert scene.scene.output_dir == Path("runs/dpd_fluid")
    # pairs are keyed by the sorted pair of names, whatever order the file used
    assert set(scene.model.pairs) == {("A", "A"), ("A", "B"), ("B", "B")}
    assert scene.model.pair("B", "A").cutoff == 1.5
    assert scene.model.pairs[("B", "B")].a is None
    assert scene.model.pairs[("B", "B")].cutoff == 1.0  # filled from model.cutoff
    assert scene.model.max_cutoff == 1.5
    dpd = scene.dpd
    assert dpd.lambda_ == 0.5 and dpd.equilibration_steps == 0
    assert dpd.threads == 0 and dpd.thermo_interval == 10 and dpd.trajectory_interval == 100
    assert dpd.max_temperature_ratio == 10.0
    assert dpd.observables.rdf_r_max == pytest.approx(min(3 * 1.5, 0.49 * 12))
    assert dpd.observables.rdf_interval == 10 and dpd.observables.correlation_interval == 1


def test_integers_are_accepted_for_floats_and_stored_as_floats(base):
    data = mutate(base, ("dpd", "dt"), 1)
    data["model"]["pairs"]["A-A"]["a"] = 25
    scene = parse_scene(data, SRC)
    assert type(scene.dpd.dt) is float and type(scene.model.pair("A", "A").a) is float
    assert scene.slice("model") == parse_scene(base, SRC).slice("model")


def test_intervals_larger_than_steps_are_allowed(base):
    data = mutate(base, ("dpd", "steps"), 5)
    data["dpd"]["trajectory_interval"] = 1000
    data["dpd"]["observables"]["rdf_interval"] = 1000
    assert parse_scene(data, SRC).dpd.steps == 5


def test_model_file_replaces_pairs(base):
    data = mutate(base, ("model",), {"file": "model.h5"})
    scene = parse_scene(data, SRC)
    assert scene.model.file == Path("model.h5") and scene.model.pairs == {}
    assert scene.dpd.observables.rdf_r_max == 3.0


def test_slices_are_canonical_json_and_round_trip(base):
    import json

    scene = parse_scene(base, SRC)
    slices = {name: scene.slice(name) for name in scene.tables}
    assert set(slices) == {"scene", "system", "model", "dpd"}
    for value in slices.values():
        assert json.loads(json.dumps(value)) == value
    assert slices["model"]["pairs"]["A-A"]["a"] == 25.0
    assert slices["dpd"]["lambda"] == 0.5
    again = parse_scene(slices, "again.toml")
    assert {name: again.slice(name) for name in again.tables} == slices
    with pytest.raises(KeyError):
        scene.slice("nope")


def test_workflow_registry_matches_the_literal():
    assert set(WORKFLOW_TABLES) == set(Workflow.__args__)
    for tables in WORKFLOW_TABLES.values():
        assert set(tables) <= set(Scene.model_fields)


# --------------------------------------------------------------------------------------------
# refusals: each names the key path


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        (("dpd", "dt"), -0.01, f"{SRC}: dpd.dt = -0.01: must be > 0 (time step in ps)"),
        (("dpd", "dt"), "0.04", f'{SRC}: dpd.dt = "0.04": must be a number'),
        (("dpd", "dt"), math.inf, f"{SRC}: dpd.dt = inf: must be a number"),
        (("dpd", "steps"), True, f"{SRC}: dpd.steps = true: must be an integer"),
        (("dpd", "steps"), 10.0, f"{SRC}: dpd.steps = 10.0: must be an integer"),
        (("dpd", "observables", "rdf"), 1, f"{SRC}: dpd.observables.rdf = 1: must be true or"),
        (("model", "cutoff"), 6.0, f"{SRC}: model.cutoff = 6.0: must be < half the smallest"),
        (("model", "pairs", "A-A", "cutoff"), 5.0, f'{SRC}: model.pairs."A-A".cutoff = 5.0:'),
        (
            ("model", "pairs", "A-A", "friction_parallel"),
            -4.5,
            f'{SRC}: model.pairs."A-A".friction_parallel = -4.5:',
        ),
        (("model", "pairs", "A-A", "a"), -1, f'{SRC}: model.pairs."A-A".a = -1: must be >= 0'),
        (
            ("model", "pairs", "A-A", "friction_perpendicular"),
            -1.0,
            "friction_perpendicular = -1.0",
        ),
        (("system", "kT"), -1.0, f"{SRC}: system.kT = -1.0: must be >= 0"),
        (("system", "temperature"), 300.0, f"{SRC}: system.temperature = 300.0: give exactly"),
        (("system", "beads", "A", "count"), 0, f"{SRC}: system.beads.A.count = 0: must be >= 1"),
        (("system", "beads", "A", "density"), -3.0, "system.beads.A.density = -3.0"),
        (("system", "box"), [10.0, 10.0], f"{SRC}: system.box = [10.0, 10.0]: must be 3 box"),
        (("system", "box"), [10.0, 0.0, 10.0], f"{SRC}: system.box[1] = 0.0: must be a positive"),
        (("system", "box"), True, f"{SRC}: system.box = true: must be 3 box edges"),
        (("dpd", "integrator"), "verlet", f'{SRC}: dpd.integrator = "verlet": must be one of'),
        (("dpd", "lambda"), 1.5, f"{SRC}: dpd.lambda = 1.5: must be >= 0 and <= 1"),
        (("dpd", "max_temperature_ratio"), 1.0, "dpd.max_temperature_ratio = 1.0: must be > 1"),
        (("dpd", "trajectory_store"), [], f"{SRC}: dpd.trajectory_store = []: must not be empty"),
        (("dpd", "trajectory_store"), ["position", "x"], 'dpd.trajectory_store[1] = "x"'),
        (("dpd", "observables", "rdf_r_max"), 5.0, "dpd.observables.rdf_r_max = 5.0: must be <"),
        (("dpd", "observables", "correlation_lags"), 1, "correlation_lags = 1: must be >= 2"),
        (("scene", "seed"), -1, f"{SRC}: scene.seed = -1: must be >= 0"),
        (("scene", "name"), "a/b", f'{SRC}: scene.name = "a/b": must be a string matching'),
        (
            ("scene", "workflow"),
            "full",
            f'{SRC}: scene.workflow = "full": must be one of "dpd", "from_trajectory", "md", '
            '"mzdpd", "static"',
        ),
        (("model", "table_points"), 2, f"{SRC}: model.table_points = 2: must be >= 3"),
        (("dpd", "dtt"), 0.04, f"{SRC}: dpd.dtt: unknown key; allowed keys here: integrator, dt,"),
        (("bogus",), {}, f"{SRC}: bogus: unknown key; allowed keys here: scene, system, model"),
        (("system", "beads", "A", "colour"), "red", f"{SRC}: system.beads.A.colour: unknown key"),
        (("model", "pairs", "A-A", "b"), 1.0, f'{SRC}: model.pairs."A-A".b: unknown key'),
        (("dpd", "observables", "rdff"), True, "dpd.observables.rdff: unknown key"),
        (("dpd", "lambda_"), 0.5, f"{SRC}: dpd.lambda_: unknown key; allowed keys here: "),
        (("dpd", "observables"), 3, f"{SRC}: dpd.observables = 3: must be a table"),
        (("system", "beads", "A-1"), {"mass": 1.0, "count": 1}, 'system.beads."A-1": invalid'),
    ],
)
def test_bad_values_are_refused_naming_the_key(base, path, value, expected):
    err = refused(mutate(base, path, value))
    assert expected in str(err)


def test_error_message_format_examples(base):
    err = refused(mutate(base, ("model", "cutoff"), 6.0))
    assert (
        str(err)
        == f"{SRC}: model.cutoff = 6.0: must be < half the smallest box edge (5 nm = 10 / 2)"
    )
    err = refused(mutate(base, ("dpd", "dtt"), 1.0))
    assert str(err).startswith(f"{SRC}: dpd.dtt: unknown key; allowed keys here: integrator, dt")
    assert 'did you mean "dt"' in str(err)
    err = refused(mutate(base, ("model", "pairs", "A-A", "a"), delete=True))
    assert str(err).startswith(f'{SRC}: model.pairs."A-A".a: missing; required')


def test_dpd_dt_auto_needs_an_md_reference_and_a_bad_dt_names_the_key(base):
    with open(ROOT / "configs" / "star_melt_small.toml", "rb") as fh:
        melt = tomllib.load(fh)
    assert parse_scene(mutate(melt, ("dpd", "dt"), "auto"), SRC).dpd.dt == "auto"
    # the dpd workflow has no MD to choose a time step against
    err = refused(mutate(base, ("dpd", "dt"), "auto"))
    assert str(err).startswith(f'{SRC}: dpd.dt = "auto": "auto" needs an MD reference')
    for bad in ("fast", "Auto", [0.02], 0, True):
        err = refused(mutate(melt, ("dpd", "dt"), bad))
        assert len(err.errors) == 1 and str(err).startswith(f"{SRC}: dpd.dt = ")
        assert 'or "auto"' in str(err)


def test_best_potential_without_candidates_names_compare_as_missing_or_empty():
    """potential = "best" needs estimate.compare: left out it is *missing* (the message must
    not name a key the file lacks as if it were there), given as [] it is *empty*."""
    with open(ROOT / "configs" / "star_melt_small.toml", "rb") as fh:
        melt = tomllib.load(fh)
    err = refused(mutate(melt, ("estimate", "compare"), delete=True))
    assert str(err).startswith(f'{SRC}: estimate.compare: missing; potential = "best"')
    err = refused(mutate(melt, ("estimate", "compare"), []))
    assert str(err).startswith(f'{SRC}: estimate.compare: is empty; potential = "best"')


def test_value_is_shortened(base):
    err = refused(mutate(base, ("dpd", "dt"), "x" * 500))
    value = str(err).split(" = ", 1)[1].split(": must", 1)[0]
    assert len(value) == 60 and value.endswith("...")


def test_typo_reports_the_unknown_key_before_the_missing_one(base):
    data = mutate(base, ("dpd", "dt"), delete=True)
    data["dpd"]["dtt"] = 0.04
    err = refused(data)
    assert str(err).startswith(f"{SRC}: dpd.dtt: unknown key")
    assert any(
        line.startswith(f'{SRC}: dpd.dt: missing; required: a number or "auto" (time step in ps')
        for line in err.errors
    )


def test_zero_particles_are_refused(base):
    err = refused(mutate(base, ("system", "beads", "A", "density"), 1e-4))
    assert str(err).startswith(f"{SRC}: system.beads.A.density = 0.0001: gives 0 particles")
    data = mutate(base, ("system", "beads", "A"), {"mass": 1.0, "count": 0})
    assert "system.beads.A.count = 0" in str(refused(data))


def test_too_many_particles_are_refused(base):
    err = refused(mutate(base, ("system", "beads", "A", "density"), 1e300))
    assert str(err).startswith(f"{SRC}: system.beads: asks for")


def test_kT_and_temperature(base):
    refused(mutate(base, ("system", "temperature"), 120.0))  # both
    err = refused(mutate(base, ("system", "kT"), delete=True))  # neither
    assert str(err).startswith(f"{SRC}: system.kT: missing; give exactly one of kT")


def test_count_or_density(base):
    err = refused(mutate(base, ("system", "beads", "A", "density"), delete=True))
    assert str(err).startswith(f"{SRC}: system.beads.A.count: missing; give exactly one")
    err = refused(mutate(base, ("system", "beads", "A", "count"), 3000))
    assert str(err).startswith(f"{SRC}: system.beads.A.density = 3.0: give exactly one")


def test_pair_with_undefined_bead_type(base):
    data = mutate(base, ("model", "pairs", "A-C"), base["model"]["pairs"]["A-A"])
    err = refused(data)
    assert str(err) == (
        f'{SRC}: model.pairs."A-C": bead type "C" is not defined in [system.beads]; '
        "defined bead types: A"
    )
    data = mutate(base, ("model", "pairs", "AA"), base["model"]["pairs"]["A-A"])
    assert str(refused(data)).startswith(f"{SRC}: model.pairs.AA: invalid pair key")


def two_types(base):
    data = mutate(base, ("system", "beads", "B"), {"mass": 1.0, "count": 10})
    pair = base["model"]["pairs"]["A-A"]
    data["model"]["pairs"].update({"A-B": pair, "B-B": pair})
    return data


def test_duplicate_unordered_pair(base):
    data = two_types(base)
    data["model"]["pairs"]["B-A"] = data["model"]["pairs"]["A-B"]
    assert str(refused(data)) == (
        f'{SRC}: model.pairs."B-A": duplicate of "A-B": give each unordered pair of bead types once'
    )


def test_missing_pair(base):
    parse_scene(two_types(base), SRC)
    data = two_types(base)
    del data["model"]["pairs"]["A-B"]
    assert str(refused(data)).startswith(f'{SRC}: model.pairs."A-B": missing; every unordered')
    data["model"] = {"file": "cg.h5"}  # a saved model needs no pairs
    parse_scene(data, SRC)


def test_pairs_and_file_are_exclusive(base):
    err = refused(mutate(base, ("model", "file"), "cg.h5"))
    assert str(err).startswith(f"{SRC}: model.pairs: must be absent when model.file is given")


def test_groot_warren_parameters_are_required(base):
    err = refused(mutate(base, ("model", "pairs", "A-A", "friction_parallel"), delete=True))
    assert str(err).startswith(f'{SRC}: model.pairs."A-A".friction_parallel: missing; required')
    data = mutate(base, ("model", "pairs", "A-A", "conservative"), "none")
    assert 'model.pairs."A-A".a = 25.0: only allowed' in str(refused(data))


def test_nve_with_friction_is_refused(base):
    err = refused(mutate(base, ("dpd", "integrator"), "nve"))
    assert str(err).startswith(f'{SRC}: dpd.integrator = "nve": nve has no thermostat')
    assert "set both to 0 or use vv/shardlow" in str(err)
    data = mutate(base, ("dpd", "integrator"), "nve")
    data["model"]["pairs"]["A-A"]["friction_parallel"] = 0.0
    assert parse_scene(data, SRC).dpd.integrator == "nve"


@pytest.mark.parametrize(
    ("path", "new"),
    [
        (("model", "pairs", "A-A", "gamma"), "friction_parallel"),
        (("model", "pairs", "A-A", "gamma_perpendicular"), "friction_perpendicular"),
        (("estimate", "friction", "gamma"), "friction_parallel"),
        (("estimate", "ibi", "gamma"), "friction_parallel"),
    ],
)
def test_old_friction_keys_name_their_new_key(base, path, new):
    """The keys renamed to the one friction vocabulary fail with one line naming the new key."""
    data = mutate(base, path, 4.5)
    lines = str(refused(data)).splitlines()
    where = ".".join(f'"{p}"' if "-" in p else p for p in path)
    assert any(
        line.startswith(f"{SRC}: {where}") and f'renamed: write "{new}"' in line for line in lines
    ), lines


def test_missing_tables(base):
    err = refused(mutate(base, ("dpd",), delete=True))
    assert str(err).startswith(f'{SRC}: dpd: missing; workflow "dpd" needs the tables')
    err = refused(mutate(base, ("scene",), delete=True))
    assert str(err).startswith(f"{SRC}: scene: missing; required: a table")


def test_top_level_must_be_a_table():
    assert str(refused([1, 2])).startswith(f"{SRC}: (top level) = [1, 2]: must be a table")


def test_messages_never_contain_line_breaks(base):
    data = mutate(base, ("dpd", "a\nb\u2028c\x85"), "x\ny\rz")
    with pytest.raises(ConfigError) as info:
        parse_scene(data, "weird\nname.toml")
    assert str(info.value).startswith("weird\\x0aname.toml: dpd.")
    assert all(len(line.splitlines()) == 1 for line in info.value.errors)


def test_config_error_pickles():
    err = ConfigError("a: b = 1: c", "a: d: missing; e")
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == "a: b = 1: c" and again.errors == err.errors


def test_format_helpers():
    assert format_key_path(("model", "pairs", "A-B", "a")) == 'model.pairs."A-B".a'
    assert format_key_path(("system", "box", 1)) == "system.box[1]"
    assert format_value(True) == "true" and format_value("s") == '"s"'
    assert format_value(2**1000).startswith("<integer of")
    assert len(format_value(list(range(1000)))) == 60


# --------------------------------------------------------------------------------------------
# files


def test_bad_toml_syntax_names_file_and_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[scene]\nname = "x"\nseed = = 3\n')
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    message = str(info.value)
    assert message.startswith(f"{path}: line 3")
    assert "invalid TOML syntax" in message and len(message.splitlines()) == 1


def test_unterminated_toml_names_a_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[scene]\nname = "x')
    with pytest.raises(ConfigError, match=r"bad\.toml: line \d+"):
        load_scene(path)


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert str(info.value).startswith(f"{path}: scene file not found")


def test_directory_and_binary_files(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_scene(tmp_path)
    path = tmp_path / "bin.toml"
    path.write_bytes(b"a = 1\n\xff\xfe")
    with pytest.raises(ConfigError, match=r"bin\.toml: line 2: not valid UTF-8"):
        load_scene(path)


def test_load_reports_the_path_as_given(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("configs").mkdir()
    text = DEFAULT.read_text().replace("dt = 0.04", "dt = -0.01")
    Path("configs/x.toml").write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scene("configs/x.toml")
    assert (
        str(info.value) == 'configs/x.toml: dpd.dt = -0.01: must be > 0 (time step in ps) or "auto"'
    )


# --------------------------------------------------------------------------------------------
# fuzz: any input gives a Scene or a one-line ConfigError naming a key path


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for key, value in node.items():
            out += _paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            out += _paths(value, (*prefix, i))
    return out


with open(DEFAULT, "rb") as _fh:
    _DEFAULT_DATA = tomllib.load(_fh)
_KEYS = sorted(
    {str(p[-1]) for p in _paths(_DEFAULT_DATA)}
    | {"output_dir", "temperature", "count", "file", "initial_state", "B", "A-B", "B-A", "C-A"}
)
_LEAVES = (
    st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.integers(min_value=-3, max_value=3000)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.sampled_from(["dpd", "vv", "nve", "shardlow", "none", "groot_warren", "position", ""])
    | st.datetimes()
    | st.none()
)
_KEY = st.sampled_from(_KEYS) | st.text(max_size=8)
_VALUES = st.recursive(
    _LEAVES,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEY, inner, max_size=4),
    max_leaves=12,
)


def _mutated(draw, base: dict[str, Any]) -> dict[str, Any]:
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        op = draw(st.sampled_from(["replace", "delete", "add"]))
        if op == "replace":
            parent[path[-1]] = draw(_VALUES)
        elif op == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(_KEY)] = draw(_VALUES)
        else:
            parent.append(draw(_VALUES))
    return data


def _check(data: Any) -> None:
    try:
        scene = parse_scene(data, "fuzz.toml")
    except ConfigError as err:
        assert err.errors
        for line in err.errors:
            assert isinstance(line, str) and len(line.splitlines()) == 1, line
            assert "internal error" not in line, line
            match = re.match(r"fuzz\.toml: (.+?)(?: = |: )", line)
            assert match and match.group(1).strip(), line
        return
    assert isinstance(scene, Scene)
    for name in scene.tables:
        scene.slice(name)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzz_only_config_errors(base, data):
    kind = data.draw(st.sampled_from(["mutation", "mutation", "random", "value"]))
    if kind == "mutation":
        scene_data = _mutated(data.draw, base)
    elif kind == "random":
        scene_data = data.draw(st.dictionaries(_KEY, _VALUES, max_size=5))
    else:
        scene_data = data.draw(_VALUES)
    _check(scene_data)


def _star_scene() -> dict[str, Any]:
    with open(ROOT / "configs" / "star_melt_small.toml", "rb") as fh:
        return tomllib.load(fh)


def test_best_route_is_the_default_of_the_star_scenes_and_needs_candidates():
    """estimate.potential = "best" picks among estimate.compare: the shipped star scenes use it,
    its routes are the candidates, and an empty compare is refused naming the key."""
    for name in ("star_melt_small.toml", "star_melt.toml"):
        scene = load_scene(ROOT / "configs" / name)
        assert scene.estimate.potential == "best"
        assert scene.estimate.routes == scene.estimate.compare and len(scene.estimate.routes) >= 2
    data = _star_scene()
    data["estimate"]["compare"] = []
    with pytest.raises(ConfigError, match=r"estimate\.compare.*best"):
        parse_scene(data, SRC)
    data["estimate"].update(potential="fm", compare=["bi", "fm"])
    assert parse_scene(data, SRC).estimate.routes == ("fm", "bi")


def test_ibi_run_length_settings():
    data = _star_scene()
    data["estimate"]["ibi"] = {"steps": 5000, "max_steps": 4000}
    with pytest.raises(ConfigError, match=r"estimate\.ibi\.max_steps.*>= steps"):
        parse_scene(data, SRC)
    data["estimate"]["ibi"] = {"steps": 5000}
    ibi = parse_scene(data, SRC).estimate.ibi
    assert ibi.alpha == 1.0 and ibi.max_steps is None and ibi.max_total_steps is None


# ---- [estimate.friction] method = "memory" ---------------------------------------------------

ESTIMATING = {
    "scene": {"name": "memory", "workflow": "mzdpd", "seed": 1},
    "md": {
        "system": "star_melt",
        "dt": 0.005,
        "equilibration_steps": 10,
        "production_steps": 100,
        "star_melt": {"n_stars": 4, "arms": 3, "beads_per_arm": 2},
    },
    "mapping": {"cg_cutoff": 2.0},
    "estimate": {"potential": "bi"},
    "dpd": {"integrator": "shardlow", "dt": 0.02, "steps": 100},
}


def memory_scene(**friction: Any) -> dict[str, Any]:
    data = copy.deepcopy(ESTIMATING)
    data["estimate"]["friction"] = {"method": "memory", **friction}
    return data


def test_memory_friction_defaults_to_auto_modes():
    fr = parse_scene(memory_scene(), SRC).estimate.friction
    assert fr.method == "memory" and fr.modes == "auto" and fr.fit_max_lag_ps is None
    assert fr.estimates_friction
    fr = parse_scene(memory_scene(modes=3, fit_max_lag_ps=0.25), SRC).estimate.friction
    assert fr.modes == 3 and fr.fit_max_lag_ps == 0.25
    assert not parse_scene(ESTIMATING, SRC).estimate.friction.method == "memory"


@pytest.mark.parametrize("value", ["two", 0, 9, True, 2.0, -1])
def test_bad_memory_modes_name_the_key(value):
    err = refused(memory_scene(modes=value))
    assert str(err).startswith(f"{SRC}: estimate.friction.modes = ")
    assert '"auto" or a whole number' in str(err) and "\n" not in str(err)


def test_memory_keys_are_refused_without_method_memory():
    data = memory_scene(modes=2)
    data["estimate"]["friction"]["method"] = "green_kubo"
    err = refused(data)
    assert str(err).startswith(f"{SRC}: estimate.friction.modes = 2: is only read with method")
    err = refused(memory_scene(fit_max_lag_ps=5.0, max_lag_ps=1.0))
    assert str(err).startswith(f"{SRC}: estimate.friction.fit_max_lag_ps = 5.0: must be <=")


def test_the_long_star_scene_is_the_quick_start_with_a_longer_md_and_memory():
    """configs/star_melt_small_long.toml (issue 15's scene for the D target) loads and
    validates, and is the quick start's system and mapping with 10x the NVE production, CG
    frames every 0.01 ps (the memory kernel's resolution) and the memory route; the
    validation's longer-scene note finds it beside the quick start."""
    from mzdpd.pipeline.stages.validate import longer_scene

    quick = load_scene(ROOT / "configs" / "star_melt_small.toml")
    long = load_scene(ROOT / "configs" / "star_melt_small_long.toml")
    assert long.md.star_melt == quick.md.star_melt and long.mapping == quick.mapping
    assert long.md.production_steps == 10 * quick.md.production_steps
    assert long.md.cg_interval * long.md.dt == pytest.approx(0.01)
    assert long.estimate.friction.method == "memory"
    assert long.dpd.steps * long.dpd.dt >= 0.5 * long.md.production_steps * long.md.dt
    assert longer_scene(str(ROOT / "configs" / "star_melt_small.toml")) == str(
        ROOT / "configs" / "star_melt_small_long.toml"
    )
    assert longer_scene(str(ROOT / "configs" / "star_melt.toml")) is None
