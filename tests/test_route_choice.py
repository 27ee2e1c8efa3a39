"""The choice of ``estimate.potential = "best"`` (mzdpd.pipeline.stages.estimate.choose_route):
the lowest RDF error, ties within the errors' uncertainties broken by the D error."""

from __future__ import annotations

import math

import pytest

from mzdpd.estimators import EstimatorError
from mzdpd.pipeline.stages.estimate import choose_route


def row(route, rdf, rdf_err, d_err):
    return {
        "potential": route,
        "rdf_error": rdf,
        "rdf_error_err": rdf_err,
        "diffusion_rel_error": d_err,
    }


def test_lowest_rdf_error_wins_when_it_is_clear():
    route, reason = choose_route([row("bi", 0.10, 0.005, 0.1), row("ibi", 0.03, 0.005, 0.5)])
    assert route == "ibi"
    assert "lower than bi" in reason and "0.07" in reason  # by how much


def test_a_tie_within_the_uncertainties_goes_to_the_lower_d_error():
    """0.030 ± 0.004 and 0.034 ± 0.004 differ by 0.7 combined σ: tied; fm's D is closer."""
    rows = [row("ibi", 0.030, 0.004, 0.40), row("fm", 0.034, 0.004, 0.05), row("bi", 0.2, 0.004, 0)]
    route, reason = choose_route(rows)
    assert route == "fm" and "of ibi, fm tied" in reason  # bi (0.2) is not among the tied
    # the same gap with ten times smaller errors is no tie
    rows = [row("ibi", 0.030, 0.0004, 0.40), row("fm", 0.034, 0.0004, 0.05)]
    assert choose_route(rows)[0] == "ibi"


def test_unstable_runs_never_win_and_all_unstable_is_an_error():
    rows = [row("fm", math.nan, math.nan, math.nan), row("bi", 0.3, 0.01, math.nan)]
    assert choose_route(rows)[0] == "bi"
    with pytest.raises(EstimatorError, match=r"estimate\.potential"):
        choose_route([row("fm", math.nan, None, None)])
