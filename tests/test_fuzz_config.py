"""Fuzzing the scene loader (issue #6): whatever the file holds, ``load_scene`` returns a Scene
or raises :class:`ConfigError` whose every line names the offending key path; ``mzdpd check``
turns a refusal into exit status 2 and one line on stderr, never a traceback.

The documents are real TOML files written to disk: random trees, and mutations of every scene in
``configs/`` (and of a ``from_trajectory`` scene): keys deleted, values of the wrong type, NaN,
inf, negative, zero and huge numbers, unknown keys, a table where a value belongs and a value
where a table belongs, unicode and empty strings, and raw text edits of the files themselves.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from mzdpd.cli import exit_status, main
from mzdpd.config import ConfigError, Scene, format_key_path, load_scene, parse_scene
from mzdpd.errors import one_line

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").glob("*.toml"))
FUZZ = settings(
    max_examples=int(os.environ.get("MZDPD_FUZZ_EXAMPLES", "60")),  # more for a long hunt
    # derandomized unless hunting: the profile tests/conftest.py loads
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

FROM_TRAJECTORY = {
    "scene": {"name": "ft", "workflow": "from_trajectory", "seed": 1},
    "trajectory": {
        "file": "aa.h5md",
        "topology": "top.pdb",
        "system": "system.xml",
        "scheme": "molecule",
        "cg_cutoff": 1.2,
        "stride": 2,
        "kT": 2.5,
        "pressure": 0.1,
    },
    "estimate": {"potential": "ibi", "cutoff": 1.1, "friction": {"method": "green_kubo"}},
    "dpd": {"integrator": "shardlow", "dt": 0.01, "steps": 100},
    "validate": {"sweep_dt": [0.01, 0.02], "md_fractions": [0.5, 1.0]},
}


def _bases() -> dict[str, dict[str, Any]]:
    out = {}
    for path in CONFIGS:
        with open(path, "rb") as fh:
            out[path.name] = tomllib.load(fh)
    out["from_trajectory"] = FROM_TRAJECTORY
    return out


BASES = _bases()


# --------------------------------------------------------------------------------------------
# a TOML writer (tomllib only reads): every value tomllib can return, round-trips exactly


def to_toml(data: dict[str, Any]) -> str:
    """``data`` as a TOML document (tomli-w: nested dicts as [table] headers)."""
    return tomli_w.dumps(data)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


# --------------------------------------------------------------------------------------------
# strategies


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


_SCHEMA_KEYS = sorted(
    {str(k) for base in BASES.values() for path in _paths(base) for k in path}
    | {"output_dir", "outputs", "temperature", "count", "file", "initial_state", "B", "A-B"}
)
_TEXT = st.text(alphabet=st.characters(exclude_categories=["Cs"]), max_size=24) | st.sampled_from(
    ["", " ", "\t", "é", "Ω-Ω", "日本", "🙂", "a\nb", "\u2028", "\x7f", "..", "A-"]
)
_NUMBER = (
    st.integers(min_value=-(2**64), max_value=2**64)
    | st.sampled_from([0, -1, 1, 2**63 - 1, 2**63, -(2**63), 10**30, 10**400])
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([0.0, -0.0, -1.0, 1e-320, 1e300, -1e300, math.nan, math.inf, -math.inf])
)
_TIMES = st.datetimes() | st.dates() | st.times()
_LEAF = st.booleans() | _NUMBER | _TEXT | _TIMES
_KEYS = st.sampled_from(_SCHEMA_KEYS) | _TEXT
_TREE = st.recursive(
    _LEAF,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEYS, inner, max_size=4),
    max_leaves=16,
)
_TOP = st.dictionaries(
    st.sampled_from(["scene", "system", "model", "dpd", "md", "mapping", "trajectory"]) | _KEYS,
    st.dictionaries(_KEYS, _TREE, max_size=6) | _TREE,
    max_size=6,
)


def _get(data: Any, path: tuple) -> Any:
    for part in path:
        data = data[part]
    return data


def _set(data: Any, path: tuple, value: Any) -> None:
    _get(data, path[:-1])[path[-1]] = value


#: Dicts whose keys the user chooses (bead type names, pair keys): any new key is a new entry.
_FREE_TABLES = {("system", "beads"), ("model", "pairs")}


# --------------------------------------------------------------------------------------------
# checks


_SEGMENT = r'(?:[A-Za-z0-9_]+|"(?:[^"\\]|\\.)*")'
_KEY_PATH = re.compile(rf"(\(top level\)|{_SEGMENT}(?:\.{_SEGMENT}|\[\d+\])*)(?: = |: )")
_SYNTAX = re.compile(r"line \d+(?:, column \d+| \(end of file\))?: ")


def _parse_path(text: str) -> tuple:
    parts: list[Any] = []
    for m in re.finditer(rf"({_SEGMENT})|\[(\d+)\]", text):
        if m.group(2) is not None:
            parts.append(int(m.group(2)))
        elif m.group(1).startswith('"'):
            # one_line writes a control character as \xNN, JSON wants \u00NN; a \x after an
            # escaped backslash (a key holding "\x" itself) is no escape
            raw = re.sub(r"(?<!\\)((?:\\\\)*)\\x", r"\1\\u00", m.group(1))
            try:
                parts.append(json.loads(raw))
            except ValueError:
                parts.append(raw)  # an escaped key the check below compares as a prefix
        else:
            parts.append(m.group(1))
    return tuple(parts)


def _exists(data: Any, path: tuple) -> bool:
    node = data
    for part in path:
        if isinstance(node, dict):
            if part in node:
                node = node[part]
                continue
            if isinstance(part, str) and part.endswith('..."'):
                # a long key shortened in the message: match it as a prefix
                stem = part[1:-4]
                if any(isinstance(k, str) and k.startswith(stem[:30]) for k in node):
                    return True
            return False
        if isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
            continue
        return False
    return True


def _check_lines(err: ConfigError, source: str, data: Any = None) -> list[tuple]:
    """Every line of ``err`` is one line, starts with ``source`` and names a key path (or a
    line of the file, for a syntax error); returns the key paths named."""
    assert type(err) is ConfigError
    assert exit_status(err) == 2  # the CLI exits with status 2 (bad input)
    assert err.errors and str(err) == err.errors[0]
    prefix = one_line(source) + ": "
    named = []
    for line in err.errors:
        assert isinstance(line, str) and len(line.splitlines()) == 1, line
        line.encode("utf-8")  # printable on any terminal
        assert "internal error" not in line, line
        assert line.startswith(prefix), (line, prefix)
        rest = line[len(prefix) :]
        if _SYNTAX.match(rest) or data is None:
            continue
        m = _KEY_PATH.match(rest)
        assert m, f"no key path in: {line}"
        path = () if m.group(1) == "(top level)" else _parse_path(m.group(1))
        named.append(path)
        text = rest[m.end() :]
        if isinstance(data, dict) and path:
            if text.startswith("missing") or "missing;" in text:
                # a missing key: its table is there (or it is a top-level table)
                assert len(path) == 1 or path[0] in data, line
            else:
                assert _exists(data, path), f"names a key that is not in the file: {line}"
    return named


_FUZZ_ROOT: list[Path] = []


@pytest.fixture(scope="module", autouse=True)
def _fuzz_folder(tmp_path_factory):
    """Every example's scene goes below one pytest temporary folder (pytest keeps the last
    three runs' and removes older ones): a folder per example in /tmp itself left 13 000
    behind."""
    _FUZZ_ROOT.append(tmp_path_factory.mktemp("fuzz"))
    yield
    _FUZZ_ROOT.pop()


def _fuzz_root() -> Path:
    return _FUZZ_ROOT[-1]


def _load(text: str | bytes, name: str = "scene.toml") -> tuple[Path, Scene | ConfigError]:
    folder = Path(tempfile.mkdtemp(prefix="scene-", dir=_fuzz_root()))
    path = folder / name
    if isinstance(text, str):
        path.write_text(text, encoding="utf-8")
    else:
        path.write_bytes(text)
    try:
        return path, load_scene(path)
    except ConfigError as err:
        return path, err
    # any other exception propagates and fails the test with its traceback


def _check_document(data: dict[str, Any], must_name: tuple | None = None, exact: bool = False):
    """Write ``data`` as TOML, load it, check the outcome; returns the Scene or the error."""
    text = to_toml(data)
    assert _same(tomllib.loads(text), data), "tomli-w wrote another document"
    path, result = _load(text)
    if isinstance(result, Scene):
        for name in result.tables:
            json.dumps(result.slice(name), allow_nan=False)
        assert must_name is None, f"accepted although {format_key_path(must_name)} is invalid"
        return result
    named = _check_lines(result, str(path), data)
    if must_name is not None:
        want = one_line(format_key_path(must_name))
        first = str(result)[len(one_line(str(path))) + 2 :]
        if exact:
            assert first.startswith((want + " = ", want + ": ")), (want, str(result))
        else:
            assert any(p[: len(must_name)] == must_name for p in named) or first.startswith(want), (
                want,
                result.errors,
            )
    return result


# --------------------------------------------------------------------------------------------
# the writer and the real configs


def test_the_real_configs_load_and_round_trip_through_the_writer():
    assert len(CONFIGS) >= 4
    for name, data in BASES.items():
        scene = _check_document(copy.deepcopy(data))
        assert isinstance(scene, Scene), name
        again = parse_scene({t: scene.slice(t) for t in scene.tables}, name)
        assert {t: again.slice(t) for t in again.tables} == {
            t: scene.slice(t) for t in scene.tables
        }


# --------------------------------------------------------------------------------------------
# random documents


@FUZZ
@given(_TOP)
@example({"\\x": {}})  # a key holding a backslash and an x (once misread as an \x escape)
def test_random_documents_give_a_scene_or_a_one_line_error_naming_a_key(data):
    _check_document(data)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_random_tables_inside_a_real_scene(base, draw):
    data = copy.deepcopy(BASES[base])
    table = draw.draw(st.sampled_from(sorted(data)))
    data[table] = draw.draw(st.dictionaries(_KEYS, _TREE, max_size=6))
    _check_document(data)


# --------------------------------------------------------------------------------------------
# targeted mutations of the real scenes: each must be refused naming exactly the key changed


def _leaf_paths(data: dict[str, Any]) -> list[tuple]:
    return [p for p in _paths(data) if not isinstance(_get(data, p), dict | list)]


def _table_paths(data: dict[str, Any]) -> list[tuple]:
    return [p for p in _paths(data) if isinstance(_get(data, p), dict)]


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_value_of_no_valid_type_is_refused_naming_its_key(base, draw):
    data = copy.deepcopy(BASES[base])
    path = draw.draw(st.sampled_from(_leaf_paths(data)))
    _set(data, path, draw.draw(_TIMES | st.sampled_from([math.nan, math.inf, -math.inf])))
    _check_document(data, must_name=path, exact=True)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_table_where_a_value_belongs_is_refused_naming_its_key(base, draw):
    data = copy.deepcopy(BASES[base])
    path = draw.draw(st.sampled_from(_leaf_paths(data)))
    _set(data, path, draw.draw(st.dictionaries(_KEYS, _LEAF, max_size=3)))
    _check_document(data, must_name=path)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_value_where_a_table_belongs_is_refused_naming_its_key(base, draw):
    data = copy.deepcopy(BASES[base])
    path = draw.draw(st.sampled_from(_table_paths(data)))
    value = draw.draw(_LEAF | st.lists(_LEAF, max_size=3) | st.lists(st.just({}), max_size=2))
    _set(data, path, value)
    _check_document(data, must_name=path, exact=True)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_an_unknown_key_is_refused_naming_it(base, draw):
    data = copy.deepcopy(BASES[base])
    parent = draw.draw(st.sampled_from([(), *_table_paths(data)]))
    table = _get(data, parent)
    key = draw.draw(_TEXT.filter(lambda k: k not in _SCHEMA_KEYS))
    assume(key not in table)
    free = parent in _FREE_TABLES
    value = draw.draw(st.booleans() | _NUMBER if free else _LEAF)
    table[key] = value
    result = _check_document(data, must_name=(*parent, key))
    if not free:
        assert "unknown key" in " ".join(result.errors)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_random_string_is_accepted_or_refused_naming_its_key(base, draw):
    data = copy.deepcopy(BASES[base])
    paths = [p for p in _leaf_paths(data) if isinstance(_get(data, p), str)]
    path = draw.draw(st.sampled_from(paths))
    _set(data, path, draw.draw(_TEXT))
    result = _check_document(data)
    if isinstance(result, ConfigError):
        want = one_line(format_key_path(path))
        assert str(result).split(": ", 1)[1].startswith(want), (want, str(result))


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_number_out_of_range_is_accepted_or_refused_naming_a_key_of_the_file(base, draw):
    data = copy.deepcopy(BASES[base])
    paths = [
        p
        for p in _leaf_paths(data)
        if isinstance(_get(data, p), int | float) and not isinstance(_get(data, p), bool)
    ]
    path = draw.draw(st.sampled_from(paths))
    old = _get(data, path)
    new = draw.draw(_NUMBER | st.sampled_from([-old, old * 1e6, old / 1e9, -abs(old) - 1]))
    _set(data, path, new)
    result = _check_document(data)
    if isinstance(new, float) and not math.isfinite(new):
        assert isinstance(result, ConfigError)
        assert format_key_path(path) in str(result)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_deleting_keys_gives_a_scene_or_names_a_key(base, draw):
    data = copy.deepcopy(BASES[base])
    for _ in range(draw.draw(st.integers(1, 3))):
        paths = _paths(data)
        if not paths:
            break
        path = draw.draw(st.sampled_from(paths))
        parent = _get(data, path[:-1])
        del parent[path[-1]]
    _check_document(data)


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_several_mutations_at_once(base, draw):
    data = copy.deepcopy(BASES[base])
    for _ in range(draw.draw(st.integers(2, 5))):
        paths = _paths(data)
        if not paths:
            break
        path = draw.draw(st.sampled_from(paths))
        parent = _get(data, path[:-1])
        op = draw.draw(st.sampled_from(["replace", "delete", "add", "swap"]))
        if op == "replace":
            parent[path[-1]] = draw.draw(_TREE)
        elif op == "delete":
            del parent[path[-1]]
        elif op == "add" and isinstance(parent, dict):
            parent[draw.draw(_KEYS)] = draw.draw(_TREE)
        elif op == "add":
            parent.append(draw.draw(_LEAF))
        else:  # swap two values of the same scene
            other = draw.draw(st.sampled_from(_paths(data)))
            if other[: len(path)] != path and path[: len(other)] != other:
                a, b = _get(data, path), _get(data, other)
                _set(data, path, copy.deepcopy(b))
                _set(data, other, copy.deepcopy(a))
    _check_document(data)


# --------------------------------------------------------------------------------------------
# raw text and bytes: syntax errors, encodings, truncations


@FUZZ
@given(st.sampled_from(CONFIGS), st.data())
def test_edited_config_text_gives_a_scene_or_a_one_line_error(config, draw):
    text = config.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    op = draw.draw(st.sampled_from(["truncate", "drop", "duplicate", "insert", "replace"]))
    if op == "truncate":
        text = text[: draw.draw(st.integers(0, len(text)))]
    elif op == "drop":
        i = draw.draw(st.integers(0, len(lines) - 1))
        text = "".join(lines[:i] + lines[i + 1 :])
    elif op == "duplicate":
        i = draw.draw(st.integers(0, len(lines) - 1))
        text = "".join(lines[: i + 1] + lines[i:])
    elif op == "insert":
        i = draw.draw(st.integers(0, len(text)))
        text = text[:i] + draw.draw(_TEXT) + text[i:]
    else:
        i = draw.draw(st.integers(0, len(text) - 1))
        text = text[:i] + draw.draw(st.characters(exclude_categories=["Cs"])) + text[i + 1 :]
    path, result = _load(text)
    if isinstance(result, ConfigError):
        _check_lines(result, str(path))


@FUZZ
@given(
    st.binary(max_size=200) | st.sampled_from([b"\xff\xfe[scene]", b"\x00" * 10, b"\xef\xbb\xbf"])
)
def test_random_bytes_give_a_one_line_error(raw):
    path, result = _load(raw)
    assume(not isinstance(result, Scene))
    _check_lines(result, str(path))


def test_documents_that_are_not_tables_are_refused():
    for data in ([], 3, "x", None, [{"scene": {}}]):
        with pytest.raises(ConfigError) as info:
            parse_scene(data, "x.toml")  # type: ignore[arg-type]
        assert str(info.value).startswith("x.toml: (top level) = ")


# --------------------------------------------------------------------------------------------
# the command line: mzdpd check BADFILE


def _check_cli(path: Path) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["check", str(path)])
    return code, out.getvalue(), err.getvalue()


def _bad_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """Bad scene files and a word each error must contain."""
    base = BASES["dpd_fluid.toml"]
    files = {}

    def put(name: str, text: str | bytes, word: str) -> None:
        p = tmp / name
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        files[name] = (p, word)

    put("empty.toml", "", "scene")
    put("binary.toml", bytes(range(256)), "UTF-8")
    put("syntax.toml", "[scene\nname = 1\n", "line 1")
    nan = copy.deepcopy(base)
    nan["dpd"]["dt"] = math.nan
    put("nan.toml", to_toml(nan), "dpd.dt")
    typo = copy.deepcopy(base)
    typo["dpd"]["dtt"] = 0.01
    put("typo.toml", to_toml(typo), "dpd.dtt")
    swapped = copy.deepcopy(base)
    swapped["system"]["beads"] = 3
    put("swapped.toml", to_toml(swapped), "system.beads")
    unicode = copy.deepcopy(base)
    unicode["scene"]["name"] = "r\u00e9sum\u00e9\u2028run"
    put("unicode.toml", to_toml(unicode), "scene.name")
    (tmp / "folder.toml").mkdir()
    files["folder.toml"] = (tmp / "folder.toml", "directory")
    files["missing.toml"] = (tmp / "missing.toml", "not found")
    return files


def test_check_refuses_bad_files_with_one_line_and_exit_2(tmp_path):
    for name, (path, word) in _bad_files(tmp_path).items():
        code, out, err = _check_cli(path)
        assert code == 2, (name, out, err)
        assert out == "", name
        assert len(err.strip().splitlines()) == 1, (name, err)
        assert err.startswith(f"mzdpd: error: {path}"), (name, err)
        assert word in err, (name, err)
        assert "Traceback" not in err


def test_check_accepts_the_real_configs():
    for config in CONFIGS:
        code, out, err = _check_cli(config)
        assert code == 0 and err == "", (config, err)
        assert out.startswith(f"{config}: ok (") and len(out.strip().splitlines()) == 1


@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_check_on_mutated_scenes_exits_0_or_2_with_one_line(base, draw):
    data = copy.deepcopy(BASES[base])
    for _ in range(draw.draw(st.integers(1, 3))):
        path = draw.draw(st.sampled_from(_paths(data)))
        _set(data, path, draw.draw(_TREE))
    folder = Path(tempfile.mkdtemp(prefix="scene-", dir=_fuzz_root()))
    scene = folder / "scene.toml"
    scene.write_text(to_toml(data), encoding="utf-8")
    code, out, err = _check_cli(scene)
    if code == 0:
        assert err == "" and out.startswith(f"{scene}: ok (")
    else:
        assert code == 2, err
        assert len(err.splitlines()) == 1 and err.startswith(f"mzdpd: error: {scene}: "), err


def test_check_from_the_shell_prints_no_traceback(tmp_path):
    for name, (path, word) in _bad_files(tmp_path).items():
        if name not in ("nan.toml", "binary.toml", "missing.toml"):
            continue
        done = subprocess.run(
            [sys.executable, "-m", "mzdpd.cli", "check", str(path)],
            capture_output=True,
            text=True,
            check=False,
            timeout=120,
        )
        assert done.returncode == 2, (name, done.stderr)
        assert done.stdout == ""
        assert "Traceback" not in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and word in done.stderr, done.stderr


@pytest.mark.parametrize("depth", [33, 450, 600, 20000])
@pytest.mark.parametrize("kind", ["array", "inline_table", "table_header"])
def test_deeply_nested_documents_are_refused_naming_a_line_or_key(depth, kind):
    if kind == "array":
        text = '[scene]\nname = "x"\nworkflow = ' + "[" * depth + "]" * depth + "\n"
    elif kind == "inline_table":
        text = '[scene]\nname = "x"\nworkflow = ' + "{a = " * depth + "1" + "}" * depth + "\n"
    else:
        text = "[scene." + ".".join(["a"] * depth) + "]\nb = 1\n"
    path, result = _load(text)
    assert isinstance(result, ConfigError)
    _check_lines(result, str(path), tomllib.loads(text) if depth < 400 else None)
    assert "scene" in str(result) or "line 3" in str(result), str(result)
