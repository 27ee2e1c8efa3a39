"""One error base: every layer's error is an MzdpdError, the CLI maps them to exit statuses in
one table, and one ``one_line`` makes any message printable as one line."""

from __future__ import annotations

import pytest

from mzdpd import errors
from mzdpd.cli import EXIT_BAD_INPUT, EXIT_BLOW_UP, EXIT_INTERNAL, exit_status
from mzdpd.config import ConfigError
from mzdpd.dpd.engine import EngineError, SimulationBlowUp
from mzdpd.errors import MzdpdError, one_line
from mzdpd.estimators import EstimatorError
from mzdpd.export.errors import ExportError, OpenMMExportError
from mzdpd.io.errors import H5MDError, MzdpdIOError, OutputError, TableFileError
from mzdpd.mapping import MappingError
from mzdpd.md.errors import MDError
from mzdpd.model import ModelError
from mzdpd.model.cgmodel import ModelFileError

LAYER_ERRORS = (
    ConfigError,
    MzdpdIOError,
    H5MDError,
    OutputError,
    TableFileError,
    MappingError,
    MDError,
    ModelError,
    ModelFileError,
    EngineError,
    EstimatorError,
    ExportError,
    OpenMMExportError,
)


@pytest.mark.parametrize("kind", LAYER_ERRORS, ids=lambda k: k.__name__)
def test_every_layer_error_is_an_mzdpd_error_and_bad_input(kind):
    assert issubclass(kind, MzdpdError)
    assert exit_status(kind("x")) == EXIT_BAD_INPUT


def test_the_names_the_code_used_are_the_base_module_classes():
    assert ConfigError is errors.ConfigError and MDError is errors.MDError
    assert MappingError is errors.MappingError and EngineError is errors.EngineError
    assert EstimatorError is errors.EstimatorError and ModelError is errors.ModelError
    assert issubclass(ExportError, errors.ExportError)
    assert issubclass(OpenMMExportError, errors.ExportError)
    # the builtins they derived from before the base existed still catch them
    assert issubclass(EngineError, ValueError) and issubclass(MDError, RuntimeError)


def test_exit_statuses():
    assert exit_status(SimulationBlowUp(10, "temperature", "T = 9 kT", "smaller dt")) == 3
    assert EXIT_BLOW_UP == 3
    assert exit_status(PermissionError(13, "denied")) == EXIT_BAD_INPUT
    assert exit_status(KeyboardInterrupt()) == 130
    assert exit_status(ZeroDivisionError()) == EXIT_INTERNAL


def test_one_line_escapes_names_and_collapses_library_text():
    # a name the user wrote is shown exactly: breaks and control characters escaped
    assert one_line("a\nb\u2028c\x00  d") == "a\\x0ab\\u2028c\\x00  d"
    # a library message: whitespace runs are one space, what is left is escaped
    assert one_line(OSError("unable to open\n   file\x07"), collapse=True) == (
        "unable to open file\\x07"
    )
    for text in ("x\r\ny", "\x85", "\ud800", "tab\there"):
        for collapse in (False, True):
            line = one_line(text, collapse=collapse)
            assert len(line.splitlines()) <= 1
            line.encode("utf-8")
