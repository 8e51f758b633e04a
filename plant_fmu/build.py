"""Build FMI co-simulation FMUs from C sources with the system C compiler.

``build_fmu()`` builds the robot plant FMU from ``plant_fmu/src`` (its ``modelDescription.xml`` is
generated from the variable table in ``src/model_vars.h``); ``build_fmu(src_dir=...)`` builds any
other source directory that contains ``*.c`` files and a ``modelDescription.xml`` (FMI 2.0 or 3.0
co-simulation; the GUID / instantiation token and the model identifier are taken from it).

The compiler gets ``-DMODEL_GUID="<guid>"`` and ``-DMODEL_IDENTIFIER=<id>`` and the FMI headers
that fmpy ships (``fmpy/c-code``).  Results are cached by a hash of everything that goes into the
build (sources, headers, flags, model description, platform): a second call returns the cached
``.fmu`` without compiling, and needs no compiler.

Cache directory: ``out_dir`` if given, else ``$ROBOT_HIL_CACHE_DIR``, else the user cache
(``$XDG_CACHE_HOME/robot-hil/fmu`` or ``~/.cache/robot-hil/fmu``; ``~/Library/Caches`` on macOS,
``%LOCALAPPDATA%`` on Windows).

CLI: ``robot-hil plant build [--out DIR] [--src DIR] [--force]`` -> :func:`main`.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import escape, quoteattr
from controller.errors import RunError

__all__ = ["BuildError", "Variable", "build_fmu", "cache_root", "default_cache_dir", "fmi_include_dir",
           "find_compiler", "main", "parse_variables", "robot_model_description", "SOURCE_DIR"]

#: Sources of the robot plant FMU.
SOURCE_DIR = Path(__file__).resolve().parent / "src"
#: Model identifier (shared-library name) of the robot plant FMU.
ROBOT_MODEL_IDENTIFIER = "robot_plant"
#: Bump when the build procedure changes in a way the hash would not see.
_BUILD_FORMAT = "robot-hil-fmu-build/3"
_CFLAGS = ("-std=c99", "-O2", "-fno-math-errno", "-fPIC", "-Wall")


class BuildError(RunError):
    """The FMU cannot be built (no compiler, no FMI headers, compile error, bad sources)."""


# ---------------------------------------------------------------------------------------------
# variable table of the robot FMU


@dataclass(frozen=True)
class Variable:
    """One scalar FMU variable as declared in ``src/model_vars.h``.

    ``type`` is ``"Real" | "Integer" | "Boolean"``; ``causality`` ``"input" | "output" |
    "parameter"``; ``variability`` ``"continuous" | "discrete" | "fixed"``; ``start`` is the
    start value (``None`` for outputs, which are calculated).
    """

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    start: float | int | bool | None
    unit: str
    description: str


_TYPES = {"R": "Real", "I": "Integer", "B": "Boolean"}
_CAUSALITY = {"IN": "input", "OUT": "output", "PAR": "parameter"}
_VARIABILITY = {"CONT": "continuous", "DISC": "discrete", "FIX": "fixed"}
_LINE = re.compile(
    r'^\s*X(?P<n>[16])\(\s*(?P<type>\w+)\s*,\s*(?P<caus>\w+)\s*,\s*(?P<var>\w+)\s*,\s*(?P<id>\w+)\s*,'
    r'\s*"(?P<name>[^"]+)"\s*,\s*"(?P<unit>[^"]*)"\s*,\s*(?P<start>S6\([^)]*\)|[^,]+?)\s*,'
    r'\s*"(?P<desc>[^"]*)"\s*\)')


def parse_variables(header: str | Path | None = None) -> list[Variable]:
    """Parse the X-macro variable table of ``model_vars.h`` into :class:`Variable` records.

    Value references are the positions in the table (X6 entries take six consecutive ones).
    """
    path = Path(header) if header is not None else SOURCE_DIR / "model_vars.h"
    text = path.read_text(encoding="utf-8")
    out: list[Variable] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not re.match(r"^\s*X[16]\(", line):
            continue
        m = _LINE.match(line)
        if not m:
            raise BuildError(f"{path}:{lineno}: cannot parse variable entry: {line.strip()}")
        try:
            typ = _TYPES[m["type"]]
            caus = _CAUSALITY[m["caus"]]
            var = _VARIABILITY[m["var"]]
        except KeyError as exc:
            raise BuildError(f"{path}:{lineno}: unknown code {exc} in variable entry") from None
        count = int(m["n"])
        raw = m["start"].strip()
        if count == 6:
            if not raw.startswith("S6("):
                raise BuildError(f"{path}:{lineno}: X6 entry needs S6(...) start values")
            starts = [s.strip() for s in raw[3:-1].split(",")]
            if len(starts) != 6:
                raise BuildError(f"{path}:{lineno}: S6 needs 6 values, got {len(starts)}")
        else:
            starts = [raw]
        for k in range(count):
            name = m["name"] % (k + 1) if count == 6 else m["name"]
            value: float | int | bool | None
            if caus == "output":
                value = None
            elif typ == "Real":
                value = float(starts[k])
            elif typ == "Integer":
                value = int(float(starts[k]))
            else:
                value = float(starts[k]) != 0.0
            out.append(Variable(name, len(out), typ, caus, var, value, m["unit"], m["desc"]))
    if not out:
        raise BuildError(f"{path}: no variable entries found")
    return out


# unit -> SI base-unit exponents
_UNITS: dict[str, dict[str, int]] = {
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "m": {"m": 1},
    "m/s2": {"m": 1, "s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "s": {"s": 1},
    "J": {"kg": 1, "m": 2, "s": -2},
}


def _fmt(v: float | int | bool) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def robot_model_description(guid: str, variables: Sequence[Variable] | None = None) -> str:
    """The FMI 2.0 ``modelDescription.xml`` of the robot plant FMU (text)."""
    variables = list(variables) if variables is not None else parse_variables()
    units = sorted({v.unit for v in variables if v.unit})
    missing = [u for u in units if u not in _UNITS]
    if missing:
        raise BuildError(f"model_vars.h uses units without a definition in build.py: {missing}")
    substep = next((v.start for v in variables if v.name == "solver.substep_s"), 1e-4)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiModelDescription fmiVersion="2.0" modelName="robot-hil six-axis flexible-joint robot plant"',
        f'  guid="{guid}"',
        '  description="Six-axis robot (MDH rigid-body dynamics, flexible joints, velocity-mode servo drives, '
        'tool accelerometer); defaults: Efort ER3A-C60"',
        '  generationTool="robot-hil plant_fmu/build.py" variableNamingConvention="structured"'
        ' numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{ROBOT_MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"'
        ' canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false"'
        ' canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"'
        ' canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false"/>',
        "  <UnitDefinitions>",
    ]
    for u in units:
        attrs = " ".join(f'{k}="{e}"' for k, e in _UNITS[u].items())
        lines.append(f'    <Unit name="{escape(u)}"><BaseUnit {attrs}/></Unit>')
    lines += [
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logError" description="errors"/>',
        '    <Category name="logWarning" description="warnings"/>',
        '    <Category name="logInfo" description="information (only with debug logging)"/>',
        "  </LogCategories>",
        f'  <DefaultExperiment startTime="0" stopTime="1" stepSize="{_fmt(float(substep))}"/>',
        "  <ModelVariables>",
    ]
    outputs: list[int] = []
    for idx, v in enumerate(variables, 1):
        lines.append(f"    <!-- {idx} -->")
        lines.append(f'    <ScalarVariable name={quoteattr(v.name)} valueReference="{v.value_reference}"'
                     f' causality="{v.causality}" variability="{v.variability}"'
                     + (' initial="calculated"' if v.causality == "output" else "")
                     + f" description={quoteattr(v.description)}>")
        attrs = []
        if v.start is not None:
            attrs.append(f'start="{_fmt(v.start)}"')
        if v.unit and v.type == "Real":
            attrs.append(f'unit="{escape(v.unit)}"')
        lines.append(f"      <{v.type}{(' ' + ' '.join(attrs)) if attrs else ''}/>")
        lines.append("    </ScalarVariable>")
        if v.causality == "output":
            outputs.append(idx)
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# toolchain


def fmi_include_dir() -> Path:
    """Directory with ``fmi2Functions.h`` (and the FMI 3 headers) shipped by fmpy."""
    try:
        import fmpy
    except ImportError as exc:  # pragma: no cover - fmpy is a dependency
        raise BuildError(f"fmpy is not installed ({exc}); it provides the FMI headers: pip install fmpy") from None
    root = Path(fmpy.__file__).resolve().parent
    for cand in (root / "c-code", root / "c-code" / "fmi2"):
        if (cand / "fmi2Functions.h").is_file():
            return cand
    found = sorted(root.rglob("fmi2Functions.h"))
    if found:
        return found[0].parent
    raise BuildError(f"fmpy at {root} ships no fmi2Functions.h; cannot build FMUs")


def find_compiler() -> str:
    """Path of the C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on PATH."""
    tried: list[str] = []
    env = os.environ.get("CC")
    candidates = ([env] if env else []) + ["cc", "gcc", "clang"]
    for c in candidates:
        exe = shutil.which(c.split()[0]) if c else None
        tried.append(c)
        if exe:
            return exe
    raise BuildError(
        "no C compiler found (tried " + ", ".join(f"'{t}'" for t in tried) + " on PATH). "
        "Building the plant FMU needs a C99 compiler: install gcc or clang "
        "(Debian/Ubuntu: apt-get install gcc; macOS: xcode-select --install) or set CC.")


def cache_root() -> Path:
    """robot-hil's cache directory: ``$ROBOT_HIL_CACHE_DIR`` if set, else ``robot-hil`` in the
    user cache (see the module docstring); built FMUs and other caches (``eds``) live in it."""
    env = os.environ.get("ROBOT_HIL_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    if sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches"
    elif os.name == "nt":
        base = Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local"))
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "robot-hil"


def default_cache_dir() -> Path:
    """User cache directory for built FMUs (see the module docstring): ``$ROBOT_HIL_CACHE_DIR``
    itself, else ``fmu`` in :func:`cache_root`."""
    root = cache_root()
    return root if os.environ.get("ROBOT_HIL_CACHE_DIR") else root / "fmu"


def _platform(fmi_version: str) -> tuple[str, str]:
    """(binaries sub-directory, shared-library extension) for this machine."""
    import fmpy

    ext = fmpy.sharedLibraryExtension
    if fmi_version.startswith("3"):
        return fmpy.platform_tuple, ext
    return fmpy.platform, ext


def _link_flags() -> list[str]:
    if sys.platform == "darwin":
        return ["-dynamiclib"]
    return ["-shared"]


# ---------------------------------------------------------------------------------------------
# build


@dataclass(frozen=True)
class _Plan:
    src_dir: Path
    sources: tuple[Path, ...]
    description_template: str   # modelDescription.xml with "{GUID}" where the GUID goes (robot) or final
    fmi_version: str
    model_identifier: str
    guid: str | None            # fixed GUID from the user's XML, None = derive from the hash


def _plan(src_dir: Path | None) -> _Plan:
    if src_dir is None:
        sources = tuple(sorted(SOURCE_DIR.glob("*.c")) + sorted(SOURCE_DIR.glob("*.h")))
        template = robot_model_description("{GUID}")
        return _Plan(SOURCE_DIR, sources, template, "2.0", ROBOT_MODEL_IDENTIFIER, None)
    src_dir = Path(src_dir).resolve()
    md = src_dir / "modelDescription.xml"
    if not src_dir.is_dir():
        raise BuildError(f"source directory {src_dir} does not exist")
    if not md.is_file():
        raise BuildError(f"{src_dir} has no modelDescription.xml")
    sources = tuple(sorted(src_dir.glob("*.c")) + sorted(src_dir.glob("*.h")))
    if not any(p.suffix == ".c" for p in sources):
        raise BuildError(f"{src_dir} has no *.c files")
    text = md.read_text(encoding="utf-8")
    try:
        root = ET.fromstring(text.encode("utf-8"))
    except ET.ParseError as exc:
        raise BuildError(f"{md}: not well-formed XML: {exc}") from None
    version = root.get("fmiVersion", "")
    cs = root.find("CoSimulation")
    if cs is None or not cs.get("modelIdentifier"):
        raise BuildError(f"{md}: no <CoSimulation modelIdentifier=...> element (only co-simulation FMUs are built)")
    guid = root.get("guid") if version.startswith("2") else root.get("instantiationToken")
    if not version.startswith(("2.", "3.")) or not guid:
        raise BuildError(f"{md}: fmiVersion {version!r} / guid missing (FMI 2.0 or 3.0 required)")
    return _Plan(src_dir, sources, text, version, cs.get("modelIdentifier", ""), guid)


def _hash(plan: _Plan, include_dir: Path) -> str:
    h = hashlib.sha256()
    binaries, ext = _platform(plan.fmi_version)
    for part in (_BUILD_FORMAT, sys.platform, binaries, ext, " ".join(_CFLAGS), plan.model_identifier,
                 plan.description_template):
        h.update(part.encode("utf-8"))
        h.update(b"\0")
    for p in plan.sources:
        h.update(p.name.encode("utf-8") + b"\0" + p.read_bytes() + b"\0")
    for p in sorted(include_dir.glob("fmi*.h")):
        h.update(p.name.encode("utf-8") + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def build_fmu(out_dir: str | Path | None = None, *, src_dir: str | Path | None = None,
              force: bool = False) -> Path:
    """Build (or fetch from the cache) an FMU and return the path of the ``.fmu`` file.

    Args:
        out_dir: directory for the FMU (it is also the cache); default :func:`default_cache_dir`.
        src_dir: source directory of another FMU (``*.c``, ``*.h``, ``modelDescription.xml``);
            default: the robot plant in ``plant_fmu/src``.
        force: rebuild even if a cached FMU with the same hash exists.

    Raises:
        BuildError: no C compiler / FMI headers, compile error, malformed sources.
    """
    plan = _plan(Path(src_dir) if src_dir is not None else None)
    include_dir = fmi_include_dir()
    digest = _hash(plan, include_dir)
    out = Path(out_dir).expanduser() if out_dir is not None else default_cache_dir()
    target = out / f"{plan.model_identifier}-{digest[:16]}.fmu"
    if target.is_file() and not force:
        return target

    cc = find_compiler()
    guid = plan.guid or "{" + str(uuid.UUID(digest[:32])) + "}"
    description = plan.description_template.replace("{GUID}", guid) if plan.guid is None else plan.description_template
    binaries, ext = _platform(plan.fmi_version)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="robot-hil-fmu-") as tmp:
        tmpdir = Path(tmp)
        lib = tmpdir / "binaries" / binaries / (plan.model_identifier + ext)
        lib.parent.mkdir(parents=True)
        cmd = [cc, *_CFLAGS, *_link_flags(), "-I", str(plan.src_dir), "-I", str(include_dir),
               f'-DMODEL_GUID="{guid}"', f"-DMODEL_IDENTIFIER={plan.model_identifier}",
               *[str(p) for p in plan.sources if p.suffix == ".c"], "-o", str(lib), "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except OSError as exc:
            raise BuildError(f"cannot run the C compiler {cc}: {exc}") from None
        except subprocess.TimeoutExpired:
            raise BuildError(f"the C compiler {cc} did not finish within 300 s") from None
        if res.returncode != 0:
            raise BuildError(f"compiling {plan.src_dir} failed (exit {res.returncode}):\n"
                             f"$ {' '.join(cmd)}\n{res.stderr.strip()}")
        (tmpdir / "modelDescription.xml").write_text(description, encoding="utf-8")
        fd, partial = tempfile.mkstemp(prefix=target.stem + ".", suffix=".part", dir=out)
        os.close(fd)
        try:
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.write(tmpdir / "modelDescription.xml", "modelDescription.xml")
                zf.write(lib, f"binaries/{binaries}/{lib.name}")
            os.replace(partial, target)
        except BaseException:
            Path(partial).unlink(missing_ok=True)
            raise
    return target


# ---------------------------------------------------------------------------------------------
# CLI


def main(argv: Sequence[str] | None = None) -> int:
    """``robot-hil plant build [--out DIR] [--src DIR] [--force]``: print the FMU path.

    ``argv`` may start with the sub-command word ``build`` (as ``robot-hil plant`` passes it).
    Returns 0 on success, 1 on a build error (message on stderr), 2 on a usage error.
    """
    argv = list(argv) if argv is not None else sys.argv[1:]
    if argv and argv[0] == "build":
        argv = argv[1:]
    elif argv and not argv[0].startswith("-"):
        print(f"robot-hil plant: unknown command '{argv[0]}' (usage: robot-hil plant build [--out DIR])",
              file=sys.stderr)
        return 2
    ap = argparse.ArgumentParser(prog="robot-hil plant build",
                                 description="Build the plant FMU (cached by source hash) and print its path.")
    ap.add_argument("--out", type=Path, default=None,
                    help=f"output/cache directory (default: {default_cache_dir()})")
    ap.add_argument("--src", type=Path, default=None,
                    help="build another FMU from this source directory (*.c + modelDescription.xml)")
    ap.add_argument("--force", action="store_true", help="rebuild even if cached")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        path = build_fmu(args.out, src_dir=args.src, force=args.force)
    except BuildError as exc:
        print(f"robot-hil plant build: error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
