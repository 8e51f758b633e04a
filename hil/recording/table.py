"""The ``[recording]`` table of bench and scenario files: what a run records.

Keys: ``signals`` (list of names and globs, e.g. ``["joint*.q_rad", "loop.*"]``; default all),
``decimation`` (``{group = N}``: that group's signals every N-th tick), ``can`` (bool, default
true: on a CAN backend, the bus traffic in the file's CAN group). Checked when the file is read:
errors name the file and the key (``recording.signals``, ``recording.decimation.joint``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from controller.config_file import did_you_mean
from controller.errors import UserError
from hil.signals import Registry, SignalError

__all__ = ["RecordingSpec", "recording_from_table", "RECORDING_KEYS"]

RECORDING_KEYS = ("signals", "decimation", "can")


@dataclass(frozen=True)
class RecordingSpec:
    """What a run records: ``signals`` (patterns; None: every signal), ``decimation`` as
    ``(group, N)`` pairs, ``can``: the bus traffic too (CAN backends)."""

    signals: tuple[str, ...] | None = None
    decimation: tuple[tuple[str, int], ...] = ()
    can: bool = True

    @property
    def decimation_map(self) -> dict[str, int]:
        return dict(self.decimation)


def recording_from_table(table: Any, source: str, error: type[UserError],
                         registry: Registry | None = None) -> RecordingSpec:
    """Check a ``[recording]`` table (against ``registry``'s names and groups when given) and
    return its :class:`RecordingSpec`; a bad key raises ``error`` naming ``source`` and the key."""
    if not isinstance(table, Mapping):
        raise error(f"{source}: key 'recording': must be a table (signals, decimation, can)")
    for key in table:
        if key not in RECORDING_KEYS:
            raise error(f"{source}: key 'recording.{key}': unknown key"
                        f"{did_you_mean(key, RECORDING_KEYS)}; known: {', '.join(RECORDING_KEYS)}")
    sig = table.get("signals")
    if sig is not None:
        if not isinstance(sig, list) or not sig or not all(isinstance(s, str) and s for s in sig):
            raise error(f"{source}: key 'recording.signals': must be a non-empty list of signal "
                        f"names or globs, got {sig!r}")
        sig = tuple(sig)
    dec = table.get("decimation", {})
    if not isinstance(dec, Mapping):
        raise error(f"{source}: key 'recording.decimation': must be a table {{group = N}}, got {dec!r}")
    for g, n in dec.items():
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            raise error(f"{source}: key 'recording.decimation.{g}': must be an integer >= 1, got {n!r}")
    can = table.get("can", True)
    if not isinstance(can, bool):
        raise error(f"{source}: key 'recording.can': must be true or false, got {can!r}")
    if registry is not None:
        for p in sig or ():
            try:
                registry.match(p)
            except SignalError as exc:
                raise error(f"{source}: key 'recording.signals': {exc}") from None
        for g in dec:
            if g not in registry.groups:
                raise error(f"{source}: key 'recording.decimation.{g}': unknown signal group"
                            f"{did_you_mean(g, registry.groups)}; known: {', '.join(registry.groups)}")
    return RecordingSpec(sig, tuple((str(g), int(n)) for g, n in dec.items()), can)
