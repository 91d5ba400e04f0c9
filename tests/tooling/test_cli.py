"""Every piezo-lab command runs and writes what it promises (batch engine)."""
import csv
import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from piezo_lab.cli import main

BIN = Path(sys.executable).parent


def _metrics(out: Path) -> dict:
    return json.loads((out / 'metrics.json').read_text())


REQUIRED = ('experiment', 'profile', 'controller', 'engine', 'settling_s', 'rms_error_nm',
            'max_error_nm')


@pytest.mark.parametrize('experiment,controller,extra', [
    ('tracking', 'pfc', ()),
    ('contour', 'feedback', ('--profile', 'lab')),
    ('multi', 'adaptive', ()),
    ('hysteresis', 'dither', ('--cycles', '3', '--dither-amplitude', '1e-10')),
])
def test_experiment_writes_metrics_and_figures(tmp_path, experiment, controller, extra):
    assert main(['experiment', experiment, '--controller', controller, '--engine', 'batch',
                 '--out', str(tmp_path), *extra]) == 0
    m = _metrics(tmp_path)
    for key in REQUIRED:
        assert key in m
    assert m['experiment'] == experiment and m['controller'] == controller
    assert m['engine'] == 'batch' and m['settling_s'] == 0.5
    assert 0 < m['rms_error_nm'] <= m['max_error_nm']
    if experiment == 'contour':
        assert 0 < m['rms_contour_error_nm'] < 20
    if experiment == 'hysteresis':
        assert m['loop_area'] >= 0 and m['loop_area_u'] > 0
        assert 'loop_area_change_pct' in m
    if experiment == 'multi':
        assert [w['t_switch_s'] for w in m['switches']] == [4.0, 8.0]
    for fig in m['figures']:
        assert (tmp_path / fig).stat().st_size > 5000


def test_sr_sweep_reports_curve_and_best_amplitude(tmp_path):
    assert main(['experiment', 'sr-sweep', '--out', str(tmp_path)]) == 0
    m = _metrics(tmp_path)
    assert len(m['sweep']) == 20
    amps = [p['amplitude_m'] for p in m['sweep']]
    errs = [p['rms_error_nm'] for p in m['sweep']]
    assert m['best_amplitude_m'] == amps[int(np.argmin(errs))]
    # on the ideal plant a large dither passes straight into the stage
    assert errs[-1] > 10 * errs[0]
    assert (tmp_path / 'sr_curve.png').exists()


def test_table2_has_our_rows_beside_the_seeds(tmp_path):
    assert main(['table2', '--profile', 'paper', '--engine', 'batch', '--out',
                 str(tmp_path)]) == 0
    t = json.loads((tmp_path / 'table2.json').read_text())
    rows = {r['controller']: r for r in t['rows']}
    assert list(rows)[:3] == ['pfc', 'dither', 'adaptive']
    assert rows['pfc']['error_reduction_pct'] == 0.0
    assert rows['pfc']['seed']['rms_error_nm'] == 37.22
    assert rows['pfc']['rms_error_nm'] != 37.22  # ours, computed
    for r in t['rows']:
        assert r['rms_error_nm'] > 0 and r['rms_contour_error_nm'] > 0
    md = (tmp_path / 'table2.md').read_text()
    assert 'seed: RMS error' in md and '37.22' in md


def test_simulate_holds_each_voltage_until_the_next_time(tmp_path):
    src = tmp_path / 'in.csv'
    t = np.arange(0, 0.5, 1e-3)
    with open(src, 'w') as fh:
        fh.write('t,u_x,u_y\n')
        for tt in t:
            fh.write(f'{tt},{61.0 if tt >= 0.1 else 0.0},0\n')
    assert main(['simulate', '--profile', 'paper', '--voltage', str(src), '--out',
                 str(tmp_path / 'o')]) == 0
    with open(tmp_path / 'o' / 'response.csv') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(t)
    x = np.array([float(r['x']) for r in rows])
    assert np.all(x[t <= 0.1] == 0.0)  # nothing moves before the step is applied
    assert 80e-6 < x[-1] < 115e-6  # ~61 V * T/K, less the hysteresis force


def test_simulate_bad_csv_is_one_clear_error(tmp_path, capsys):
    src = tmp_path / 'bad.csv'
    src.write_text('t,u_x,u_y\n0,1,2\n0.001,nan,0\n')
    assert main(['simulate', '--voltage', str(src), '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'bad.csv:3' in err[0]
    src.write_text('time,a\n')
    assert main(['simulate', '--voltage', str(src), '--out', str(tmp_path)]) == 2


def test_bad_arguments_give_one_line_and_help_explains_units(tmp_path):
    env = dict(os.environ)
    bad = subprocess.run([str(BIN / 'piezo-lab'), 'experiment', 'tracking', '--profile',
                          'moon', '--out', str(tmp_path)], capture_output=True, text=True,
                         env=env, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.count('\n') == 1 and 'moon' in bad.stderr
    assert 'Traceback' not in bad.stderr
    ok = subprocess.run([str(BIN / 'piezo-lab'), 'experiment', '--help'], capture_output=True,
                        text=True, env=env, timeout=120)
    assert ok.returncode == 0
    assert '[m]' in ok.stdout and '[s]' in ok.stdout and 'default' in ok.stdout


def test_shm_clean_reports_its_counts(capsys):
    assert main(['shm-clean']) == 0
    out = capsys.readouterr().out
    assert out.startswith('shm-clean: ') and 'segments and' in out and 'in use (kept)' in out
