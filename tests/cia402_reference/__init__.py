"""An independent reference CiA 402 drive set for the CANopen master's tests (test-only).

A generic servo drive's EDS written from the public CiA 301 / CiA 402 object list
(``cia402_servo.eds``) and a slave on canopen's ``LocalNode`` with its own CiA 402 state machine
and a simple axis. It shares nothing with robot-hil's emulator (``hil/emulator``): it is the
"other vendor's drive" the master must work with.
"""

from .slave import EDS_PATH, ReferenceDrive, ReferenceDriveSet

__all__ = ["EDS_PATH", "ReferenceDrive", "ReferenceDriveSet"]
