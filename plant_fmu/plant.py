"""``FmuPlant``: any FMI 2.0 / 3.0 co-simulation FMU as a lock-step plant with named ports.

The bench talks to a plant through *ports* (names such as ``drive1.command_V``); a *port map*
(TOML file or dict) maps port names to the FMU's variable names.  The default map,
``robot_fmu_ports.toml``, is the identity map of the robot plant FMU built by
:mod:`plant_fmu.build`.  Port names that are not in the map are looked up as FMU variable names
directly.

Port-map format (TOML or dict)::

    [inputs]                       # or a flat table / dict  port = "fmu.variable"
    "drive1.command_V" = "drive1.command_V"
    [outputs]
    "joint1.angle_rad" = "joint1.angle_rad"

Hot path (no allocation per call): :meth:`FmuPlant.set_inputs`, :meth:`FmuPlant.step`,
:meth:`FmuPlant.outputs` use preallocated ctypes buffers and the raw ctypes function pointers of
the FMU's shared library (prototypes bound here, not fmpy's checking wrappers). Float64 outputs
are written by the FMU straight into the result array (one getter call per run of consecutive
ports); float64 inputs are read in place from the caller's array once it passes the same array
twice in a row (the backend's, every tick); Booleans and integers go through their own buffer.

Step-size check (done once, at construction): the FMU's fixed step is FMI 3
``CoSimulation/@fixedInternalStepSize`` if present, else ``DefaultExperiment/@stepSize`` if
present (FMUs with an internal fixed step, like the robot plant, advertise it there);
``step_s`` must be a positive integer multiple of it (relative tolerance 1e-9).  Pass
``fixed_step_s=None`` to skip the check or a number to impose another fixed step.
``canHandleVariableCommunicationStepSize`` needs no check: FmuPlant always uses one constant
step and passes ``currentCommunicationPoint = k * step_s`` (never a running sum).

FMU log messages are captured through the logger callback and quoted in :class:`PlantError`.
FMI 2 logging goes through fmpy's native ``addLoggerProxy`` (it formats the variadic message);
that proxy keeps a single, process-wide Python target, so this module registers one dispatcher
that routes messages to the right plant by ``componentEnvironment`` (messages of other FMUs are
printed like fmpy does).

Of ``controller`` this module imports only the two leaf modules without dependencies,
:mod:`controller.errors` (the error tree) and :mod:`controller.config_file` (the TOML reader and
"did you mean"), so ``plant_fmu`` stays independent of the controller itself.
"""

from __future__ import annotations

import ctypes
import itertools
import os
import shutil
import sys
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from controller.config_file import did_you_mean, read_toml
from controller.errors import RunError, UserError

__all__ = ["FmuPlant", "PlantError", "PortMap", "PortMapError", "default_port_map_path", "load_port_map"]

_DEFAULT_PORT_MAP = Path(__file__).resolve().parent / "robot_fmu_ports.toml"
_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}


class PlantError(RunError):
    """Bad port map / FMU / step size, or an FMU call that failed (message quotes the FMU log)."""


class PortMapError(UserError, PlantError):
    """A port map that cannot be read or is malformed (a user mistake; also a PlantError)."""


# ---------------------------------------------------------------------------------------------
# port maps


@dataclass(frozen=True)
class PortMap:
    """Port name -> FMU variable name.

    ``names`` holds every mapping; ``input_ports`` / ``output_ports`` list the ports of the
    ``[inputs]`` / ``[outputs]`` tables in file order (empty for a flat map).
    """

    names: Mapping[str, str]
    input_ports: tuple[str, ...] = ()
    output_ports: tuple[str, ...] = ()
    source: str = "<dict>"
    #: the tables the map has (``"inputs"``, ``"outputs"``): an empty ``[inputs]`` table means
    #: "no inputs" (an autonomous model), a missing one "not listed here"
    tables: frozenset[str] = frozenset()

    def variable(self, port: str) -> str:
        """FMU variable name of ``port`` (the port name itself when it is not mapped)."""
        return self.names.get(port, port)


