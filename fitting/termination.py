"""How a local solve ended: one enumeration, with a message for each member.

`Termination` is the result code of the compiled solves (`fitting.lm` and the optimistix
solvers of `fitting.solvers`); its member's name is a fit's `status`
(`fitting.result.FitResult`). The codes are traced as integers inside the solve and decoded
on the host with `Termination(code)`; optimistix's own results are mapped onto it by name
(`fitting.solvers.termination_code`), so that no code depends on the order of another
library's members.

| member | message |
| --- | --- |
| `successful` | a convergence tolerance was met |
| `max_steps_reached` | the solve stopped at its step limit (`max_steps`) before any tolerance was met |
| `nonfinite` | non-finite values (inf or NaN) appeared in the solve |
| `nonlinear_divergence` | the iterates diverged |
| `singular` | a linear solve inside a step met a singular or ill-conditioned matrix |
| `linear_solve_failed` | an iterative linear solve inside a step broke down, stagnated, hit its condition limit or its step limit |
| `other` | a result this version does not know (a newer optimistix's) |
"""

from __future__ import annotations

import enum


class Termination(enum.IntEnum):
    """The result code of a local solve; `message` says what it means, `converged` whether
    a tolerance was met."""

    successful = 0, "a convergence tolerance was met"
    max_steps_reached = 1, ("the solve stopped at its step limit (`max_steps`) before any "
                            "tolerance was met")
    nonfinite = 2, "non-finite values (inf or NaN) appeared in the solve"
    nonlinear_divergence = 3, "the iterates diverged"
    singular = 4, "a linear solve inside a step met a singular or ill-conditioned matrix"
    linear_solve_failed = 5, ("an iterative linear solve inside a step broke down, stagnated, "
                              "hit its condition limit or its step limit")
    other = 6, "a result this version does not know (a newer optimistix's)"

    def __new__(cls, code: int, message: str):
        member = int.__new__(cls, code)
        member._value_ = code
        member.message = message
        return member

    @property
    def converged(self) -> bool:
        """Whether a tolerance was met (`converged` of the member's name)."""
        return converged(self.name)


NLOPT_CONVERGED = ("stopval_reached", "ftol_reached", "xtol_reached")
"""The statuses of an nlopt stage (`fitting.solvers.NLOPT_RESULTS`) that meet a criterion."""


def converged(status: str) -> bool:
    """Whether a fit of `status` (`FitResult.status`: a `Termination` name, or an nlopt
    stage's result) met a convergence criterion: `successful`, or one of `NLOPT_CONVERGED`.
    The one definition of convergence of every fit."""
    return status == Termination.successful.name or status in NLOPT_CONVERGED
