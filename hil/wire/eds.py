"""Object dictionaries from EDS files, parsed once per process: :func:`import_od` is
``canopen.import_od(path, node_id=...)`` with the parse kept (pickled) for the next call with
the same file and node ID — about 1 ms instead of 15-35 ms per node, which each bench open
and cabinet start pays six or seven times. Every call returns an object dictionary of its own
(nothing is shared between callers); a file whose content changed is parsed again (the key
holds its SHA-256); at most :data:`CACHED` parses are kept (least recently used first out).
"""

from __future__ import annotations

import functools
import hashlib
import pickle
from pathlib import Path
from typing import Any

#: how many (file, node ID) parses are kept
CACHED = 64


@functools.lru_cache(maxsize=CACHED)
def _parsed(path: str, node_id: int | None, digest: str) -> bytes:
    import canopen

    return pickle.dumps(canopen.import_od(path, node_id=node_id), protocol=pickle.HIGHEST_PROTOCOL)


def import_od(path: str | Path, node_id: int | None = None) -> Any:
    """A fresh ``canopen.ObjectDictionary`` of the EDS file ``path`` for ``node_id`` (its errors
    as canopen raises them; a missing file: ``OSError``)."""
    p = Path(path).resolve()
    return pickle.loads(_parsed(str(p), node_id, hashlib.sha256(p.read_bytes()).hexdigest()))


__all__ = ["CACHED", "import_od"]
