"""Live view of a running bench: a Foxglove WebSocket server in a helper process, fed off the
loop's process.

The loop only copies each tick's row into a shared-memory ring (:mod:`hil.live.session`, the
bench's side, which also sends the bench's events and answers parameter requests); the helper
(:mod:`hil.live.publisher`) decimates the rows and publishes signals by name, the controller
state, events as log messages and the robot's joint frames as transforms, and serves the
parameters.
"""

from hil.live.config import LiveConfig

__all__ = ["LiveConfig"]
