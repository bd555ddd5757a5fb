"""Session set-up shared by every test module."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile the numba kernels once, into their on-disk cache, before any test runs.

    On a fresh checkout nothing is cached yet: the anonymous-cloud tracker's kernels take
    about 30 s to compile. A commander or simulator process started by a flight test
    would otherwise pay that inside the test's time budget (and two processes starting
    together would both compile). Later processes load the cache in about 0.5 s.
    """
    from flightvf.estimation.cloud import warm_up

    warm_up()
    yield
