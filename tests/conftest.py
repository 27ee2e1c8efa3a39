"""Shared test set-up: the hypothesis profile and the fixtures several test files use.

Hypothesis runs derandomized: the same examples on every run and machine, so a failure is
reproducible and CI does not flake. ``MZDPD_FUZZ_EXAMPLES=<n>`` is the hunt mode: fresh random
examples (and ``n`` of them in tests/test_fuzz_config.py) to look for new failures.
"""

from __future__ import annotations

import os

import numba
import pytest
from hypothesis import settings

settings.register_profile("mzdpd", derandomize=True, deadline=None, print_blob=True, database=None)
settings.register_profile("mzdpd-hunt", derandomize=False, deadline=None, print_blob=True)
settings.load_profile("mzdpd-hunt" if "MZDPD_FUZZ_EXAMPLES" in os.environ else "mzdpd")


@pytest.fixture(scope="module")
def one_numba_thread():
    """One numba thread for a module's tests: the CPU is shared, and two threads contending
    for it run the small systems of these tests up to 100x slower than one."""
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)
