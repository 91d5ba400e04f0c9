"""``piezo-lab bench``: speed of the numerical core and of the node graph, against baselines
measured in the same run; :func:`run_bench` runs the sections, :func:`markdown` writes the
table (each section's rows come from its own module).

Sections, each in its module (its docstring lists its figures):

- ``batch`` (:mod:`piezo_lab.bench_batch`): the compiled plant against ``solve_ivp``, one 1 kHz
  period's cost, the sr-sweep's wall time.
- ``sweep`` (:mod:`piezo_lab.sweep.bench`): sweep points per second in this process against a
  2-worker local Dask cluster, same points, same run; the scheduling overhead per point.
- ``identification`` (:mod:`piezo_lab.bench_identification`): an excitation bag of ``lab``
  identified as ``piezo-lab identify`` does it: wall time, evaluations, the combinations'
  error against the true plant (issue 15's targets).
- ``platform``, ``graph`` and ``memory`` (:mod:`piezo_lab.bench_graph`, its runs by
  :mod:`piezo_lab.bench_realtime`): the machine's floors and the node graph in realtime at
  1 kHz, separate, with the live view and composed, judged against the floors.
- ``recorder`` (:mod:`piezo_lab.bench_recorder`): ``bag_recorder``'s throughput and the wall
  time of ``piezo-lab analyze``.
- ``gcs`` (:mod:`piezo_lab.bench_gcs`): the GCS link and the graph through ``gcs_bridge`` and
  ``gcs_emulator``.
"""
from __future__ import annotations

import os
import platform

import numpy as np

from .bench_batch import bench_batch
from .bench_batch import markdown_rows as batch_rows
from .bench_gcs import bench_gcs
from .bench_gcs import markdown as gcs_rows
from .bench_graph import bench_graph
from .bench_graph import markdown_rows as graph_rows
from .bench_identification import bench_identification
from .bench_identification import markdown_rows as identification_rows
from .bench_realtime import GRAPH_DOMAIN_ID
from .bench_recorder import analyze_time, bench_recorder
from .bench_recorder import markdown_rows as recorder_rows


def machine() -> dict:
    """The machine the figures were measured on."""
    return dict(cores=os.cpu_count(), python=platform.python_version(),
                numpy=np.__version__, platform=platform.platform())


def markdown(result: dict) -> str:
    """The benchmark's table."""
    m = result['machine']
    rows = [f'Machine: {m["cores"]} cores, Python {m["python"]}, numpy {m["numpy"]}'
            f'{" (quick run)" if result["quick"] else ""}.', '']
    rows += batch_rows(result['batch'])
    if 'sweep' in result:
        from .sweep.bench import markdown_rows
        rows += markdown_rows(result['sweep'])
    if 'identification' in result:
        rows += identification_rows(result['identification'])
    if result.get('graph'):
        rows += graph_rows(result['graph'], result['platform'], result['memory'])
    if result.get('gcs'):
        rows += gcs_rows(result['gcs'])
    if result.get('recorder'):
        rows += recorder_rows(result['recorder'])
    return '\n'.join(rows) + '\n'


def run_bench(quick: bool, graph: bool = True) -> dict:
    """All sections this build has (``graph=False``: the sections without the node graph:
    batch, sweep, identification and the recorder's ``analyze``)."""
    from .sweep.bench import bench_sweep
    out = dict(machine=machine(), quick=quick, batch=bench_batch(quick),
               sweep=bench_sweep(quick), identification=bench_identification(quick))
    if graph:
        out['platform'], out['graph'] = bench_graph(quick)
        out['memory'] = out['graph'].pop('memory')  # peak RSS of each node, realtime run
        out['recorder'] = bench_recorder(quick)
        out['recorder']['graph_full_rate_msgs_per_s'] = \
            out['graph']['realtime_separate'].get('bag_messages_per_s', float('nan'))
        base = int(os.environ.get('PIEZO_BENCH_DOMAIN_ID', GRAPH_DOMAIN_ID))
        out['gcs'] = bench_gcs(quick, base + 10, out['graph']['realtime_separate'])
    else:
        out['recorder'] = dict(analyze=analyze_time(10.0 if quick else 60.0))
    return out
