"""Typed failures. Each message says what was wrong and how to fix the input.

The CLI maps them to exit codes (docs/design.md): ``ScenarioError``, ``PlanFileError`` and
``InfeasibleProblem`` -> 2, ``LinkError`` -> 3. ``SolverFailed`` is a bug or numerical breakdown, not a user error.
"""

from __future__ import annotations


class IsacError(Exception):
    """Base class of every error this package raises on purpose."""


class ScenarioError(IsacError, ValueError):
    """The scenario file is invalid; the message names the field (``radio.antennas: ...``)."""


class PlanFileError(IsacError, ValueError):
    """A plan folder's ``solution.npz`` / ``summary.json`` is missing, truncated or inconsistent;
    the message names the file and the array or key (``solution.npz: Rs: missing``)."""


class InfeasibleProblem(IsacError, ValueError):
    """The sensing threshold (or flight constraints) cannot be met.

    Attributes
    ----------
    gamma_max : float or None
        Largest feasible Gamma (linear) found where the problem was checked.
    where_m : tuple[float, float] or None
        Horizontal location [m] at which ``gamma_max`` is reached.
    """

    def __init__(self, message: str, *, gamma_max: float | None = None,
                 where_m: tuple[float, float] | None = None) -> None:
        super().__init__(message)
        self.gamma_max = gamma_max
        self.where_m = where_m


class SolverFailed(IsacError, RuntimeError):
    """The conic solver failed even after rescaling and retries."""


class LinkError(IsacError, RuntimeError):
    """MAVLink link failure: no heartbeat, timeout after retries, NACK, verification mismatch."""
