"""``composed_graph``: several of the graph's nodes in one process, on one executor.

ROS 2's manual composition for rclpy: the same node classes as the separate executables
(``dahl_plant``, ``trajectory_generator``, ``adaptive_dither_pid``,
``inverse_dahl_feedforward``), built in one process and spun by one executor
(:func:`piezo_msgs_py.runner.run_nodes`). Names, topics, QoS, parameters and their
services are the same, so ``ros2 param set /adaptive_dither_pid ...``, remapping, the
recorder and every tool see the same graph; only the process boundary is gone. Messages
between the composed nodes stay in the process (Fast DDS's intra-process delivery: no shared
memory port, no wake-up of another process), which is what the 1 kHz loop needs on a small
machine: separate Python processes spend their CPU on DDS wake-ups and miss most deadlines
at 1 kHz on 2 cores, the composed graph keeps up (``piezo-lab bench``, README Performance).

Usage::

    composed_graph [--nodes dahl_plant,trajectory_generator,...] --ros-args --params-file F

``--nodes`` (default: all four) picks which nodes to compose, e.g. the three controllers next
to a hardware bridge or a separately run plant. The parameter file's sections are keyed by
node name, as for the separate executables. Ctrl-C or SIGTERM stops every node cleanly (exit
status 0); invalid parameters of any node: one line naming it, status 2.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

from . import NODES  # the nodes it can run, in build order (the plant first)


def node_factory(name: str) -> Callable[[], Any]:
    """The class (a callable building the node) of graph node ``name``."""
    if name == 'dahl_plant':
        from piezo_stage_sim.plant_node import DahlPlantNode
        return DahlPlantNode
    if name == 'trajectory_generator':
        from .trajectory_node import TrajectoryNode
        return TrajectoryNode
    if name == 'adaptive_dither_pid':
        from .adaptive_dither_node import AdaptiveDitherNode
        return AdaptiveDitherNode
    if name == 'inverse_dahl_feedforward':
        from .feedforward_node import FeedforwardNode
        return FeedforwardNode
    raise ValueError(f'unknown node {name!r} (one of {", ".join(NODES)})')


def parse_nodes(text: str) -> list[str]:
    """``--nodes`` value -> node names (comma separated, no repeats, each known)."""
    names = [n.strip() for n in text.split(',') if n.strip()]
    unknown = [n for n in names if n not in NODES]
    if unknown or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(
            f'{text!r}: give distinct names out of {", ".join(NODES)}')
    return [n for n in NODES if n in names]


def main(args: list[str] | None = None) -> int:
    """Run the chosen nodes in this process until Ctrl-C or SIGTERM (exit status 0)."""
    from rclpy.utilities import remove_ros_args

    from piezo_msgs_py.runner import run_nodes
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog='composed_graph', description='Run several piezo stage nodes in one process '
        '(one executor); ROS arguments after --ros-args apply to every node.')
    parser.add_argument('--nodes', type=parse_nodes, default=list(NODES),
                        help='comma-separated node names (default: all four)')
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    return run_nodes([(name, node_factory(name), None) for name in opts.nodes], argv)


if __name__ == '__main__':
    raise SystemExit(main())
