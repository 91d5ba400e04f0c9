"""The emulated controller's data recorder.

Record tables 1..8 each take one signal of one axis (``DRC``: target, position, error,
output, feedforward or servo output); every ``RTR`` servo cycles the cycle
(``piezo_gcs.servo_cycle``) writes one sample of all tables into a ring of the last
``recorder_points``, restarted by ``RTR`` and by a wave-generator start. ``DRL?`` is the
number of points recorded, ``DRR?`` reads points as a GCS array (error 211 for points no
longer or not yet recorded). The state is the controller's (``piezo_gcs.device``).
"""
from __future__ import annotations

from operator import itemgetter

import numpy as np

from .arguments import _axis, _groups, _ids, _num, parse_int
from .protocol import format_array, format_reply, GcsError

N_RECORD_TABLES = 8

# data-recorder options -> (slot in the per-axis signal block, name)
RECORD_OPTIONS = {
    0: (None, 'nothing'),
    1: (0, 'target position [um]'),
    2: (1, 'current position [um]'),
    3: (2, 'position error [um]'),
    7: (3, 'output voltage [V]'),
    8: (4, 'feedforward voltage [V]'),
    9: (5, 'servo output [V]'),
}
_SIGNALS_PER_AXIS = 6
_ZERO_SIGNAL = 2 * _SIGNALS_PER_AXIS
DEFAULT_RECORD_TABLES = ((1, 1), (1, 2), (2, 1), (2, 2), (1, 7), (2, 7), (1, 8), (2, 8))
"""(axis, option) of record tables 1..8 at power-on."""


class DataRecorder:
    """The data-recorder commands and queries of :class:`~piezo_gcs.device.EmulatedController`
    (a mixin: the state is the controller's; the cycle takes the samples)."""

    def _q_drc(self, args):
        return format_reply((str(t), '%d %d' % self.record_config[t - 1])
                            for t in _ids(args, N_RECORD_TABLES, 17))

    def _q_rtr(self, args):
        if args:
            raise GcsError(1)
        return f'{self.rtr}\n'

    def _q_drl(self, args):
        return format_reply((str(t), self.recorded) for t in _ids(args, N_RECORD_TABLES, 17))

    def _q_drr(self, args):
        if len(args) < 2:
            raise GcsError(1, 'DRR? start n [rt ...]')
        start, n = parse_int(args[0]), parse_int(args[1])
        tables = _ids(args[2:], N_RECORD_TABLES, 17)
        if start < 1 or n < 0:
            raise GcsError(17, 'start >= 1, n >= 0')
        first = max(1, self.recorded - len(self._ring) + 1)
        if n and (start < first or start + n - 1 > self.recorded):
            raise GcsError(211, f'points {start}..{start + n - 1}; {first}..{self.recorded} '
                                'are available')
        rows = (np.arange(n) + (start - 1) % len(self._ring)) % len(self._ring)
        data = self._ring[np.ix_(rows, [t - 1 for t in tables])]   # a copy
        header = {'TYPE': 1, 'SEPARATOR': 32, 'DIM': len(tables),
                  'SAMPLE_TIME': _num(self.rtr * self.dt), 'NDATA': n}
        for i, t in enumerate(tables):
            axis, option = self.record_config[t - 1]
            header[f'NAME{i}'] = f'{RECORD_OPTIONS[option][1]} of axis {axis}'
        return lambda: format_array(header, data.tolist())

    def _c_drc(self, args):
        triples = []
        for t, a, option in _groups(args, 3):
            t, a, option = parse_int(t), _axis(a), parse_int(option)
            if not 1 <= t <= N_RECORD_TABLES or option not in RECORD_OPTIONS:
                raise GcsError(17, f'record table 1..{N_RECORD_TABLES}, option in '
                                   f'{sorted(RECORD_OPTIONS)}')
            triples.append((t, a, option))
        for t, a, option in triples:
            self.record_config[t - 1] = (a + 1, option)
        self._update_record_getter()

    def _c_rtr(self, args):
        if len(args) != 1:
            raise GcsError(1, 'RTR rate')
        rate = parse_int(args[0])
        if not 1 <= rate <= 1_000_000:
            raise GcsError(17, 'RTR rate in 1..1e6 cycles')
        self.rtr = rate
        self._restart_recording()

    def _restart_recording(self) -> None:
        self.recorded = 0
        self._rec_left = 1

    def _update_record_getter(self) -> None:
        idx = []
        for axis, option in self.record_config:
            slot = RECORD_OPTIONS[option][0]
            idx.append(_ZERO_SIGNAL if slot is None else (axis - 1) * _SIGNALS_PER_AXIS + slot)
        self._record_getter = itemgetter(*idx)
