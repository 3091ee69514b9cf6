"""The fusion center's checkpoint: two slots in one file, written in place each step.

A checkpoint is a msgpack document (arrays as dtype, shape and little-endian bytes). Step k's
goes into slot ``k % 2`` of the file with one ``pwrite`` (no new file, no rename), behind a
header that names the session, the step, the document's length and its CRC-32. A reader takes
the valid slot (magic, session, length and CRC right) of the highest step. A write cut short by
the process's death leaves a slot whose CRC fails, and the other slot, one step older, whole;
the data of a finished write is in the kernel's page cache, which outlives the process. A power
loss or a kernel crash is survived too only with ``fsync`` (one disk flush per step).

The per-step ring sweeps (the fusion center's statistics) go to a side file, one int64 appended
per step, read back up to the checkpoint's step.

A checkpoint is only read by the session that wrote it: its id is in every slot's header.
"""

from __future__ import annotations

import os
import struct
import sys
import zlib
from pathlib import Path

import msgpack
import numpy as np

_MAGIC = b"ASCK"
# magic, step, document bytes, CRC-32 of (session id + document), session id bytes
_HEAD = struct.Struct("<4sqIIH")
#: the side file of the sweeps (beside the checkpoint)
SWEEPS_SUFFIX = ".sweeps"


class CheckpointError(ValueError):
    """No usable checkpoint: missing, of another session, or no valid slot."""


def pack_array(a) -> list:
    """``[dtype str, shape, bytes]`` of an array, little-endian."""
    a = np.asarray(a)
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and sys.byteorder == "big"):
        a = a.astype(a.dtype.newbyteorder("<"))
    return [a.dtype.newbyteorder("<").str, list(a.shape), a.tobytes()]  # tobytes: C order


def unpack_array(v) -> np.ndarray:
    dtype, shape, data = v
    dt = np.dtype(dtype)
    return np.frombuffer(data, dtype=dt).reshape(shape).astype(dt.newbyteorder("="))


class Checkpoint:
    """The checkpoint file of one session's fusion center, open for writing.

    Parameters
    ----------
    path : path-like
        The file (its folder is created). An existing file is kept (a respawned process goes
        on writing it).
    session : str
        The session id, written in every slot and checked on reading.
    fsync : bool
        Flush each write to the disk (power-loss safety), at a disk flush per step.
    """

    def __init__(self, path, session: str, fsync: bool = False):
        self.path = Path(path)
        self.session = str(session).encode()
        self.fsync = bool(fsync)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        self._sweeps = os.open(
            self.path.with_name(self.path.name + SWEEPS_SUFFIX), os.O_WRONLY | os.O_CREAT, 0o600
        )
        self._slot = 0  # bytes of a slot, grown (and the file laid out again) when needed

    def close(self) -> None:
        for fd in (self._fd, self._sweeps):
            try:
                os.close(fd)
            except OSError:
                pass

    def write(self, step: int, doc: dict) -> None:
        """Write ``doc`` as the checkpoint of ``step`` (into slot ``step % 2``)."""
        data = msgpack.packb(doc, use_bin_type=True)
        crc = zlib.crc32(data, zlib.crc32(self.session))
        head = _HEAD.pack(_MAGIC, int(step), len(data), crc, len(self.session)) + self.session
        rec = head + data
        if len(rec) > self._slot:
            # a larger slot (the first write, or a larger team): the file is laid out anew and
            # the older slot dropped; this write is then the only checkpoint
            self._slot = 1 << max(12, (2 * len(rec) - 1).bit_length())
            os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, rec, (int(step) % 2) * self._slot)
        if self.fsync:
            os.fsync(self._fd)

    def add_sweeps(self, step: int, sweeps: int) -> None:
        """Record the ring's sweeps of ``step`` (the side file's entry ``step``)."""
        os.pwrite(self._sweeps, struct.pack("<q", int(sweeps)), 8 * int(step))
        if self.fsync:
            os.fsync(self._sweeps)


def read(path, session: str) -> tuple[int, dict, list[int]]:
    """(step, document, sweeps of the steps before it) of the newest valid slot of the
    checkpoint at ``path`` written by ``session``; CheckpointError when there is none."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path}: {exc}") from None
    want = str(session).encode()
    best = None
    others = set()
    for off in _slot_offsets(raw):
        got = _slot_at(raw, off)
        if got is None:
            continue
        step, sid, data, crc = got
        if sid != want:
            others.add(sid.decode(errors="replace"))
            continue
        if zlib.crc32(data, zlib.crc32(sid)) != crc:
            continue
        if best is None or step > best[0]:
            best = (step, data)
    if best is None:
        if others:
            raise CheckpointError(
                f"checkpoint {path}: written by session {sorted(others)}, not {session!r}"
            )
        raise CheckpointError(f"checkpoint {path}: no valid slot")
    step, data = best
    sweeps = []
    side = path.with_name(path.name + SWEEPS_SUFFIX)
    if side.exists():
        b = side.read_bytes()[: 8 * step]
        sweeps = [int(x) for x in np.frombuffer(b[: len(b) // 8 * 8], dtype="<i8")]
    return step, msgpack.unpackb(data, raw=False), sweeps


def _slot_at(raw: bytes, off: int):
    if off + _HEAD.size > len(raw):
        return None
    magic, step, n, crc, ns = _HEAD.unpack_from(raw, off)
    if magic != _MAGIC:
        return None
    start = off + _HEAD.size
    if start + ns + n > len(raw):
        return None
    sid = raw[start : start + ns]
    return step, sid, raw[start + ns : start + ns + n], crc


def _slot_offsets(raw: bytes) -> list[int]:
    """Slot 0 at offset 0; slot 1 at the slot size, a power of two >= 4096 (found by its
    magic, since the file does not store the size)."""
    offs = [0]
    size = 4096
    while size < len(raw):
        if raw[size : size + 4] == _MAGIC:
            offs.append(size)
        size *= 2
    return offs
