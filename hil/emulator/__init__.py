"""The emulated servo cabinet, standing alone: written from the device specifications (CiA 301 /
CiA 402, the EDS files and RS232 protocol of :mod:`hil.wire`), never from the controller-side
client that talks to it.

- :mod:`hil.emulator.canopen_node`: one CiA 301 node (NMT, SDO, heartbeat, EMCY, PDOs)
- :mod:`hil.emulator.pdo_engine`: PDO communication/mapping parameters and frame layouts
- :mod:`hil.emulator.cia402_drive`: the CiA 402 drive state machine and its modes
- :mod:`hil.emulator.encoders`: the motor's incremental and absolute encoders
- :mod:`hil.emulator.rs232_responder`: the absolute-position RS232 responder on a pty
- :mod:`hil.emulator.cabinet_config`: the cabinet's configuration (its own table, a bench file)
- :mod:`hil.emulator.virtual_cabinet`: the cabinet (drives + accelerometer node + plant + RS232)
  and its process (``robot-hil cabinet``)
"""
