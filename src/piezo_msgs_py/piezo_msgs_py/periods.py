"""Period arithmetic of the graph: period index k <-> stamp <-> t_k.

Every message of one command period k carries the stamp t_k = k Ts as an exact integer number
of nanoseconds (``k * period_ns``), in both modes (it is plant time, not wall time). A
consumer turns a stamp back into k with :meth:`Periods.index` and takes t_k = k * Ts in
float64 from k, never from the stamp, so every node computes with the same t_k as the batch
loop (``numpy.arange(n) * Ts``).
"""
from __future__ import annotations

import struct

import numpy as np


class Periods:
    """Conversion between period index k, stamps and t_k for period ``period`` [s]."""

    def __init__(self, period: float) -> None:
        if not period > 0.0:
            raise ValueError('period must be > 0')
        self.period = float(period)
        self.period_ns = int(round(period * 1e9))
        if self.period_ns <= 0:
            raise ValueError('period must be at least 1 ns')

    def t(self, k: int) -> float:
        """Return t_k = k Ts [s] (float64, as the batch loop computes it)."""
        return float(np.float64(k) * self.period)

    def stamp(self, k: int):
        """Return the builtin_interfaces/Time of period k."""
        from builtin_interfaces.msg import Time
        ns = int(k) * self.period_ns
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def stamp_fields(self, k: int):
        """:meth:`stamp` as a plain ``cdr.Stamp`` (sec, nanosec), without a message object:
        what a ``SampleBlock`` row takes, at a fraction of the cost."""
        from .cdr import Stamp
        sec, nsec = divmod(int(k) * self.period_ns, 1_000_000_000)
        return Stamp(sec, nsec)

    def index(self, stamp) -> int:
        """Return the period index k of a stamp (nearest period)."""
        return self.index_ns(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))

    def index_ns(self, ns: int) -> int:
        """Return the period index k of a time in nanoseconds (nearest period)."""
        return (ns + self.period_ns // 2) // self.period_ns


_CDR_STAMP = struct.Struct('<iI')  # header.stamp (sec, nanosec) after the 4-byte CDR_LE header


def raw_stamp_ns(buf: bytes) -> int | None:
    """header.stamp [ns] of serialized JointState/JointTrajectory bytes, without parsing the
    rest (None unless CDR little endian and long enough)."""
    if len(buf) < 12 or bytes(buf[:2]) != b'\x00\x01':
        return None
    sec, nsec = _CDR_STAMP.unpack_from(buf, 4)
    return sec * 1_000_000_000 + nsec
