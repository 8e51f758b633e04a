"""What both ends of the cabinet link agree on, and nothing else: CANopen frame layouts
(:mod:`hil.wire.canopen_frames`), the CiA 402 drive state machine's words
(:mod:`hil.wire.cia402`), the RS232 absolute-position frames (:mod:`hil.wire.rs232`) and the
drive's object dictionary (``drive.eds``: a CiA 402 servo drive) and the end accelerometer's
(``accelerometer.eds``), and how EDS files are read (:mod:`hil.wire.eds`: canopen's parse, kept
per file and node ID in the process and on disk for the next one).

Imported by the controller-side client (:mod:`hil.backends.cabinet`) and by the emulated cabinet
(:mod:`hil.emulator`); imports neither of them, nor the controller.
"""
