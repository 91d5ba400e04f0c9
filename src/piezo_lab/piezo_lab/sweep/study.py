"""A whole sweep into a directory: the store, ``results.csv``, the figures, ``sweep.json``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outputs import write_json
from . import figures
from .pmap import PointMap
from .point import evaluate
from .progress import ProgressBar
from .runner import run_points, SweepResult
from .spec import SweepSpec
from .store import Store
from .table import write_csv


def run_study(spec: SweepSpec, out: Path, pmap: PointMap, bar: bool = True
              ) -> tuple[dict, SweepResult]:
    """Run every point of ``spec`` not yet in ``out``'s store on ``pmap``, then write the
    table and figures of all of them. Returns (summary, result)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = Store(out)
    progress: list[ProgressBar] = []

    def on_point(done: int, total: int, record) -> None:
        if not bar:
            return
        if not progress:
            progress.append(ProgressBar(total, done, spec.name))
        progress[0].update(done)

    result = run_points(list(spec.points), evaluate, pmap, store, on_point)
    write_csv(result.records, out / 'results.csv')
    ok = [r for r in result.records if r is not None]
    figs = []
    if ok:
        figs.append(figures.distribution(ok, out / 'distribution.png',
                                         title=f'{spec.name}: RMS tracking error'))
        figs.append(figures.against_inputs(ok, list(spec.swept), out / 'error_vs_inputs.png'))
    seconds = [r['seconds'] for r in ok]
    summary = dict(name=spec.name, points=len(spec.points), computed=result.computed,
                   reused=result.reused, failed=len(result.failures),
                   failures=[f'point {i}: {line}' for i, line in result.failures[:20]],
                   wall_time_s=result.seconds, where=pmap.describe(),
                   point_seconds_mean=float(np.mean(seconds)) if seconds else None,
                   swept=list(spec.swept), results='results.csv',
                   figures=[f.name for f in figs])
    write_json(out / 'sweep.json', summary)
    return summary, result


def metric_stats(records: list, metric: str = 'rms_error_nm', by: str = 'controller'
                 ) -> dict[str, dict]:
    """Per value of input ``by``: n, mean, min, 5th/50th/95th percentile, max of ``metric``."""
    groups: dict[str, list] = {}
    for r in records:
        if r is not None:
            groups.setdefault(str(r['inputs'].get(by)), []).append(r['metrics'][metric])
    out = {}
    for name, vals in groups.items():
        v = np.array(vals, dtype=float)
        p5, p50, p95 = np.percentile(v, [5, 50, 95])
        out[name] = dict(n=int(v.size), mean=float(v.mean()), min=float(v.min()),
                         p5=float(p5), median=float(p50), p95=float(p95), max=float(v.max()))
    return out
