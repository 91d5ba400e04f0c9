"""Fault injection into the emulated controller's replies (``XFI``), to test a host's fault
handling: ``XFI GARBLE n``, ``TRUNCATE n`` and ``DELAY n s`` spoil the next ``n`` replies to
clients other than the one that armed the fault (digits and signs garbled, the reply cut to
half its length, or the reply to be sent ``s`` seconds late); ``XFI REFUSE n mnemonic
code`` refuses the next ``n`` commands ``mnemonic`` from other clients with ``code`` (not
executed, as a controller refuses a command it cannot run now); ``XFI ERROR code`` sets the
error code ``ERR?`` returns.
"""
from __future__ import annotations

from .arguments import parse_float, parse_int
from .protocol import GcsError

MAX_FAULT_DELAY = 60.0
"""Longest ``XFI DELAY`` [s]."""
_GARBLE = str.maketrans('0123456789=.-', 'oIZEhSbTBq?,~')
_USAGE = 'XFI GARBLE|TRUNCATE n, XFI DELAY n s, XFI REFUSE n mnemonic code, XFI ERROR code'


class FaultInjection:
    """``XFI`` and its effect on replies, of :class:`~piezo_gcs.device.EmulatedController`
    (a mixin: the armed fault is the controller's ``_fault``)."""

    def _c_xfi(self, args, client_id):
        if not args:
            raise GcsError(1, _USAGE)
        kind = args[0].upper()
        if kind == 'ERROR' and len(args) == 2:
            code = parse_int(args[1])
            if code < 0:
                raise GcsError(17)
            self.error = code
            return None
        if kind == 'REFUSE' and len(args) == 4:
            n, mnemonic, code = parse_int(args[1]), args[2].upper(), parse_int(args[3])
            if n < 0 or code <= 0 or mnemonic not in self._commands:
                raise GcsError(17, 'n >= 0, a known mnemonic, code > 0')
            self._refusal = (mnemonic, n, code, client_id) if n else None
            return None
        if kind in ('GARBLE', 'TRUNCATE') and len(args) == 2:
            n, seconds = parse_int(args[1]), 0.0
        elif kind == 'DELAY' and len(args) == 3:
            n, seconds = parse_int(args[1]), parse_float(args[2])
        else:
            raise GcsError(1, _USAGE)
        if n < 0 or not 0.0 <= seconds <= MAX_FAULT_DELAY:
            raise GcsError(17, f'n >= 0, 0 <= s <= {MAX_FAULT_DELAY}')
        self._fault = (kind, n, seconds, client_id) if n else None
        return None

    def _check_refusal(self, mnemonic: str, client_id: object) -> None:
        """Raise the armed ``XFI REFUSE`` code if it is for this command and client."""
        refusal = self._refusal
        if refusal is None or refusal[0] != mnemonic or refusal[3] == client_id:
            return
        _, n, code, owner = refusal
        self._refusal = (mnemonic, n - 1, code, owner) if n > 1 else None
        raise GcsError(code, f'{mnemonic} refused (XFI REFUSE)')

    def _apply_fault(self, reply: str, client_id: object) -> tuple[str, float]:
        fault = self._fault
        if fault is None or fault[3] == client_id:
            return reply, 0.0
        kind, n, seconds, owner = fault
        self._fault = (kind, n - 1, seconds, owner) if n > 1 else None
        if kind == 'GARBLE':
            return reply.translate(_GARBLE), 0.0
        if kind == 'TRUNCATE':
            return reply[:max(1, len(reply) // 2)].rstrip('\n') or reply[0], 0.0
        return reply, seconds
