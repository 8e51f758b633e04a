"""Backends chosen by name, imported lazily (python-can style).

Built in: ``fmu`` (the plant FMU in-process), ``cabinet`` (the virtual servo cabinet over CAN +
RS232) and ``drives`` (the same client on real CiA 402 drives). Third parties register more through the
``robot_hil.backends`` entry-point group (``name = "package.module:Class"``).
"""

from __future__ import annotations

import importlib
from importlib import metadata
from typing import Any
from controller.errors import UserError

BACKENDS: dict[str, str] = {
    "fmu": "hil.backends.fmu:FmuBackend",
    "cabinet": "hil.backends.cabinet:CabinetBackend",
    "drives": "hil.backends.cabinet:DrivesBackend",
}


class UnknownBackend(UserError):
    pass


def available() -> list[str]:
    names = set(BACKENDS)
    names.update(ep.name for ep in metadata.entry_points(group="robot_hil.backends"))
    return sorted(names)


def backend_class(name: str) -> Any:
    """The class registered under ``name``; :class:`UnknownBackend` lists the known ones."""
    target = BACKENDS.get(name)
    if target is None:
        for ep in metadata.entry_points(group="robot_hil.backends"):
            if ep.name == name:
                return ep.load()
        raise UnknownBackend(f"unknown backend {name!r}; known: {', '.join(available())}")
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
