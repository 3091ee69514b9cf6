"""The fusion center's two-slot checkpoint: the newest whole slot is read, a torn write falls
back to the older slot, another session's file is refused, sweeps come back up to the step."""

from __future__ import annotations

import numpy as np
import pytest

from activesense.runtime import checkpoint as ck


def _doc(k: int, n: int = 3) -> dict:
    rng = np.random.default_rng(k)
    return {"step": k, "P": ck.pack_array(rng.standard_normal((3 * n, 3 * n))),
            "order": ck.pack_array(np.arange(n, dtype=np.int64))}  # fmt: skip


def test_newest_slot_is_read_with_its_arrays(tmp_path):
    path = tmp_path / "c" / "fusion.ckpt"
    w = ck.Checkpoint(path, "s1")
    for k in range(7):
        w.write(k, _doc(k))
        w.add_sweeps(k, k % 4 + 1)
    w.close()
    k, doc, sweeps = ck.read(path, "s1")
    assert k == 6 and doc["step"] == 6
    P = ck.unpack_array(doc["P"])
    assert np.array_equal(P, ck.unpack_array(_doc(6)["P"])) and P.flags.writeable
    assert ck.unpack_array(doc["order"]).dtype == np.int64
    assert sweeps == [k % 4 + 1 for k in range(6)]  # the steps before the checkpoint's


def test_a_torn_write_falls_back_to_the_older_slot(tmp_path):
    path = tmp_path / "fusion.ckpt"
    w = ck.Checkpoint(path, "s1")
    for k in range(5):
        w.write(k, _doc(k))
    w.close()
    raw = bytearray(path.read_bytes())
    # step 4 went into slot 0: corrupt a byte of its document (a write cut short)
    raw[100] ^= 0xFF
    path.write_bytes(bytes(raw))
    k, doc, _ = ck.read(path, "s1")
    assert k == 3 and doc["step"] == 3


def test_a_larger_document_lays_the_file_out_again(tmp_path):
    path = tmp_path / "fusion.ckpt"
    w = ck.Checkpoint(path, "s1")
    w.write(0, _doc(0, 3))
    w.write(1, _doc(1, 3))
    w.write(2, _doc(2, 30))  # 90 x 90: a larger slot
    w.write(3, _doc(3, 30))
    w.close()
    k, doc, _ = ck.read(path, "s1")
    assert k == 3 and ck.unpack_array(doc["P"]).shape == (90, 90)


def test_another_sessions_checkpoint_is_refused(tmp_path):
    path = tmp_path / "fusion.ckpt"
    w = ck.Checkpoint(path, "s1")
    w.write(0, _doc(0))
    w.close()
    with pytest.raises(ck.CheckpointError, match="s1"):
        ck.read(path, "s2")
    with pytest.raises(ck.CheckpointError, match="no valid slot"):
        (tmp_path / "bad.ckpt").write_bytes(b"garbage" * 100)
        ck.read(tmp_path / "bad.ckpt", "s1")
    with pytest.raises(ck.CheckpointError):
        ck.read(tmp_path / "missing.ckpt", "s1")
