"""The ``--workers`` / ``--scheduler`` options of the commands that spread points over Dask
(``experiment`` sr-sweep, ``sweep``, ``identify``): added in one place, checked in one place,
turned into the sweeps' point map (:func:`piezo_lab.sweep.point_map`)."""
from __future__ import annotations

import argparse

from .outputs import CliError


def add_cluster_arguments(parser: argparse.ArgumentParser, workers_help: str,
                          scheduler_help: str) -> None:
    """``--workers N`` (default None: the command's own default) and ``--scheduler
    ADDRESS``, with each command's own help text."""
    parser.add_argument('--workers', type=int, default=None, help=workers_help)
    parser.add_argument('--scheduler', default=None, help=scheduler_help)


def point_map_of(args: argparse.Namespace):
    """The point map of ``args.workers`` / ``args.scheduler``; a bad pair is a CliError."""
    from .sweep import point_map
    if args.workers is not None and args.workers < 1:
        raise CliError(f'--workers must be >= 1, got {args.workers}')
    if args.scheduler and args.workers is not None:
        raise CliError('--workers sizes a local cluster; with --scheduler the cluster is '
                       'the one at that address')
    return point_map(workers=args.workers, scheduler=args.scheduler)
