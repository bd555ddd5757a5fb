"""Session set-up shared by every test module."""

from __future__ import annotations

import signal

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


@pytest.fixture(scope="session", autouse=True)
def interruptible_children():
    """Child processes that the tests stop with SIGINT must not inherit it ignored.

    A shell starts a background job (``.ci/run &``) with SIGINT ignored, and an ignored
    signal stays ignored across exec: the campaign process then ignored the tests'
    SIGINT and finished with exit code 0 instead of 130. A handled signal is reset to
    the default at exec, so the children start as they would from a terminal.
    """
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