def default_port_map_path() -> Path:
    """Path of the robot plant FMU's default port map (``robot_fmu_ports.toml``)."""
    return _DEFAULT_PORT_MAP


def load_port_map(port_map: str | Path | Mapping[str, Any] | PortMap | None = None) -> PortMap:
    """Load a port map from a TOML path, a dict (flat or with ``inputs``/``outputs``), or default."""
    if isinstance(port_map, PortMap):
        return port_map
    source = "<dict>"
    if port_map is None:
        port_map = _DEFAULT_PORT_MAP
    if isinstance(port_map, (str, Path)):
        path = Path(port_map)
        source = str(path)
        data: Mapping[str, Any] = read_toml(path, PortMapError, "port map")
    elif isinstance(port_map, Mapping):
        data = port_map
    else:
        raise PlantError(f"port_map must be a path, a dict or None, not {type(port_map).__name__}")

    names: dict[str, str] = {}
    sections: dict[str, list[str]] = {"inputs": [], "outputs": []}
    tables: set[str] = set()
    for key, value in data.items():
        if key in sections and isinstance(value, Mapping):
            tables.add(key)
            for port, var in value.items():
                if not isinstance(var, str):
                    raise PortMapError(f"port map {source}: [{key}] '{port}' must map to a variable name (string), got {var!r}")
                if port in names and names[port] != var:
                    raise PortMapError(f"port map {source}: port '{port}' is mapped twice ('{names[port]}', '{var}')")
                names[port] = var
                sections[key].append(port)
        elif isinstance(value, str):
            names[key] = value
        else:
            raise PortMapError(f"port map {source}: '{key}' must map to a variable name (string) or be an "
                             f"[inputs]/[outputs] table, got {value!r}")
    return PortMap(names, tuple(sections["inputs"]), tuple(sections["outputs"]), source, frozenset(tables))


# ---------------------------------------------------------------------------------------------
# logging (FMI 2: one process-wide dispatcher behind fmpy's native vararg-formatting proxy)

_LOG_SINKS: dict[int, deque[tuple[int, str, str]]] = {}
_LOG_KEYS = itertools.count(1)
_LOCK = threading.Lock()  # FMU2Slave/FMU3Slave construction chdir()s: serialise it
_FMI2_DISPATCH: Any = None


def _fmi2_dispatch(env: Any, instance: bytes | None, status: int, category: bytes | None,
                   message: bytes | None) -> None:
    text = message.decode("utf-8", "replace") if message else ""
    cat = category.decode("utf-8", "replace") if category else ""
    sink = _LOG_SINKS.get(env or 0)
    if sink is None:
        print(f"[{_STATUS.get(status, status)}] {text}")
        return
    sink.append((int(status), cat, text))


def _format_log(log: deque[tuple[int, str, str]], limit: int = 8) -> str:
    items = list(log)[-limit:]
    if not items:
        return "(the FMU logged nothing)"
    return "; ".join(f"[{_STATUS.get(s, s)}] {m}" for s, _, m in items)


# ---------------------------------------------------------------------------------------------
# variable groups


@dataclass
class _Group:
    """Ports of one FMI type: value references, a ctypes value buffer and a numpy view on it."""

    kind: str                  # "real" | "int" | "bool"
    positions: np.ndarray      # positions in the inputs/outputs sequence
    vrs: Any                   # ctypes array of value references
    buf: Any                   # ctypes array of values
    view: np.ndarray           # numpy view on buf
    n: int
    sl: slice | None           # positions as a slice when contiguous
    setter: Callable[..., int] | None = None
    getter: Callable[..., int] | None = None
    set_name: str = ""
    get_name: str = ""
    tmp: np.ndarray | None = None


def _as_slice(pos: Sequence[int]) -> slice | None:
    if len(pos) and all(b - a == 1 for a, b in zip(pos, pos[1:])):
        return slice(pos[0], pos[-1] + 1)
    return None


