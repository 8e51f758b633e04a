"""Backends chosen by name, imported lazily (python-can style).

Built in: ``fmu`` (the plant FMU in-process), ``cabinet`` (the virtual servo cabinet over CAN +
RS232) and ``drives`` (the same client on real CiA 402 drives). Third parties register more through the
``robot_hil.backends`` entry-point group (``name = "package.module:Class"``); every backend
subclasses :class:`hil.io.BackendABC`.
"""

from __future__ import annotations

import importlib
from importlib import metadata
from typing import Any
from controller.errors import UserError

from hil.io import BackendABC

BACKENDS: dict[str, str] = {
    "fmu": "hil.backends.fmu:FmuBackend",
    "cabinet": "hil.backends.cabinet:CabinetBackend",
    "drives": "hil.backends.cabinet:DrivesBackend",
}


class UnknownBackend(UserError):
    """No backend is registered under that name (the message lists the known ones)."""


class NotABackend(UnknownBackend):
    """A name is registered, but its class does not subclass :class:`hil.io.BackendABC`."""


def available() -> list[str]:
    names = set(BACKENDS)
    names.update(ep.name for ep in metadata.entry_points(group="robot_hil.backends"))
    return sorted(names)


def backend_class(name: str) -> type[BackendABC]:
    """The class registered under ``name``; :class:`UnknownBackend` lists the known ones,
    :class:`NotABackend` refuses a class that does not subclass :class:`hil.io.BackendABC`."""
    target = BACKENDS.get(name)
    if target is None:
        for ep in metadata.entry_points(group="robot_hil.backends"):
            if ep.name == name:
                return _checked(name, ep.value, ep.load())
        raise UnknownBackend(f"unknown backend {name!r}; known: {', '.join(available())}")
    module, _, attr = target.partition(":")
    return _checked(name, target, getattr(importlib.import_module(module), attr))


def _checked(name: str, target: str, cls: Any) -> type[BackendABC]:
    if not (isinstance(cls, type) and issubclass(cls, BackendABC)):
        raise NotABackend(f"backend {name!r} ({target}) is not a subclass of hil.io.BackendABC")
    return cls
