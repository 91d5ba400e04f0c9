"""Arguments of GCS command lines as the emulated controller (``piezo_gcs.device``) reads
them: integers (decimal or ``0x`` hex), finite reals, groups of a fixed size, axis identifiers
and 1-based generator and table identifiers, each refused with its GCS error code (1: syntax,
15: axis, the caller's code for an identifier); and ``_num``, how a reply writes a real.
The codes' meanings: ``piezo_gcs.protocol.ERRORS``.
"""
from __future__ import annotations

import math
import re

from .protocol import AXES, GcsError

_INT = re.compile(r'[+-]?(?:0[xX][0-9a-fA-F]+|[0-9]+)\Z')


def parse_int(text: str) -> int:
    """A GCS integer argument (decimal or ``0x`` hex); GcsError(1) otherwise."""
    if not _INT.match(text):
        raise GcsError(1, f'{text!r} is not an integer')
    return int(text, 0) if 'x' in text.lower() else int(text, 10)


def parse_float(text: str) -> float:
    """A finite GCS real argument; GcsError(1) otherwise."""
    try:
        v = float(text)
    except ValueError:
        raise GcsError(1, f'{text!r} is not a number') from None
    if not math.isfinite(v) or '_' in text:
        raise GcsError(1, f'{text!r} is not a finite number')
    return v


def _groups(args: list[str], size: int) -> list[list[str]]:
    if not args or len(args) % size:
        raise GcsError(1, f'expected groups of {size} arguments')
    return [args[i:i + size] for i in range(0, len(args), size)]


def _axis(text: str) -> int:
    try:
        return AXES.index(text)
    except ValueError:
        raise GcsError(15, f'axis {text!r}') from None


def _axes(args: list[str]) -> list[int]:
    return [_axis(a) for a in args] if args else list(range(len(AXES)))


def _ids(args: list[str], count: int, code: int) -> list[int]:
    """1-based identifiers (generators, tables) in 1..count; all of them when none given."""
    if not args:
        return list(range(1, count + 1))
    out = []
    for a in args:
        i = parse_int(a)
        if not 1 <= i <= count:
            raise GcsError(code, f'identifier {a!r}')
        out.append(i)
    return out


def _num(v: float) -> str:
    return f'{v:.9g}'
