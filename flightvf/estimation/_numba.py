"""The one place where the cloud tracker's kernels are compiled.

``jit`` compiles a function with numba (``cache=True``: later processes load the
machine code from ``__pycache__``; ``error_model="numpy"``: a division by zero is
inf, as in numpy, instead of a Python exception check in every loop). No
``fastmath``: the kernels must give the numpy reference's numbers up to rounding,
and fastmath may reorder sums and assume no inf. Compilation is lazy (at the
first call); :func:`flightvf.estimation.cloud.warm_up` makes that first call at
tracker construction so that it never happens inside ``update``. Without numba the
kernels run as plain Python (correct, slow).

numba's cache of a function is invalidated by edits to *its own* file only: a kernel
that calls a kernel of another module keeps the callee it was compiled with. After
editing a ``cloud_*`` module, delete ``flightvf/estimation/__pycache__/*.nb[ic]``
(a changed signature otherwise fails at load; a changed body would run stale).
"""

from __future__ import annotations

try:  # numba is a dependency; the plain-Python kernels remain if it cannot be imported
    import numba
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None

AVAILABLE = numba is not None


def jit(fn):
    """``numba.njit(cache=True, nogil=True, error_model="numpy")`` or ``fn`` itself."""
    if numba is None:  # pragma: no cover
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
