"""Object dictionaries from EDS files, parsed once: :func:`import_od` is
``canopen.import_od(path, node_id=...)`` with the parse kept (pickled) for the next call with
the same file and node ID — about 1 ms instead of 15-45 ms per node, which each bench open and
cabinet start pays six or seven times. Every call returns an object dictionary of its own
(nothing is shared between callers); a file whose content changed is parsed again (the key
holds its SHA-256).

The parse is kept twice:

* in this process: at most :data:`CACHED` parses (least recently used first out);
* on disk, for the next process (a cabinet process starts 0.3 s sooner): in :func:`cache_dir`,
  one file per (content, node ID, canopen version, Python version), written whole then renamed,
  at most :data:`CACHED_FILES` of them (the oldest removed first). A file that does not load is
  parsed again and replaced; a cache that cannot be written is simply not used. The files are as
  trusted as the FMUs built beside them (a user who can write there can run code as you).
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import sys
import tempfile
from pathlib import Path
from typing import Any

#: how many (file, node ID) parses this process keeps
CACHED = 64
#: how many parse files the disk cache keeps
CACHED_FILES = 256


def cache_dir() -> Path:
    """The EDS parse cache: ``eds`` in robot-hil's cache directory (``$ROBOT_HIL_CACHE_DIR``,
    else the user cache: :func:`plant_fmu.build.cache_root`)."""
    from plant_fmu.build import cache_root

    return cache_root() / "eds"


def _file_name(node_id: int | None, digest: str) -> str:
    import canopen

    py = f"{sys.version_info[0]}{sys.version_info[1]}"
    return f"{digest}-node{node_id}-canopen{canopen.__version__}-py{py}.pickle"


def _load(path: Path) -> bytes | None:
    try:
        data = path.read_bytes()
        pickle.loads(data)  # a truncated or foreign file is parsed again
    except Exception:  # noqa: BLE001 - any unreadable file: parse instead
        return None
    return data


def _store(folder: Path, name: str, data: bytes) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".eds-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, folder / name)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        files = sorted(folder.glob("*.pickle"), key=lambda p: p.stat().st_mtime)
        for old in files[:max(0, len(files) - CACHED_FILES)]:
            old.unlink(missing_ok=True)
    except OSError:  # a read-only or full cache: parse each time
        pass


@functools.lru_cache(maxsize=CACHED)
def _parsed(path: str, node_id: int | None, digest: str) -> bytes:
    import canopen

    folder, name = cache_dir(), _file_name(node_id, digest)
    data = _load(folder / name)
    if data is None:
        data = pickle.dumps(canopen.import_od(path, node_id=node_id), protocol=pickle.HIGHEST_PROTOCOL)
        _store(folder, name, data)
    return data


def import_od(path: str | Path, node_id: int | None = None) -> Any:
    """A fresh ``canopen.ObjectDictionary`` of the EDS file ``path`` for ``node_id`` (its errors
    as canopen raises them; a missing file: ``OSError``)."""
    p = Path(path).resolve()
    return pickle.loads(_parsed(str(p), node_id, hashlib.sha256(p.read_bytes()).hexdigest()))


__all__ = ["CACHED", "CACHED_FILES", "cache_dir", "import_od"]
