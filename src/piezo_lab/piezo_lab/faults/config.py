"""How hard ``piezo-lab faults`` pushes (:class:`FaultConfig`) and the graph's lookahead."""
from __future__ import annotations

from dataclasses import dataclass

FAULT_DOMAIN = 151
"""ROS_DOMAIN_ID of the fault run (``--domain-id``)."""


def _lookahead() -> int:
    from piezo_controllers.parameters import TRAJECTORY_SPECS
    return next(s.default for s in TRAJECTORY_SPECS if s.name == 'lookahead')


LOOKAHEAD = _lookahead()
"""Periods the graph's inputs run ahead of the stage (the trajectory's ``lookahead``)."""
BAD_AHEAD = LOOKAHEAD + 60
"""Bad references are stamped this many periods after the plant's period now
(``Injector.k_live``, by the wall clock): later than any period a consumer has computed (the
reference is published ``lookahead`` periods, plus at most a burst, ahead of the plant), so
they are validated and refused; and inside every node's stamp window (the plant's is 1 s =
200 periods ahead at 200 Hz). Stamped after the newest state this process had taken, 60
periods of margin were not enough under load: it lagged the plant by up to 230."""


@dataclass
class FaultConfig:
    """How hard to push. The test uses fewer messages and a shorter settle."""

    rate_hz: float = 200.0
    bad_per_topic: int = 220
    param_calls: int = 60
    flood_factor: int = 20
    flood_s: float = 2.0
    stall_s: float = 0.5
    """How long the feedforward is stopped beyond the lookahead of commands the stage holds
    [s]."""
    settle_s: float = 3.0
    track_limit_m: float = 10e-6
    rss_limit_mb: float = 30.0
    restarts: tuple[str, ...] = ('trajectory_generator', 'adaptive_dither_pid',
                                 'inverse_dahl_feedforward', 'dahl_plant')
    domain_id: int = FAULT_DOMAIN
    seed: int = 5
    restart_after_s: float | None = None
    """Wall time between a SIGKILL and starting the process again [s]; None:
    ``ros_util.restart_delay()`` (the dead participant's lease + 0.5 s, as ``piezo-lab up
    --restart`` waits)."""
