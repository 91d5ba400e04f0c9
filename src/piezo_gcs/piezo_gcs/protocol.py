"""The GCS 2.0 text protocol: commands, replies, error codes, data-recorder arrays.

As PI documents GCS 2.0: a command is a mnemonic and space-separated arguments ending in LF;
a query's mnemonic ends in ``?``; a reply is one or more lines ``item=value`` where every line
but the last ends with a space before the LF (so a reader knows more follows); ``ERR?``
returns the last error code and resets it. The data recorder's ``DRR?`` answers with a GCS
array: ``#`` header lines ending in ``# END_HEADER``, then rows of space-separated numbers
(the last row ends without the space). No ROS, no sockets: the emulator and the client both
use this module.
"""
from __future__ import annotations

import math

STOP_BYTE = b'\x18'
"""The single byte 24 (``#24``): stop everything, like ``STP``."""
DEFAULT_PORT = 50000
AXES = ('1', '2')
"""GCS axis identifiers of x and y."""

ERRORS = {
    0: 'no error',
    1: 'parameter syntax error',
    2: 'unknown command',
    3: 'command length out of limits',
    5: 'unallowable move attempted with servo off',
    7: 'position out of limits',
    10: 'controller was stopped by command (STP or #24)',
    15: 'invalid axis identifier',
    17: 'parameter out of range',
    54: 'unknown parameter',
    73: 'motion error: the host went silent, the outputs ramped to 0 V',
    79: 'open-loop commands (SVA) are not allowed when the servo is on',
    210: 'wave table underrun: a point was output before the host wrote it',
    211: 'data recorder points requested that are no longer (or not yet) recorded',
    212: 'wave generator or table identifier invalid',
}
"""Error codes this suite knows (``ERR?``). 0-17, 54 and 79 have PI's GCS meanings; 73
(PI's: motion commands not allowed while a wave generator is active) is taken here for the
host-silent safe state; 210-212 are the emulator's own (PI uses these numbers for file
errors, and its own codes for these conditions)."""


def error_text(code: int) -> str:
    """``code: meaning`` as a report shows it (unknown codes are said to be unknown)."""
    return f'{code}: {ERRORS.get(code, "unknown error code")}'


class GcsError(Exception):
    """A command the controller refused; ``code`` is what ``ERR?`` then returns."""

    def __init__(self, code: int, detail: str = '') -> None:
        super().__init__(f'GCS error {error_text(code)}' + (f' ({detail})' if detail else ''))
        self.code = code


class ProtocolError(Exception):
    """A reply that does not follow the protocol (garbled, truncated, wrong items)."""


def split_command(line: str) -> tuple[str, list[str]]:
    """(mnemonic upper-cased, arguments) of one command line (without its LF)."""
    parts = line.strip().split()
    if not parts:
        raise GcsError(1, 'empty command')
    return parts[0].upper(), parts[1:]


def format_reply(items) -> str:
    """Lines ``key=value`` of ``items`` ((key, value) pairs), continuation spaces, final LF."""
    lines = [f'{k}={v}' for k, v in items]
    if not lines:
        raise ValueError('a reply has at least one line')
    return ' \n'.join(lines) + '\n'


def reply_complete(text: str) -> bool:
    """True when ``text`` ends a reply: an LF not preceded by the continuation space."""
    return text.endswith('\n') and not text.endswith(' \n')


def parse_items(text: str) -> dict[str, str]:
    """{key: value} of a reply of ``key=value`` lines; ProtocolError if a line is not one."""
    out: dict[str, str] = {}
    for line in text.rstrip('\n').split('\n'):
        key, sep, value = line.rstrip(' ').partition('=')
        if not sep or not key:
            raise ProtocolError(f'reply line {line!r} is not item=value')
        out[key] = value
    return out


def parse_number(value: str, what: str) -> float:
    """A finite float of a reply field; ProtocolError otherwise."""
    try:
        v = float(value)
    except ValueError:
        raise ProtocolError(f'{what}: {value!r} is not a number') from None
    if not math.isfinite(v):
        raise ProtocolError(f'{what}: {value!r} is not finite')
    return v


def format_array(header: dict[str, object], rows) -> str:
    """A GCS array (``DRR?`` reply): the header, ``# END_HEADER``, one line per row."""
    head = [f'# {k} = {v}' for k, v in header.items()] + ['# END_HEADER']
    body = [' '.join(f'{x:.9g}' for x in row) for row in rows]
    return ' \n'.join(head + body) + '\n'


def parse_array(text: str, columns: int) -> tuple[dict[str, str], list[list[float]]]:
    """(header, rows) of a GCS array with ``columns`` numbers per row; ProtocolError if the
    header does not end, a row has another width, or a value is not a finite number."""
    lines = text.rstrip('\n').split('\n')
    header: dict[str, str] = {}
    for i, line in enumerate(lines):
        line = line.rstrip(' ')
        if line == '# END_HEADER':
            body = lines[i + 1:]
            break
        if not line.startswith('#'):
            raise ProtocolError(f'array header line {line!r} does not start with #')
        key, _, value = line[1:].partition('=')
        header[key.strip()] = value.strip()
    else:
        raise ProtocolError('array reply without # END_HEADER')
    rows = []
    for line in body:
        fields = line.split()
        if len(fields) != columns:
            raise ProtocolError(f'array row {line!r}: {len(fields)} values, {columns} expected')
        rows.append([parse_number(f, 'array value') for f in fields])
    ndata = header.get('NDATA')
    if ndata is not None and ndata.isdigit() and int(ndata) != len(rows):
        raise ProtocolError(f'array reply: NDATA = {ndata}, {len(rows)} rows')
    return header, rows
