"""Validated gains of the safe vector field (spec §1–§4).

One dataclass holds every gain of the combined field F (32):

========  =========================================================  ======
symbol    meaning                                                    unit
========  =========================================================  ======
v_r       reference speed, ‖Φ‖ = ‖Ψ^h‖ = v_r                         m/s
k_G       convergence gain of G = (2/π)·atan(k_G·d)                  1/m
lam       safety margin λ: the safe set is D_O ≥ λ²/2                 m
B_in      barrier value below which Θ1 = 0 (29)                       m²
B_in0     barrier value above which Θ1 = 1 (29), B_in0 > B_in > 0     m²
k_B       gain of Θ2 = sat(k_B·C^h(p, Φ, t)) (30)                     s/m²
h         smoothing of D^h (10), h → 0⁺ recovers the min distance     –
M         skew-symmetric circulation matrix of T_O = M·∇D^h (18)      –
========  =========================================================  ======

Every rule is checked in one place, :meth:`FieldParams.__post_init__`; a bad
value raises :class:`ParameterError` naming the parameter and the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FieldParams", "ParameterError", "default_skew", "MARGIN_MODES"]

# The vehicle margin's modes (flightvf.vehicle_model.MarginPolicy): here, beside the other
# validated parameters, so that a file naming one (a campaign, a mission) is checked
# without importing the vehicle model and its compiled kernels.
MARGIN_MODES = ("none", "approach", "worst")


class ParameterError(ValueError):
    """A field parameter breaks a rule; ``.name`` is the parameter, ``.rule`` the rule."""

    def __init__(self, name: str, rule: str, value: object = None):
        self.name = name
        self.rule = rule
        self.value = value
        super().__init__(f"parameter {name!r}: {rule} (got {value!r})")


def default_skew(n: int) -> np.ndarray:
    """Block-diagonal of 90° rotations [[0, −1], [1, 0]] for even n (19)–(20).

    For even n this M is skew-symmetric *and* invertible, so T_O = M·∇D^h is
    never 0 when ∇D^h ≠ 0. For odd n no invertible skew matrix exists
    (det M = det Mᵀ = (−1)ⁿ det M ⇒ det M = 0), so there is no default.
    """
    if n % 2:
        raise ParameterError(
            "M", f"required for odd dimension n={n}: no invertible skew-symmetric matrix exists", n
        )
    M = np.zeros((n, n))
    for k in range(0, n, 2):
        M[k, k + 1] = -1.0
        M[k + 1, k] = 1.0
    return M


def _positive_finite(name: str, value: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, "must be a real number", value) from None
    if not math.isfinite(x):
        raise ParameterError(name, "must be finite (not NaN or inf)", value)
    if x <= 0.0:
        raise ParameterError(name, "must be > 0", value)
    return x


@dataclass(frozen=True, eq=False)
class FieldParams:
    """Gains of the safe vector field; see the module docstring for the table.

    ``M`` is ``None`` (use :func:`default_skew`, even n only) or an (n, n)
    skew-symmetric matrix, e.g. the paper's (21) in 3-D::

        FieldParams(M=[[0, -1, 0], [1, 0, 0], [0, 0, 0]])

    Use :meth:`skew` to get the validated M for a given dimension.
    """

    v_r: float = 1.0
    k_G: float = 2.0
    lam: float = 0.1
    B_in: float = 0.05
    B_in0: float = 0.1
    k_B: float = 10.0
    h: float = 0.2
    M: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        for name in ("v_r", "k_G", "lam", "B_in", "B_in0", "k_B", "h"):
            object.__setattr__(self, name, _positive_finite(name, getattr(self, name)))
        if not self.B_in0 > self.B_in:
            raise ParameterError("B_in0", f"must be > B_in = {self.B_in}", self.B_in0)
        if self.M is not None:
            try:
                M = np.array(self.M, dtype=float)
            except (TypeError, ValueError):
                raise ParameterError("M", "must be a square matrix of numbers", self.M) from None
            if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] < 2:
                raise ParameterError("M", "must be a square (n, n) matrix with n >= 2", self.M)
            if not np.all(np.isfinite(M)):
                raise ParameterError("M", "must be finite (not NaN or inf)", self.M)
            scale = max(1.0, float(np.max(np.abs(M))))
            if np.max(np.abs(M + M.T)) > 1e-9 * scale:
                raise ParameterError("M", "must be skew-symmetric (M = -M^T) (19)", self.M)
            if not np.any(M):
                raise ParameterError("M", "must not be the zero matrix", self.M)
            M.setflags(write=False)
            object.__setattr__(self, "M", M)

    @property
    def B_in_distance(self) -> float:
        """Euclidean distance equivalent of B_in: √(2·B_in + λ²) (spec §5)."""
        return math.sqrt(2.0 * self.B_in + self.lam**2)

    @property
    def B_in0_distance(self) -> float:
        """Euclidean distance equivalent of B_in0: √(2·B_in0 + λ²) (spec §5)."""
        return math.sqrt(2.0 * self.B_in0 + self.lam**2)

    def skew(self, n: int) -> np.ndarray:
        """The validated skew-symmetric M for dimension ``n`` (18)–(21).

        Raises :class:`ParameterError` if M is missing for odd n or has the
        wrong dimension.
        """
        if self.M is None:
            return default_skew(int(n))
        if self.M.shape != (n, n):
            raise ParameterError("M", f"must be ({n}, {n}) for dimension n={n}", self.M.shape)
        return self.M

    def with_clearance(self, lam: float, B_in: float, B_in0: float) -> FieldParams:
        """A copy with λ, B_in and B_in0 changed, those three validated as in
        ``__post_init__``; the other gains and M are this instance's, validated already,
        and carried over as they are. The vehicle margin inflates λ on every tick, where
        validating M again cost more than evaluating the field."""
        new = object.__new__(FieldParams)
        for name in self.__dataclass_fields__:
            object.__setattr__(new, name, getattr(self, name))
        for name, value in (("lam", lam), ("B_in", B_in), ("B_in0", B_in0)):
            object.__setattr__(new, name, _positive_finite(name, value))
        if not new.B_in0 > new.B_in:
            raise ParameterError("B_in0", f"must be > B_in = {new.B_in}", new.B_in0)
        return new

    def replace(self, **changes: object) -> FieldParams:
        """A copy with some fields changed (validated again)."""
        values = {k: getattr(self, k) for k in self.__dataclass_fields__}
        values.update(changes)
        return FieldParams(**values)  # type: ignore[arg-type]

    def __reduce__(self):
        # Rebuild through __init__ so that an unpickled copy is validated and read-only too.
        return (FieldParams, tuple(getattr(self, k) for k in self.__dataclass_fields__))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FieldParams):
            return NotImplemented
        scalars = ("v_r", "k_G", "lam", "B_in", "B_in0", "k_B", "h")
        if any(getattr(self, k) != getattr(other, k) for k in scalars):
            return False
        if self.M is None or other.M is None:
            return self.M is None and other.M is None
        return self.M.shape == other.M.shape and bool(np.all(self.M == other.M))

    __hash__ = None  # type: ignore[assignment]