# FMI type -> (kind, ctypes value type, set function, get function), per FMI major version
_FMI2_TYPES = {
    "Real": ("real", ctypes.c_double, "fmi2SetReal", "fmi2GetReal"),
    "Integer": ("int", ctypes.c_int, "fmi2SetInteger", "fmi2GetInteger"),
    "Enumeration": ("int", ctypes.c_int, "fmi2SetInteger", "fmi2GetInteger"),
    "Boolean": ("bool", ctypes.c_int, "fmi2SetBoolean", "fmi2GetBoolean"),
}
_FMI3_TYPES = {
    "Float64": ("real", ctypes.c_double, "fmi3SetFloat64", "fmi3GetFloat64"),
    "Float32": ("real", ctypes.c_float, "fmi3SetFloat32", "fmi3GetFloat32"),
    "Int8": ("int", ctypes.c_int8, "fmi3SetInt8", "fmi3GetInt8"),
    "UInt8": ("int", ctypes.c_uint8, "fmi3SetUInt8", "fmi3GetUInt8"),
    "Int16": ("int", ctypes.c_int16, "fmi3SetInt16", "fmi3GetInt16"),
    "UInt16": ("int", ctypes.c_uint16, "fmi3SetUInt16", "fmi3GetUInt16"),
    "Int32": ("int", ctypes.c_int32, "fmi3SetInt32", "fmi3GetInt32"),
    "UInt32": ("int", ctypes.c_uint32, "fmi3SetUInt32", "fmi3GetUInt32"),
    "Int64": ("int", ctypes.c_int64, "fmi3SetInt64", "fmi3GetInt64"),
    "UInt64": ("int", ctypes.c_uint64, "fmi3SetUInt64", "fmi3GetUInt64"),
    "Enumeration": ("int", ctypes.c_int64, "fmi3SetInt64", "fmi3GetInt64"),
    "Boolean": ("bool", ctypes.c_bool, "fmi3SetBoolean", "fmi3GetBoolean"),
}


# ---------------------------------------------------------------------------------------------


