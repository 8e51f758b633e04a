"""Settings of the live view (``--live``, or a ``[live]`` table in the bench file)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.errors import UserError


class LiveConfigError(UserError):
    """A bad live setting (host, port, rate, pace)."""


@dataclass(frozen=True)
class LiveConfig:
    """``host``/``port``: where the Foxglove server listens (127.0.0.1 unless the user names
    another interface; port 0: a free one, printed). ``rate_hz``: publish rate per signal
    group (Hz). ``signals``: signal names/globs (hil.signals). ``pace``: in virtual time,
    ``"realtime"`` paces the loop to at most real time, ``"free"`` lets it run free.
    ``param_port``: the JSON-lines parameter server (0: a free port; -1: none).
    ``port_file``: where to write the ports (JSON), for ``robot-hil param``. ``ring_s``: the
    loop-to-publisher ring (s of rows). ``transform_hz``: joint frames rate. ``spectrum_*``:
    the end-acceleration spectrum (rate Hz, window s, shown up to Hz)."""

    host: str = "127.0.0.1"
    port: int = 0
    rate_hz: float = 100.0
    signals: tuple[str, ...] = ("*",)
    pace: str = "realtime"
    param_port: int = 0
    port_file: str | None = None
    ring_s: float = 2.0
    transform_hz: float = 30.0
    spectrum_hz: float = 2.0
    spectrum_window_s: float = 1.0
    spectrum_max_hz: float = 100.0

    def __post_init__(self) -> None:
        if not (isinstance(self.port, int) and 0 <= self.port <= 65535):
            raise LiveConfigError(f"live port must be 0..65535, got {self.port!r}")
        if not (isinstance(self.param_port, int) and -1 <= self.param_port <= 65535):
            raise LiveConfigError(f"live param_port must be -1..65535, got {self.param_port!r}")
        if not (isinstance(self.rate_hz, (int, float)) and 0 < self.rate_hz <= 10000):
            raise LiveConfigError(f"live rate_hz must be in (0, 10000] Hz, got {self.rate_hz!r}")
        if self.pace not in ("realtime", "free"):
            raise LiveConfigError(f"live pace must be 'realtime' or 'free', got {self.pace!r}")


def parse_live(text: str) -> LiveConfig:
    """``--live`` value: ``PORT``, ``HOST:PORT`` or empty (127.0.0.1, a free port)."""
    text = text.strip()
    if not text:
        return LiveConfig()
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise LiveConfigError(f"--live: expected PORT or HOST:PORT, got {text!r}") from None
    return LiveConfig(host=host or "127.0.0.1", port=p)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (so that the benches of one command share one port)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
