"""What every fault kind works on: the run's configuration, injector, graph and tallies."""
from __future__ import annotations

from dataclasses import dataclass
import random
from typing import TYPE_CHECKING

from .config import FaultConfig

if TYPE_CHECKING:
    from ..graph import Graph
    from .injector import Injector


@dataclass
class FaultContext:
    """One fault-injection run in progress, made once the graph runs.

    ``bad_inputs`` and ``invalid_accepted`` add up over the fault kinds (faults.json's
    ``bad_inputs_tried`` and ``invalid_accepted``); ``rng`` draws every hostile input, in
    the order the kinds run (seeded by ``FaultConfig.seed``).
    """

    cfg: FaultConfig
    inj: Injector
    graph: Graph
    rng: random.Random
    bad_inputs: int = 0
    invalid_accepted: int = 0