class FmuPlant:
    """A co-simulation FMU stepped in lock-step with a fixed communication step.

    Args:
        fmu_path: the ``.fmu`` file (FMI 2.0 or 3.0, co-simulation).
        port_map: TOML path, dict or :class:`PortMap`; default: the robot FMU's identity map.
        inputs: input port names; :meth:`set_inputs` takes values in this order (default: the
            port map's ``[inputs]`` table, in file order).
        outputs: output port names; :meth:`outputs` returns values in this order (default:
            the port map's ``[outputs]`` table).
        step_s: communication step (s).
        start_values: FMU variable name -> start value for parameters / inputs (set before
            initialisation).
        instance_name: FMU instance name (appears in the FMU's log messages).
        fixed_step_s: ``"auto"`` (default: read from the model description, see the module
            docstring), ``None`` (no check) or the FMU's fixed step in s.

    Raises:
        PlantError: unknown port / variable (with the closest names), wrong causality or type,
            an FMU that cannot co-simulate, a step that is not a multiple of the FMU's fixed
            step, a failing FMU call during set-up (quoting the FMU's log).
    """

    def __init__(self, fmu_path: str | Path, port_map: str | Path | Mapping[str, Any] | PortMap | None = None,
                 *, inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                 step_s: float = 1e-3,
                 start_values: Mapping[str, float | bool | int] | None = None,
                 instance_name: str = "plant", fixed_step_s: float | str | None = "auto") -> None:
        from fmpy import extract, read_model_description

        self._closed = True
        self._slave: Any = None
        self._comp: Any = None
        self._unzipdir: str | None = None
        self._log: deque[tuple[int, str, str]] = deque(maxlen=64)
        self._log_key = 0
        self._k = 0
        self.fmu_path = Path(fmu_path)
        if not self.fmu_path.exists():
            raise PlantError(f"FMU {self.fmu_path} does not exist")
        if isinstance(inputs, str) or isinstance(outputs, str):
            raise PlantError("inputs and outputs must be sequences of port names, not a single string")
        self.port_map = load_port_map(port_map)
        for kind, given, listed in (("inputs", inputs, self.port_map.input_ports),
                                    ("outputs", outputs, self.port_map.output_ports)):
            if given is None and not listed and kind not in self.port_map.tables:
                raise PlantError(f"no {kind} given and the port map {self.port_map.source} has no "
                                 f"[{kind}] table to take them from")
        self.input_names: tuple[str, ...] = tuple(self.port_map.input_ports if inputs is None else inputs)
        self.output_names: tuple[str, ...] = tuple(self.port_map.output_ports if outputs is None else outputs)
        for kind, seq in (("input", self.input_names), ("output", self.output_names)):
            dup = sorted({p for p in seq if seq.count(p) > 1})
            if dup:
                raise PlantError(f"duplicate {kind} port(s): {dup}")

        try:
            md = read_model_description(str(self.fmu_path), validate=False)
        except Exception as exc:
            raise PlantError(f"cannot read the model description of {self.fmu_path}: {exc}") from None
        self.model_description = md
        version = str(md.fmiVersion)
        if version.startswith("2"):
            self._fmi = 2
        elif version.startswith("3"):
            self._fmi = 3
        else:
            raise PlantError(f"{self.fmu_path}: FMI {version} is not supported (FMI 2.0 and 3.0 co-simulation only)")
        if md.coSimulation is None:
            raise PlantError(f"{self.fmu_path}: the FMU cannot co-simulate (it has no <CoSimulation> element; "
                             "model-exchange-only FMUs are not supported)")

        if not step_s > 0:
            raise PlantError(f"step_s = {step_s} must be > 0")
        self.step_s = float(step_s)
        self.fixed_step_s = self._check_step(md, fixed_step_s)

        variables = {v.name: v for v in md.modelVariables}
        self._variables = variables
        in_vars = [self._resolve(p, "input", variables) for p in self.input_names]
        out_vars = [self._resolve(p, "output", variables) for p in self.output_names]

        types = _FMI2_TYPES if self._fmi == 2 else _FMI3_TYPES
        start_values = dict(start_values or {})
        for name in start_values:
            if name not in variables:
                raise PlantError(self._unknown_msg(f"start value for '{name}'", name, variables, {}))
            v = variables[name]
            if v.causality not in ("parameter", "input", "structuralParameter"):
                raise PlantError(f"start value for '{name}': the variable has causality '{v.causality}'; only "
                                 "parameters and inputs can be set")
            if v.type not in types:
                raise PlantError(f"start value for '{name}': type {v.type} is not supported")

        self._unzipdir = extract(str(self.fmu_path))
        try:
            self._instantiate(md, instance_name)
            self._lib = self._slave.dll
            self._in_groups = self._make_groups(in_vars, types, inputs=True)
            self._out_groups = self._make_groups(out_vars, types, inputs=False)
            self._initialise(md, start_values, variables, types)
        except BaseException:
            self._teardown()
            raise
        self._closed = False

        self._n_in = len(self.input_names)
        self._out = np.zeros(len(self.output_names), dtype=np.float64)  # outputs(): reused
        self._build_ops()

    # ------------------------------------------------------------------ set-up helpers
    def _check_step(self, md: Any, fixed_step_s: float | str | None) -> float | None:
        if fixed_step_s == "auto":
            fixed = getattr(md.coSimulation, "fixedInternalStepSize", None)
            if fixed is None and md.defaultExperiment is not None:
                fixed = md.defaultExperiment.stepSize
            fixed = float(fixed) if fixed not in (None, "") else None
        elif fixed_step_s is None:
            fixed = None
        else:
            fixed = float(fixed_step_s)
        if fixed is not None:
            if not fixed > 0:
                raise PlantError(f"{self.fmu_path}: fixed step {fixed} s must be > 0")
            n = round(self.step_s / fixed)
            if n < 1 or abs(n * fixed - self.step_s) > 1e-9 * self.step_s:
                raise PlantError(f"communication step {self.step_s:g} s is not an integer multiple of the FMU's fixed "
                                 f"step {fixed:g} s (from its model description); use a multiple such as "
                                 f"{max(n, 1) * fixed:g} s, or pass fixed_step_s=None if the FMU accepts other steps")
        return fixed

    def _unknown_msg(self, what: str, name: str, variables: Mapping[str, Any], extra: Mapping[str, str]) -> str:
        candidates = sorted(set(variables) | set(extra))
        return f"{what}: no such variable in {self.fmu_path.name}{did_you_mean(name, candidates, n=5)}"

    def _resolve(self, port: str, direction: str, variables: Mapping[str, Any]) -> Any:
        var_name = self.port_map.variable(port)
        v = variables.get(var_name)
        if v is None:
            if var_name == port:
                what = f"{direction} port '{port}' (not in the port map {self.port_map.source}, nor an FMU variable)"
            else:
                what = f"{direction} port '{port}' maps to '{var_name}' (port map {self.port_map.source})"
            raise PlantError(self._unknown_msg(what, var_name, variables, self.port_map.names))
        allowed = ("input",) if direction == "input" else ("output", "local")
        if v.causality not in allowed:
            need = "'input'" if direction == "input" else "'output' (or 'local')"
            raise PlantError(f"{direction} port '{port}' maps to FMU variable '{v.name}' with causality "
                             f"'{v.causality}'; an {direction} port needs causality {need}")
        return v

    def _instantiate(self, md: Any, instance_name: str) -> None:
        cwd = os.getcwd()
        with _LOCK:
            try:
                if self._fmi == 2:
                    self._instantiate2(md, instance_name)
                else:
                    self._instantiate3(md, instance_name)
            except PlantError:
                raise
            except Exception as exc:
                raise PlantError(f"cannot instantiate {self.fmu_path.name}: {exc}; FMU log: {_format_log(self._log)}") from None
            finally:
                os.chdir(cwd)

    def _instantiate2(self, md: Any, instance_name: str) -> None:
        global _FMI2_DISPATCH
        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        self._slave = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                                modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
        if _FMI2_DISPATCH is None:
            _FMI2_DISPATCH = fmi2CallbackLoggerTYPE(_fmi2_dispatch)
        self._log_key = next(_LOG_KEYS)
        _LOG_SINKS[self._log_key] = self._log
        cb = fmi2CallbackFunctions()
        cb.logger = _FMI2_DISPATCH
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = self._log_key
        addLoggerProxy(ctypes.byref(cb))  # (re-)points the process-wide proxy at the dispatcher
        self._callbacks = cb
        self._slave.instantiate(callbacks=cb, loggingOn=False)
        self._comp = self._slave.component
        if not self._comp:
            raise PlantError(f"fmi2Instantiate of {self.fmu_path.name} failed; FMU log: {_format_log(self._log)}")

    def _instantiate3(self, md: Any, instance_name: str) -> None:
        from fmpy.fmi3 import FMU3Slave

        log = self._log

        def logger(env: Any, status: int, category: bytes | None, message: bytes | None) -> None:
            log.append((int(status), (category or b"").decode("utf-8", "replace"),
                        (message or b"").decode("utf-8", "replace")))

        self._slave = FMU3Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                                modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
        self._slave.instantiate(loggingOn=False, logMessage=logger)
        self._logger3 = logger
        self._comp = self._slave.component
        if not self._comp:
            raise PlantError(f"fmi3InstantiateCoSimulation of {self.fmu_path.name} failed; FMU log: {_format_log(self._log)}")

    def _fn(self, name: str, restype: Any, *argtypes: Any) -> Callable[..., Any]:
        """Raw ctypes function pointer of the FMU library with its own prototype."""
        try:
            return ctypes.CFUNCTYPE(restype, *argtypes)((name, self._lib))
        except AttributeError:
            raise PlantError(f"{self.fmu_path.name} does not export {name}") from None

    def _make_groups(self, variables: Sequence[Any], types: Mapping[str, Any], inputs: bool) -> list[_Group]:
        by_kind: dict[tuple[str, Any, str, str], list[tuple[int, Any]]] = {}
        for pos, v in enumerate(variables):
            if v.type not in types:
                raise PlantError(f"port for FMU variable '{v.name}': type {v.type} is not supported "
                                 f"(supported: {', '.join(types)})")
            by_kind.setdefault(types[v.type], []).append((pos, v))
        groups = []
        vr_t = ctypes.c_uint
        for (kind, ctype, set_name, get_name), items in by_kind.items():
            n = len(items)
            positions = [p for p, _ in items]
            vrs = (vr_t * n)(*[int(v.valueReference) for _, v in items])
            buf = (ctype * n)()
            view = np.ctypeslib.as_array(buf)
            g = _Group(kind, np.array(positions, dtype=np.intp), vrs, buf, view, n, _as_slice(positions),
                       set_name=set_name, get_name=get_name)
            if self._fmi == 2:
                args = (ctypes.c_void_p, ctypes.POINTER(vr_t), ctypes.c_size_t, ctypes.POINTER(ctype))
            else:
                args = (ctypes.c_void_p, ctypes.POINTER(vr_t), ctypes.c_size_t, ctypes.POINTER(ctype), ctypes.c_size_t)
            if inputs:
                g.setter = self._fn(set_name, ctypes.c_int, *args)
                g.tmp = np.zeros(n, dtype=np.float64)
            g.getter = self._fn(get_name, ctypes.c_int, *args)
            groups.append(g)
        return groups

    def _call(self, name: str, status: int) -> None:
        if status > 1:
            self._fail(name, status)

    def _fail(self, name: str, status: int) -> None:
        raise PlantError(f"{name} failed with status {_STATUS.get(status, status)} at t = {self.time_s:.9g} s "
                         f"({self.fmu_path.name}); FMU log: {_format_log(self._log)}")

    def _initialise(self, md: Any, start_values: Mapping[str, Any], variables: Mapping[str, Any],
                    types: Mapping[str, Any]) -> None:
        from fmpy.fmi1 import FMICallException

        try:
            if self._fmi == 2:
                self._slave.setupExperiment(startTime=0.0)
                self._apply_start_values(start_values, variables, types)
                self._slave.enterInitializationMode()
                self._slave.exitInitializationMode()
            else:
                self._apply_start_values(start_values, variables, types)
                self._slave.enterInitializationMode(startTime=0.0)
                self._slave.exitInitializationMode()
        except FMICallException as exc:
            raise PlantError(f"initialising {self.fmu_path.name} failed ({exc}); FMU log: {_format_log(self._log)}") from None

        c = ctypes.c_void_p
        if self._fmi == 2:
            self._raw_step = self._fn("fmi2DoStep", ctypes.c_int, c, ctypes.c_double, ctypes.c_double, ctypes.c_int)
            self._step_args: tuple[Any, ...] = ()
        else:
            b = ctypes.c_bool
            self._raw_step = self._fn("fmi3DoStep", ctypes.c_int, c, ctypes.c_double, ctypes.c_double, b,
                                      ctypes.POINTER(b), ctypes.POINTER(b), ctypes.POINTER(b),
                                      ctypes.POINTER(ctypes.c_double))
            self._ev, self._term, self._early, self._last = b(), b(), b(), ctypes.c_double()
            self._step_args = (ctypes.pointer(self._ev), ctypes.pointer(self._term), ctypes.pointer(self._early),
                               ctypes.pointer(self._last))
        self._step_name = "fmi2DoStep" if self._fmi == 2 else "fmi3DoStep"

    def _apply_start_values(self, start_values: Mapping[str, Any], variables: Mapping[str, Any],
                            types: Mapping[str, Any]) -> None:
        for name, value in start_values.items():
            v = variables[name]
            kind, ctype, set_name, _ = types[v.type]
            if kind == "real":
                val = float(value)
            elif kind == "bool":
                val = bool(value)
            else:
                if float(value) != int(value):
                    raise PlantError(f"start value for '{name}' ({v.type}) must be an integer, got {value!r}")
                val = int(value)
            vr = (ctypes.c_uint * 1)(int(v.valueReference))
            buf = (ctype * 1)(val)
            fn = self._fn(set_name, ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                          ctypes.POINTER(ctype), *(() if self._fmi == 2 else (ctypes.c_size_t,)))
            status = fn(self._comp, vr, 1, buf) if self._fmi == 2 else fn(self._comp, vr, 1, buf, 1)
            if status > 1:
                raise PlantError(f"setting start value {name} = {value!r} failed ({_STATUS.get(status, status)}); "
                                 f"FMU log: {_format_log(self._log)}")

    def _build_ops(self) -> None:
        """Flatten the groups into ready-made calls for the hot path: the FMI getter of every
        run of consecutive float64 outputs writes straight into the result array; other
        groups go through their own buffer (a copy with conversion)."""
        comp = ctypes.c_void_p(self._comp)
        self._comp_arg = comp
        self._in_src: Any = None      # the array the input calls read in place (set_inputs)
        self._in_last: Any = None     # the array of the last set_inputs call
        self._copy_calls = self._input_calls(None)
        self._in_calls = self._copy_calls
        self._out_calls: list[tuple[Callable[..., int], tuple[Any, ...], str, Any, np.ndarray | None]] = []
        for g in self._out_groups:
            assert g.getter is not None
            runs = self._direct_runs(g, self._out)
            if runs is None:
                index = g.sl if g.sl is not None else g.positions
                self._out_calls.append((g.getter, self._call_args(g.vrs, g.n, g.buf), g.get_name, index, g.view))
            else:
                self._out_calls += [(g.getter, args, g.get_name, None, None) for args in runs]

    def _call_args(self, vrs: Any, n: int, buf: Any) -> tuple[Any, ...]:
        c_n = ctypes.c_size_t(n)
        return (self._comp_arg, vrs, c_n, buf) if self._fmi == 2 else (self._comp_arg, vrs, c_n, buf, c_n)

    def _direct_runs(self, g: _Group, array: Any) -> list[tuple[Any, ...]] | None:
        """Call arguments that pass the FMI call a pointer into ``array`` (one per run of
        consecutive positions of ``g``), or None where that is not possible (not a float64
        group, not a writable contiguous float64 array)."""
        if g.kind != "real" or g.buf._type_ is not ctypes.c_double:
            return None
        if not (isinstance(array, np.ndarray) and array.dtype == np.float64 and array.ndim == 1
                and array.flags.c_contiguous and array.flags.writeable):
            return None
        pos = [int(p) for p in g.positions]
        vrs = list(g.vrs)
        out = []
        start = 0
        for i in range(1, len(pos) + 1):
            if i == len(pos) or pos[i] != pos[i - 1] + 1:
                m = i - start
                buf = (ctypes.c_double * m).from_buffer(array, 8 * pos[start])
                out.append(self._call_args((ctypes.c_uint * m)(*vrs[start:i]), m, buf))
                start = i
        return out

    def _input_calls(self, values: Any) -> list[tuple[Callable[..., int], tuple[Any, ...], str,
                                                     Callable[[Any], Any] | None]]:
        """The input calls: with ``values`` given, its float64 runs read by the FMI setter in
        place; otherwise (and for Booleans, integers) converted into the group's buffer."""
        calls: list[tuple[Callable[..., int], tuple[Any, ...], str, Callable[[Any], Any] | None]] = []
        for g in self._in_groups:
            assert g.setter is not None
            runs = None if values is None else self._direct_runs(g, values)
            if runs is not None:
                calls += [(g.setter, args, g.set_name, None) for args in runs]
            else:
                calls.append((g.setter, self._call_args(g.vrs, g.n, g.buf), g.set_name, self._converter(g)))
        return calls

    @staticmethod
    def _converter(g: _Group) -> Callable[[Any], Any]:
        """``convert(values)`` copies ``values`` of ``g``'s ports into its buffer (Booleans:
        != 0; integers: rounded)."""
        view = g.view
        tmp = g.tmp
        assert tmp is not None
        if g.kind == "bool" and view.dtype.itemsize > 1 and sys.byteorder == "little":
            # write the Booleans as bytes into the low byte of each fmi2Boolean (int32):
            # ufunc output without a cast (the other bytes stay 0)
            view = view.view(np.uint8)[::view.dtype.itemsize].view(np.bool_)
        index: Any = g.sl if g.sl is not None else g.positions

        def take(values: Any) -> Any:
            return values[index] if type(index) is slice else np.take(values, index, out=tmp)

        if g.kind == "real":
            if type(index) is slice:
                def convert(values: Any) -> Any:
                    view[:] = values[index]
            else:
                def convert(values: Any) -> Any:
                    np.take(values, index, out=view)
        elif g.kind == "bool":
            def convert(values: Any) -> Any:
                np.not_equal(take(values), 0.0, out=view)
        else:
            def convert(values: Any) -> Any:
                np.rint(take(values), out=tmp)
                np.copyto(view, tmp, casting="unsafe")
        return convert

    # ------------------------------------------------------------------ hot path
    def set_inputs(self, values: np.ndarray) -> None:
        """Set all inputs: float64 array in the order of ``inputs`` (Booleans: value != 0,
        integers rounded). Passing the same array every tick is the fast path (its float64
        values are then read in place by the FMU's setter)."""
        if self._closed:
            raise PlantError("the plant is closed")
        if values is self._in_src:
            calls = self._in_calls
        else:
            if len(values) != self._n_in:
                raise PlantError(f"set_inputs: expected {self._n_in} values (one per input port), got {len(values)}")
            if values is self._in_last:  # the same array twice in a row: read it in place from now on
                self._in_calls = calls = self._input_calls(values)
                self._in_src = values
            else:
                calls = self._copy_calls
            self._in_last = values
        for fn, args, name, convert in calls:
            if convert is not None:
                convert(values)
            status = fn(*args)
            if status > 1:
                self._fail(name, status)

    def step(self) -> None:
        """Advance one communication step (currentCommunicationPoint = k * step_s)."""
        if self._closed:
            raise PlantError("the plant is closed")
        h = self.step_s
        status = self._raw_step(self._comp_arg, self._k * h, h, 1, *self._step_args)
        if status > 1:
            self._fail(self._step_name, status)
        if self._fmi == 3 and self._term.value:
            raise PlantError(f"the FMU requested termination at t = {self.time_s:.9g} s; FMU log: {_format_log(self._log)}")
        self._k += 1

    def outputs(self) -> np.ndarray:
        """Read all outputs into the preallocated float64 array (order of ``outputs``; reused)."""
        if self._closed:
            raise PlantError("the plant is closed")
        out = self._out
        for fn, args, name, index, view in self._out_calls:
            status = fn(*args)
            if status > 1:
                self._fail(name, status)
            if view is not None:
                out[index] = view
        return out

    # ------------------------------------------------------------------ misc
    @property
    def time_s(self) -> float:
        """Simulation time (s) = number of steps done * step_s."""
        return self._k * self.step_s

    @property
    def steps(self) -> int:
        """Number of communication steps done."""
        return self._k

    @property
    def log_messages(self) -> list[tuple[int, str, str]]:
        """Recent FMU log messages as (status, category, message), oldest first."""
        return list(self._log)

    def index(self, port: str) -> int:
        """Position of an output port in the :meth:`outputs` array."""
        try:
            return self.output_names.index(port)
        except ValueError:
            raise PlantError(f"'{port}' is not one of the outputs") from None

    def _teardown(self) -> None:
        slave, self._slave = self._slave, None
        if slave is not None and self._comp:
            try:
                if self._fmi == 2:
                    slave.fmi2Terminate(self._comp)
                else:
                    slave.fmi3Terminate(self._comp)
            except Exception:
                pass
            try:
                slave.freeInstance()
            except Exception:
                pass
        elif slave is not None:
            try:
                slave.freeLibrary()
            except Exception:
                pass
        self._comp = None
        if self._log_key:
            _LOG_SINKS.pop(self._log_key, None)
            self._log_key = 0
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None

    def close(self) -> None:
        """Terminate and free the FMU instance, unload the library, delete the extracted files."""
        if getattr(self, "_closed", True) and getattr(self, "_slave", None) is None:
            return
        self._closed = True
        self._teardown()

    def __enter__(self) -> "FmuPlant":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return (f"FmuPlant({self.fmu_path.name!r}, FMI {self._fmi}, step {self.step_s:g} s, "
                f"{len(self.input_names)} inputs, {len(self.output_names)} outputs, t = {self.time_s:g} s)")
