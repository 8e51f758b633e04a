"""hil.wire.eds.import_od against canopen's own parse: the same dictionary, a fresh one per
call, and a changed file parsed again."""

from __future__ import annotations

import canopen

from hil.wire.canopen_frames import EDS_PATH
from hil.wire.eds import import_od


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
