"""Sweeps on Dask (``piezo-lab sweep``, :mod:`piezo_lab.sweep`), with real worker processes:
a local cluster gives the serial numbers point for point, a killed worker loses no point, a
killed driver's sweep resumes computing only what is missing, a bad spec is one error line."""
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from piezo_lab.cli import main
from piezo_lab.experiments import sweep
from piezo_lab.sweep import parse_spec, point_map, run_points, SpecError, Store
from piezo_lab.sweep.point import point_hash

BIN = Path(sys.executable).parent


def small_spec(samples: int = 3, duration: float = 1.0, **extra) -> dict:
    """pfc and feedback on ``samples`` plants off Table I, lab profile with per-point noise."""
    return dict(name='small', fixed=dict(experiment='tracking', profile='lab',
                                         duration=duration, noise_seed='point', **extra),
                grid=dict(controller=['pfc', 'feedback']),
                monte_carlo=dict(samples=samples, seed=3, parameters={
                    'plant_factor.K': {'uniform': [0.9, 1.1]},
                    'plant_factor.T': {'normal': [1.0, 0.03]}}))


def metrics_by_hash(result) -> dict:
    return {r['hash']: r['metrics'] for r in result.records}


@pytest.fixture(scope='module')
def cluster():
    """A local Dask cluster of 2 worker processes (one thread each), shared by the tests."""
    with point_map(workers=2) as pmap:
        assert len(pmap.worker_pids()) == 2
        yield pmap


def test_local_cluster_equals_serial_point_for_point(cluster):
    points = list(parse_spec(small_spec()).points)
    serial = run_points(points)
    parallel = run_points(points, pmap=cluster)
    assert not serial.failures and not parallel.failures
    assert serial.computed == parallel.computed == len(points) == 6
    assert metrics_by_hash(parallel) == metrics_by_hash(serial)  # bit for bit
    # the points really ran in the two workers, not here
    pids = {r['pid'] for r in parallel.records}
    assert os.getpid() not in pids and pids <= set(cluster.worker_pids().values())
    # per-point noise seeds: the same plant with another seed gives another error
    assert len({r['metrics']['rms_error_nm'] for r in serial.records}) == 6


def test_sr_sweep_runs_its_points_on_the_cluster(cluster):
    amps = np.logspace(-12, -8, 3)
    assert sweep('paper', amplitudes=amps, pmap=cluster) == sweep('paper', amplitudes=amps)


def test_point_map_serves_scipy_differential_evolution(cluster):
    from scipy.optimize import differential_evolution, rosen
    kw = dict(bounds=[(-2, 2)] * 2, maxiter=3, popsize=5, seed=4, polish=False,
              updating='deferred')
    ours = differential_evolution(rosen, workers=cluster, **kw)
    ref = differential_evolution(rosen, workers=1, **kw)
    assert ours.x.tolist() == ref.x.tolist() and ours.nfev == ref.nfev


def test_a_killed_worker_loses_no_point(cluster):
    points = list(parse_spec(small_spec(samples=6, duration=2.0)).points)
    before = cluster.worker_pids()
    address, victim = sorted(before.items())[0]
    killed, in_flight = [], []

    def on_point(done, total, record):
        if record is not None and not killed:  # one point in: both workers are busy
            in_flight.extend(cluster.client.processing()[address])
            os.kill(victim, signal.SIGKILL)
            killed.append(done)

    result = run_points(points, pmap=cluster, on_point=on_point)
    assert killed and killed[0] < len(points) - 2, 'the kill came too late to matter'
    assert not result.failures and result.computed == len(points)
    assert all(r is not None for r in result.records)
    # the point the killed worker was running was run again by another process
    assert in_flight, 'the killed worker was idle'
    rerun = [r for r in result.records if f'point-{r["hash"]}' in in_flight]
    assert rerun and all(r['pid'] != victim for r in rerun)
    # the nanny brought up a new worker process in place of the killed one
    deadline = time.monotonic() + 30
    while len(cluster.worker_pids()) < 2 and time.monotonic() < deadline:
        time.sleep(0.5)
    after = set(cluster.worker_pids().values())
    assert victim not in after and len(after) == 2
    # and the numbers are the serial ones (every point, retried or not)
    assert metrics_by_hash(result) == metrics_by_hash(run_points(points))


def test_more_samples_compute_only_the_new_points(tmp_path):
    store = Store(tmp_path)
    first = run_points(list(parse_spec(small_spec(samples=2)).points), store=store)
    more = run_points(list(parse_spec(small_spec(samples=3)).points), store=store)
    assert (first.computed, more.computed, more.reused) == (4, 2, 4)
    assert len(store) == 6
    assert metrics_by_hash(more) == {**metrics_by_hash(first), **metrics_by_hash(more)}


