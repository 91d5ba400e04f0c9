"""Where the tooling's results go on disk: strict JSON files and one bag per run.

Shared by the ``piezo-lab`` commands (:mod:`piezo_lab.cli`) and the main job
(:mod:`piezo_lab.report`).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _clean(o):
    """Replace NaN by None so metrics.json is strict JSON."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def write_json(path: Path, data) -> None:
    """Write ``data`` as indented strict JSON."""
    path.write_text(json.dumps(_clean(data), indent=2, default=_json_default) + '\n')


def bag_recorder(bag_dir: Path):
    """An ``on_run`` callback writing each batch run as a bag under ``bag_dir``."""
    from .recording import adopt_graph_bag, write_run_bag
    bag_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def on_run(meta: dict, run) -> None:
        label = f'{len(written):03d}_{meta["experiment"]}_{meta["profile"]}_{meta["controller"]}'
        if meta.get('sweep_point', -1) >= 0:
            label += f'_{meta["sweep_point"]:02d}'
        if meta.get('baseline'):
            label += '_baseline'
        path = bag_dir / label
        if path.exists():
            raise CliError(f'bag {path} exists already; choose a new --out')
        if run.bag is not None and Path(run.bag).is_dir():  # the graph recorded it: keep that
            written.append(adopt_graph_bag(Path(run.bag), path, meta, run.counters))
        else:
            written.append(write_run_bag(run, path, meta))
    on_run.written = written
    return on_run
