"""Live view of a running bench: a Foxglove WebSocket server fed off the loop thread.

The loop only copies each tick's row into a preallocated :class:`~hil.live.ring.LiveRing`; a
publisher thread (:mod:`hil.live.session`) decimates it and publishes signals by name, the
controller state, events as log messages and the robot's joint frames as transforms.
"""

from hil.live.config import LiveConfig
from hil.live.ring import LiveRing

__all__ = ["LiveConfig", "LiveRing"]
