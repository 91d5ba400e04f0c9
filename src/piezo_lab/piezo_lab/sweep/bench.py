"""The ``sweep`` section of ``piezo-lab bench``: points per second in this process against a
2-worker local Dask cluster in the same run, and what the scheduler costs per point.

The points are ``tracking`` runs (paper profile, pfc and feedback) on Monte Carlo plants; the
same points run serially and on the cluster (after a warm-up of other points that starts the
workers and loads the compiled plant), and their records are compared. The scheduling
overhead is the time per no-op task through the same submit/as_completed path, against the
mean cost of one point. The machine's own ceiling is measured too: the same points on a plain
``ProcessPoolExecutor`` of as many processes, no Dask (two vCPUs of a virtual machine need
not give twice the speed of one).
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
import multiprocessing
import time

from .pmap import point_map
from .point import evaluate
from .runner import run_points
from .spec import parse_spec


def noop(x):
    """A task that does nothing (the scheduling overhead's probe)."""
    return x


def same_metrics(a: list, b: list) -> bool:
    """Whether two lists of records have the same metrics, point for point."""
    return [r['metrics'] for r in a] == [r['metrics'] for r in b]


def bench_points(samples: int, duration: float, seed: int) -> list[dict]:
    """``2 * samples`` tracking points (pfc, feedback) on plants within +-10 % of Table I."""
    return list(parse_spec(dict(
        fixed=dict(experiment='tracking', profile='paper', duration=duration),
        grid=dict(controller=['pfc', 'feedback']),
        monte_carlo=dict(samples=samples, seed=seed, parameters={
            f'plant_factor.{k}': {'uniform': [0.9, 1.1]} for k in ('K', 'T', 'b1')})),
        'bench').points)


def bench_sweep(quick: bool, workers: int = 2) -> dict:
    """The section's figures (see the module docstring)."""
    samples, duration, n_noop = (6, 1.0, 100) if quick else (30, 2.0, 500)
    points = bench_points(samples, duration, seed=1)
    warm = bench_points(2, duration, seed=2)
    run_points(warm)  # this process: compiled plant and both controllers loaded
    t0 = time.perf_counter()
    serial = run_points(points)
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    with point_map(workers=workers) as pmap:
        pmap.worker_pids()
        t_start = time.perf_counter() - t0
        run_points(warm, pmap=pmap)
        t0 = time.perf_counter()
        cluster = run_points(points, pmap=pmap)
        t_cluster = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in pmap.completed(noop, list(range(n_noop))):
            pass
        t_noop = time.perf_counter() - t0
    ctx = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        list(pool.map(evaluate, warm))
        t0 = time.perf_counter()
        plain = list(pool.map(evaluate, points))
        t_pool = time.perf_counter() - t0
    same = same_metrics(serial.records, plain)
    point_s = sum(r['seconds'] for r in serial.records) / len(points)
    worker_s = sum(r['seconds'] for r in cluster.records) / len(points)
    same = same and same_metrics(serial.records, cluster.records)
    return dict(points=len(points), point_duration_s=duration, workers=workers,
                serial_points_per_s=len(points) / t_serial,
                cluster_points_per_s=len(points) / t_cluster,
                speedup=t_serial / t_cluster, pool_points_per_s=len(points) / t_pool,
                pool_speedup=t_serial / t_pool, cluster_start_s=t_start,
                point_cost_ms=1e3 * point_s, worker_point_cost_ms=1e3 * worker_s,
                overhead_per_point_ms=1e3 * t_noop / n_noop,
                overhead_fraction=(t_noop / n_noop) / point_s,
                cluster_equals_serial=same)


def markdown_rows(s: dict) -> list[str]:
    """The section's lines in the bench table."""
    return ['', f'Sweeps ({s["points"]} tracking points of {s["point_duration_s"]:g} s, '
            'the same points in this process and on a local Dask cluster, same run):', '',
            '| figure | value | target |', '|---|---|---|',
            f'| points per second, serial | {s["serial_points_per_s"]:.2f} | |',
            f'| points per second, {s["workers"]}-worker local cluster (started) | '
            f'{s["cluster_points_per_s"]:.2f} | |',
            f'| speed-up | {s["speedup"]:.2f}x | >= 1.7x on 2 cores |',
            f'| the machine\'s ceiling: {s["workers"]} plain processes (no Dask), speed-up | '
            f'{s["pool_speedup"]:.2f}x | |',
            f'| cluster start | {s["cluster_start_s"]:.1f} s | |',
            f'| one point\'s run: serial / in a worker | {s["point_cost_ms"]:.0f} ms / '
            f'{s["worker_point_cost_ms"]:.0f} ms | |',
            f'| scheduling overhead per point / cost of one point | '
            f'{s["overhead_per_point_ms"]:.1f} ms / {s["point_cost_ms"]:.0f} ms '
            f'({100 * s["overhead_fraction"]:.1f} %) | |',
            f'| cluster (and plain processes) equal serial | {s["cluster_equals_serial"]} | '
            'True |']
