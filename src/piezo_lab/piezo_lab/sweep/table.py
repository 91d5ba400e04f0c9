"""The results table: one CSV row per point, its inputs then every metric."""
from __future__ import annotations

import csv
import math
from pathlib import Path

from .spec import DEFAULTS, PARAMETERS


def columns(records: list) -> tuple[list[str], list[str]]:
    """Input columns (in PARAMETERS order) and metric columns (first appearance)."""
    inputs = {k for r in records if r for k in r['inputs']}
    metrics = {}
    for r in records:
        for k in (r['metrics'] if r else ()):
            metrics.setdefault(k, None)
    order = [*DEFAULTS, *PARAMETERS]
    return sorted(inputs, key=order.index), list(metrics)


def _cell(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ''
    return repr(v) if isinstance(v, float) else str(v)


def write_csv(records: list, path: Path) -> list[str]:
    """Write ``hash``, the inputs and the metrics of every record (None rows: failed points
    are left out); floats as their exact repr. Returns the header."""
    ins, mets = columns(records)
    header = ['hash', *ins, *mets]
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in records:
            if r is None:
                continue
            w.writerow([r['hash'], *(_cell(r['inputs'].get(k)) for k in ins),
                        *(_cell(r['metrics'].get(k)) for k in mets)])
    return header


def read_csv(path: Path) -> list[dict]:
    """Rows of a results table as dicts of strings."""
    with open(path, newline='') as fh:
        return list(csv.DictReader(fh))
