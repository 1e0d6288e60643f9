"""A compressed ``.npz`` that grows: fields appended row by row, each write paying for the new rows.

An ``.npz`` is a zip of ``.npy`` members, each deflate-compressed. A growing field keeps its
raw-deflate stream open: new rows are compressed once, when they are added, and a write finishes
a copy of the stream (:meth:`zlib.Compress.copy`), so the rows written before are never
compressed again. The member's ``.npy`` header, which holds the shape, goes first as a stored
deflate block of its own (the rows' stream never refers back to it), and the member's CRC-32 is
the header's combined with the rows' (zlib's ``crc32_combine``, below). What is left that grows
with the file is copying its bytes to the disk. ``numpy.load`` reads the file as any
``numpy.savez_compressed`` one, field for field the same arrays.
"""
from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np

from .durable import write_file

_POLY = 0xEDB88320  # CRC-32, reflected


def _multmodp(a: int, b: int) -> int:
    """``a * b`` modulo the CRC-32 polynomial (zlib's ``multmodp``; ``a`` nonzero)."""
    m, p = 1 << 31, 0
    while True:
        if a & m:
            p ^= b
            if not a & (m - 1):
                return p
        m >>= 1
        b = (b >> 1) ^ _POLY if b & 1 else b >> 1


def _x2n_table() -> list[int]:
    p, table = 1 << 30, []  # x^1
    for _ in range(32):
        table.append(p)
        p = _multmodp(p, p)
    return table


_X2N = _x2n_table()


def crc32_combine(crc1: int, crc2: int, len2: int) -> int:
    """The CRC-32 of ``A + B`` from ``crc1 = crc32(A)``, ``crc2 = crc32(B)`` and ``len2 = len(B)``
    (zlib's ``crc32_combine``: ``crc1`` times ``x^(8 len2)``, plus ``crc2``)."""
    p, n, k = 1 << 31, len2, 3
    while n:
        if n & 1:
            p = _multmodp(_X2N[k & 31], p)
        n >>= 1
        k += 1
    return _multmodp(p, crc1) ^ crc2


def _npy_header(dtype: np.dtype, shape: tuple) -> bytes:
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": np.lib.format.dtype_to_descr(dtype),
                                                "fortran_order": False, "shape": shape})
    return out.getvalue()


def _plain(key: str, value, what: str) -> np.ndarray:
    arr = np.array(value) if isinstance(value, str) else np.asarray(value)
    if arr.dtype == object:
        raise TypeError(f"{what} field {key!r} is not a plain array")
    return arr


class _Rows:
    """One growing member: ``[n, *tail]`` rows of one dtype, compressed as they come."""

    def __init__(self, dtype: np.dtype, tail: tuple):
        self.dtype, self.tail, self.n = dtype, tail, 0
        self.z = zlib.compressobj(zlib.Z_DEFAULT_COMPRESSION, zlib.DEFLATED, -15)
        self.chunks: list[bytes] = []
        self.crc, self.size = 0, 0

    def extend(self, rows: np.ndarray) -> None:
        if rows.dtype != self.dtype or rows.shape[1:] != self.tail:
            raise ValueError(f"rows {rows.dtype}{list(rows.shape)} do not continue {self.dtype}[N, {list(self.tail)}]")
        data = np.ascontiguousarray(rows).tobytes()
        self.chunks.append(self.z.compress(data))
        self.crc, self.size, self.n = zlib.crc32(data, self.crc), self.size + len(data), self.n + len(rows)

    def member(self) -> tuple[int, int, list[bytes]]:
        """``(uncompressed size, CRC-32, compressed parts)`` of the member as it stands."""
        header = _npy_header(self.dtype, (self.n,) + self.tail)
        stored = b"\x00" + struct.pack("<HH", len(header), len(header) ^ 0xFFFF) + header  # not the last block
        crc = crc32_combine(zlib.crc32(header), self.crc, self.size)
        return len(header) + self.size, crc, [stored, *self.chunks, self.z.copy().flush()]


class GrowingNpz:
    """Fields of an ``.npz`` to be written again and again as some of them grow. ``set`` gives
    a field whole (compressed again only when it changed), ``extend`` adds rows to a growing one
    (``[n, ...]``, its dtype and trailing shape fixed by its first rows), ``reset`` empties one."""

    def __init__(self, what: str = "run"):
        self.what = what
        self.members: dict[str, _Rows | tuple | None] = {}  # whole fields: (array, (size, crc, parts))

    def set(self, key: str, value) -> None:
        arr = _plain(key, value, self.what)
        old = self.members.get(key)
        if isinstance(old, tuple) and old[0].dtype == arr.dtype and np.array_equal(old[0], arr):
            return
        raw = io.BytesIO()
        np.lib.format.write_array(raw, arr, allow_pickle=False)
        data = raw.getvalue()
        z = zlib.compressobj(zlib.Z_DEFAULT_COMPRESSION, zlib.DEFLATED, -15)
        self.members[key] = (arr.copy(), (len(data), zlib.crc32(data), [z.compress(data) + z.flush()]))

    def extend(self, key: str, rows) -> None:
        rows = _plain(key, rows, self.what)
        if self.members.get(key) is None:
            self.members[key] = _Rows(rows.dtype, rows.shape[1:])
        self.members[key].extend(rows)

    def reset(self, key: str) -> None:
        """Empty a growing field, keeping its place among the fields (its next rows set its dtype)."""
        self.members[key] = None

    def write(self, path: str | Path) -> Path:
        """Write the file durably (:func:`torchagent.durable.write_file`)."""
        parts = _zip([(key + ".npy",) + (m.member() if isinstance(m, _Rows) else m[1])
                      for key, m in self.members.items() if m is not None])
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                fh.writelines(parts)

        return write_file(path, write)


def _zip(members: list[tuple[str, int, int, list[bytes]]]) -> list[bytes]:
    """The bytes of a zip of deflated members ``(name, size, crc, compressed parts)``."""
    out, central, offset = [], [], 0
    for name, size, crc, parts in members:
        raw = name.encode()
        csize = sum(map(len, parts))
        if max(size, csize, offset) >= 0xFFFFFFFF:
            raise OverflowError(f"{name}: over 4 GiB, past a plain zip's limits")
        fixed = (8, 0, 0x21, crc, csize, size, len(raw))  # deflated, 1980-01-01 00:00
        out += [struct.pack("<4s2B4HL2L2H", b"PK\x03\x04", 20, 0, 0, *fixed, 0) + raw, *parts]
        central.append(struct.pack("<4s4B4HL2L5H2L", b"PK\x01\x02", 20, 3, 20, 0, 0, *fixed, 0, 0, 0, 0,
                                   0o644 << 16, offset) + raw)
        offset += 30 + len(raw) + csize
    cd = b"".join(central)
    return out + [cd, struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, len(members), len(members), len(cd), offset, 0)]
