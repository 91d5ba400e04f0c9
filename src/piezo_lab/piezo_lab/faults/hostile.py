"""Hostile inputs: messages every consumer must refuse, and probably-invalid parameters.

``INPUTS`` names each input topic's subscribers and the JointState field a bad sample of it
carries (None: a JointTrajectory reference). A per-period topic's bad message is a sample
block (``topics.Topic.samples``) of one bad sample, or a block that is malformed as a whole.
"""
from __future__ import annotations

import math
import random

import numpy as np

from .config import BAD_AHEAD


def _bad_arrays(rng: random.Random) -> tuple[list, str]:
    kind = rng.choice(['nan', 'inf', 'short', 'long', 'empty', '-inf'])
    good = [rng.uniform(-1, 1) * 1e-6, rng.uniform(-1, 1) * 1e-6]
    if kind == 'nan':
        good[rng.randrange(2)] = math.nan
    elif kind in ('inf', '-inf'):
        good[rng.randrange(2)] = math.inf if kind == 'inf' else -math.inf
    elif kind == 'short':
        good = good[:1]
    elif kind == 'long':
        good = good + [0.0]
    else:
        good = []
    return good, kind


def bad_sample_block(rng: random.Random, field: str, k_now: int, periods,
                     ranged: bool = True) -> tuple[object, str]:
    """A sample block (JointTrajectory) that every consumer must refuse, and what is wrong
    with it: one bad sample (:func:`bad_joint_state`), or a block malformed as a whole (no
    points, accelerations carried, times out of order)."""
    from piezo_msgs_py.packing import joint_state, sample_block
    what = rng.choice(['sample'] * 6 + ['block'])
    if what == 'sample':
        sample, what = bad_joint_state(rng, field, k_now, periods, ranged)
        return sample_block([sample]), what
    good = [joint_state(periods.stamp(k_now + j), **{field: [1e-7, 1e-7]}) for j in (1, 2)]
    msg = sample_block(good)
    what = rng.choice(['block:empty', 'block:accelerations', 'block:times'])
    if what == 'block:empty':
        msg.points = []
    elif what == 'block:accelerations':
        msg.points[1].accelerations = [0.0, 0.0]
    else:
        msg.points[1].time_from_start = msg.points[0].time_from_start
    return msg, what


def bad_joint_state(rng: random.Random, field: str, k_now: int, periods,
                    ranged: bool = True) -> tuple[object, str]:
    """A JointState sample that every consumer must refuse, and what is wrong with it
    (``ranged``: the field has a range to violate; a command's voltage has none: the guard
    clips it)."""
    from builtin_interfaces.msg import Time

    from piezo_msgs_py.packing import joint_state
    msg = joint_state(periods.stamp(k_now + 1), **{field: [1e-7, 1e-7]})
    what = rng.choice(['values', 'names', 'future', 'past', 'other_field']
                      + (['range'] if ranged else []))
    if what == 'values':
        values, kind = _bad_arrays(rng)
        setattr(msg, field, values)
        what = f'values:{kind}'
    elif what == 'names':
        msg.name = rng.choice([['x'], ['y', 'x'], ['x', 'z'], [], ['x', 'y', 'z'], ['a', 'b']])
    elif what == 'future':
        msg.header.stamp = periods.stamp(k_now + rng.randint(10**5, 10**9))
    elif what == 'past':
        msg.header.stamp = (periods.stamp(max(0, k_now - rng.randint(10**5, 10**7)))
                            if k_now > 10**5 else Time(sec=0, nanosec=2 * 10**9))  # invalid
    elif what == 'other_field':
        other = 'velocity' if field != 'velocity' else 'effort'
        setattr(msg, other, [math.nan, 0.0])
    else:  # out of range: feedback voltage, dither amplitude, measured position
        setattr(msg, field, [1e6, -1e6] if field == 'effort' else [-1.0, 5.0])
    return msg, what


def bad_reference(rng: random.Random, k_now: int, periods) -> tuple[object, str]:
    """A reference every consumer must refuse."""
    from piezo_msgs_py.packing import trajectory_msg
    ts = periods.period
    r = np.full((3, 2), 1e-6)
    z = np.zeros((3, 2))
    what = rng.choice(['travel', 'nan', 'names', 'points', 'future', 'times'])
    if what == 'travel':
        r[rng.randrange(3), rng.randrange(2)] = rng.choice([1, -1]) * rng.uniform(151e-6, 1.0)
    msg = trajectory_msg(periods.stamp(k_now + BAD_AHEAD), (0.0, ts / 2, ts), r, z, z)
    if what == 'nan':
        msg.points[rng.randrange(3)].velocities = [math.nan, 0.0]
    elif what == 'names':
        msg.joint_names = rng.choice([['x'], ['y', 'x'], ['q', 'y']])
    elif what == 'points':
        msg.points = msg.points[:rng.randrange(3)]
    elif what == 'future':
        msg.header.stamp = periods.stamp(k_now + rng.randint(10**5, 10**9))
    elif what == 'times':
        msg.points[2].time_from_start = msg.points[0].time_from_start
    return msg, what


INPUTS = {  # topic -> (subscribers, how to build a bad message)
    'command': (('dahl_plant',), 'effort'),
    'state': (('trajectory_generator', 'adaptive_dither_pid'), 'position'),
    'reference': (('dahl_plant', 'adaptive_dither_pid', 'inverse_dahl_feedforward'), None),
    'dither_amplitude': (('inverse_dahl_feedforward',), 'position'),
}


def hostile_parameter(rng: random.Random, specs) -> tuple[str, object]:
    """A (name, value) that is probably invalid: wrong type, NaN, inf, huge, unknown name,
    read-only, out of range, contradictory."""
    spec = rng.choice(specs)
    kind = rng.choice(['nan', 'inf', 'huge', 'type', 'unknown', 'range', 'string', 'edge'])
    if kind == 'unknown':
        return rng.choice(['no_such', 'safety.u_mx', 'k_pp', 'x.Q']), 1.0
    if kind == 'nan':
        return spec.name, math.nan
    if kind == 'inf':
        return spec.name, rng.choice([math.inf, -math.inf])
    if kind == 'huge':
        return spec.name, rng.choice([1e300, -1e300, 2**62, -2**62])
    if kind == 'type':
        return spec.name, rng.choice([True, 'fast', 3, 2.5])
    if kind == 'string':
        return spec.name, rng.choice(['', 'sawtooth', 'ramp', 'hold', 'zigzag', 'lab'])
    if kind == 'range' and spec.high is not None:
        return spec.name, float(spec.high) * 2 + 1
    if spec.low is not None:
        return spec.name, float(spec.low) - 1.0
    return spec.name, -1.0
