"""The error tree of robot-hil: one base, a user-mistake branch and a run-time branch.

A leaf module: it imports nothing of the project, so ``controller``, ``plant_fmu`` and ``hil``
may all import it without a cycle (``plant_fmu`` imports only this module of ``controller``).

* :class:`RobotHilError` — base of every error the project raises on purpose;
* :class:`UserError` (also a ``ValueError``) — a bad file, flag or value: the command line
  prints one line and exits 2;
* :class:`RunError` (also a ``RuntimeError``) — a backend, plant or cabinet failure while
  running: one line, exit 1.

Every project error class keeps its name and its former builtin base (``except ValueError``
still catches a :class:`UserError`). ``exit_code`` is the ``robot-hil`` exit status when the
error ends a command; a class may set its own (errors that stop a bench before it ran keep 2).
"""

from __future__ import annotations

__all__ = ["RobotHilError", "UserError", "RunError"]


class RobotHilError(Exception):
    """Base of every error robot-hil raises on purpose (message: what and where)."""

    exit_code: int = 1


class UserError(RobotHilError, ValueError):
    """A mistake in the user's input (file, key, flag, value): one line, exit code 2."""

    exit_code = 2


class RunError(RobotHilError, RuntimeError):
    """A failure at run time (backend, plant, cabinet, bus): one line, exit code 1."""

    exit_code = 1
