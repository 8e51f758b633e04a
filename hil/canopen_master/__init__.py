"""A CiA 402 CANopen master configured by a bus file (TOML): see :mod:`.busfile` for the file,
:mod:`.master` for the boot sequence and the cyclic exchange, :mod:`.emcy` for error texts."""

from hil.canopen_master.busfile import BusFile, BusFileError, load_bus_file
from hil.canopen_master.emcy import EmcyEvent, describe
from hil.canopen_master.master import CanopenMaster, MasterError

__all__ = ["BusFile", "BusFileError", "CanopenMaster", "EmcyEvent", "MasterError", "describe", "load_bus_file"]