def test_resume_after_the_driver_is_killed(tmp_path):
    spec = tmp_path / 'spec.yaml'
    spec.write_text(json.dumps(small_spec(samples=8, duration=2.0)))  # JSON is YAML
    out = tmp_path / 'out'
    proc = subprocess.Popen([str(BIN / 'piezo-lab'), 'sweep', str(spec), '--out', str(out),
                             '--workers', '2'], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list((out / 'points').glob('*.json'))) >= 3:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)  # the driver (scheduler and client) dies
        proc.wait(timeout=30)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # its orphaned worker processes
        except ProcessLookupError:
            pass
    stored = {p.stem: p.stat().st_mtime_ns for p in (out / 'points').glob('*.json')}
    assert 3 <= len(stored) < 16
    assert main(['sweep', str(spec), '--out', str(out), '--workers', '1']) == 0
    summary = json.loads((out / 'sweep.json').read_text())
    assert (summary['computed'], summary['reused']) == (16 - len(stored), len(stored))
    for key, mtime in stored.items():  # what was stored was kept, not computed again
        assert (out / 'points' / f'{key}.json').stat().st_mtime_ns == mtime
    rows = (out / 'results.csv').read_text().splitlines()
    assert len(rows) == 17 and rows[0].startswith('hash,experiment,profile,controller')
    points = parse_spec(small_spec(samples=8, duration=2.0)).points
    assert [r.split(',')[0] for r in rows[1:]] == [point_hash(p) for p in points]
    for fig in ('distribution.png', 'error_vs_inputs.png'):
        assert (out / fig).stat().st_size > 5000


BAD = [
    ('fixed: {experiment: tracking, plant_factor.Q: 1.0}', 'fixed.plant_factor.Q: unknown'),
    ('grid: {controller: []}', 'grid.controller: empty grid'),
    ('grid: {duration: {linspace: [1.0, 2.0, 0]}}', 'grid.duration.linspace: empty range'),
    ('grid: {pid.k_p: [1.0e7, fast]}', 'grid.pid.k_p[1]: expected a number'),
    ('fixed: {controller: pid}', 'fixed.controller: \'pid\' is not one of'),
    ('monte_carlo: {samples: 4, parameters: {plant_factor.K: {gauss: [1, 0.1]}}}',
     'monte_carlo.parameters.plant_factor.K: a distribution is one of'),
    ('monte_carlo: {samples: 4, parameters: {plant_factor.K: {uniform: [1.1, 0.9]}}}',
     'monte_carlo.parameters.plant_factor.K.uniform: empty range'),
    ('monte_carlo: {samples: two, parameters: {plant_factor.K: {uniform: [0.9, 1.1]}}}',
     'monte_carlo.samples: expected an integer'),
    ('fixed: {controller: dither}', 'point 0: controller dither needs dither.amplitude'),
    ('fixed: {duration: 0.2}', 'point 0: duration (0.2 s) must be longer than settling'),
    ('grids: {controller: [pfc]}', 'grids: unknown key'),
    ('grid: {controller: [pfc}', 'not valid YAML'),
]


@pytest.mark.parametrize('text,expected', BAD)
def test_a_bad_spec_is_one_error_line_naming_the_field(tmp_path, capsys, text, expected):
    spec = tmp_path / 'bad.yaml'
    spec.write_text(text + '\n')
    assert main(['sweep', str(spec), '--out', str(tmp_path / 'out'), '--workers', '1']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('piezo-lab: error: '), err
    assert expected in err and str(spec) in err, err
    assert not (tmp_path / 'out' / 'points').exists()  # nothing ran


def test_spec_expansion_is_canonical():
    a = parse_spec(dict(fixed={'duration': 1, 'dither.amplitude': '1e-10'},
                        grid={'controller': ['feedback']}))
    b = parse_spec(dict(fixed={'dither.amplitude': 1.0e-10, 'duration': 1.0,
                               'controller': 'feedback'}))
    assert [point_hash(p) for p in a.points] == [point_hash(p) for p in b.points]
    with pytest.raises(SpecError, match='set in more than one'):
        parse_spec(dict(fixed={'controller': 'pfc'}, grid={'controller': ['feedback']}))


def test_sweep_on_a_running_cluster_given_its_address(tmp_path):
    """``--scheduler``: a `dask scheduler` and a `dask worker` started as processes of their
    own, as on a lab cluster; the sweep's numbers are the serial ones."""
    sched_file = tmp_path / 'scheduler.json'
    procs = [subprocess.Popen([str(BIN / 'dask'), 'scheduler', '--port', '0',
                               '--no-dashboard', '--scheduler-file', str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)  # written whole
        address = json.loads(sched_file.read_text())['address']
        procs.append(subprocess.Popen(
            [str(BIN / 'dask'), 'worker', address, '--nworkers', '1', '--nthreads', '1',
             '--no-dashboard'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        spec = tmp_path / 'spec.yaml'
        spec.write_text(json.dumps(small_spec(samples=2)))
        out = tmp_path / 'out'
        assert main(['sweep', str(spec), '--out', str(out), '--scheduler', address]) == 0
        summary = json.loads((out / 'sweep.json').read_text())
        assert summary['computed'] == 4 and address in summary['where']
        stored = [json.loads(p.read_text()) for p in (out / 'points').glob('*.json')]
        assert all(r['pid'] != os.getpid() for r in stored)  # run by the worker
        serial = run_points(list(parse_spec(small_spec(samples=2)).points))
        assert {r['hash']: r['metrics'] for r in stored} == metrics_by_hash(serial)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
