"""hil.wire.eds.import_od against canopen's own parse: the same dictionary, a fresh one per
call, a changed file parsed again; the parse kept on disk for the next process, bounded, and
parsed again when its file is bad."""

from __future__ import annotations

import pickle

import canopen

import hil.wire.eds as eds_module
from hil.wire.canopen_frames import EDS_PATH
from hil.wire.eds import _parsed, cache_dir, import_od


def _content(od) -> list[tuple]:
    out = []
    for obj in od.values():
        subs = obj.values() if hasattr(obj, "values") else [obj]
        for v in subs:
            out.append((v.index, v.subindex, v.name, v.data_type, v.access_type, v.default, v.value))
    return sorted(out, key=lambda t: (t[0], t[1]))


def test_import_od_equals_canopens_parse_and_each_call_has_its_own(tmp_path):
    ref = canopen.import_od(str(EDS_PATH), node_id=3)
    a, b = import_od(EDS_PATH, node_id=3), import_od(EDS_PATH, node_id=3)
    assert _content(a) == _content(ref) == _content(b) and a is not b
    assert _content(import_od(EDS_PATH, node_id=4)) == _content(canopen.import_od(str(EDS_PATH), node_id=4))
    a[0x1017].default = 4321  # a caller changing its dictionary changes nobody else's
    assert import_od(EDS_PATH, node_id=3)[0x1017].default == ref[0x1017].default != 4321
    # a file that changed is read again
    eds = tmp_path / "drive.eds"
    text = EDS_PATH.read_text(encoding="utf-8")
    eds.write_text(text, encoding="utf-8")
    assert import_od(eds, node_id=3)[0x1018][2].default == 0x402  # the product code
    eds.write_text(text.replace("DefaultValue=0x00000402", "DefaultValue=0x00000999", 1), encoding="utf-8")
    assert import_od(eds, node_id=3)[0x1018][2].default == 0x999


def test_a_parse_on_disk_serves_the_next_process_and_a_bad_file_is_parsed_again(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOT_HIL_CACHE_DIR", str(tmp_path))
    assert cache_dir() == tmp_path / "eds"
    eds = tmp_path / "drive.eds"
    eds.write_text(EDS_PATH.read_text(encoding="utf-8"), encoding="utf-8")
    _parsed.cache_clear()
    first, ref = import_od(eds, node_id=5), canopen.import_od(str(eds), node_id=5)
    files = list(cache_dir().glob("*.pickle"))
    assert len(files) == 1 and not list(cache_dir().glob("*.tmp"))
    # a new process: nothing kept in memory, and no parse (canopen's would fail here)
    _parsed.cache_clear()
    monkeypatch.setattr(canopen, "import_od", _no_parse)
    assert _content(import_od(eds, node_id=5)) == _content(first) == _content(ref)
    # a truncated file is not used: parsed again, and the file replaced by a whole one
    monkeypatch.undo()
    monkeypatch.setenv("ROBOT_HIL_CACHE_DIR", str(tmp_path))
    files[0].write_bytes(files[0].read_bytes()[:100])
    _parsed.cache_clear()
    assert _content(import_od(eds, node_id=5)) == _content(first)
    assert _content(pickle.loads(files[0].read_bytes())) == _content(first)


def test_the_disk_cache_keeps_at_most_its_bound_and_an_unwritable_one_is_not_used(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOT_HIL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(eds_module, "CACHED_FILES", 3)
    _parsed.cache_clear()
    for node in range(1, 6):
        import_od(EDS_PATH, node_id=node)
    names = sorted(p.name for p in cache_dir().glob("*.pickle"))
    assert len(names) == 3 and all(f"-node{n}-" in " ".join(names) for n in (3, 4, 5))
    # a cache folder that cannot be made (a file is in the way): the parse is returned anyway
    blocked = tmp_path / "blocked"
    blocked.write_text("not a folder")
    monkeypatch.setenv("ROBOT_HIL_CACHE_DIR", str(blocked))
    _parsed.cache_clear()
    assert _content(import_od(EDS_PATH, node_id=2)) == _content(canopen.import_od(str(EDS_PATH), node_id=2))


def _no_parse(*args, **kwargs):
    raise AssertionError("parsed although the disk cache holds the parse")
