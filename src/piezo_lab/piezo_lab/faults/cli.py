"""``piezo-lab faults``: the subcommand's parser and entry point."""
from __future__ import annotations

from pathlib import Path
import sys

from .config import FAULT_DOMAIN, FaultConfig
from .runner import run_faults, summary_line


def cmd_faults(args) -> int:
    """``piezo-lab faults --out DIR``."""
    cfg = FaultConfig(rate_hz=args.rate_hz, domain_id=args.domain_id)
    if args.quick:
        cfg.bad_per_topic, cfg.param_calls, cfg.settle_s = 60, 20, 1.5
    try:
        s = run_faults(Path(args.out), cfg)
    except FileExistsError as exc:
        print(f'piezo-lab faults: error: {exc}', file=sys.stderr)
        return 2
    print(summary_line(s), flush=True)
    return 0 if s['survived'] == s['injected'] and s['invalid_accepted'] == 0 else 1


def add_faults_parser(sub) -> None:
    """Add ``faults`` to ``piezo-lab``'s subparsers."""
    import argparse
    f = sub.add_parser('faults', help='inject every fault into the real node graph',
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description='Run the realtime lab graph and inject bad messages on '
                                   'every input topic, hostile parameters, a flood, a command '
                                   'stall (watchdog) and a SIGKILL + restart of each node; '
                                   'write DIR/faults.json and print a one-line summary.')
    f.add_argument('--out', required=True, help='output directory')
    f.add_argument('--rate-hz', type=float, default=200.0, help='command rate of the graph')
    f.add_argument('--domain-id', type=int, default=FAULT_DOMAIN, help='ROS_DOMAIN_ID')
    f.add_argument('--quick', action='store_true', help='fewer messages (about 1 minute)')
    f.set_defaults(func=cmd_faults)
