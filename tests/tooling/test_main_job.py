"""The main job (quick plan, batch engine) writes the report with Table II, figures and bags;
computing runs side by side does not change a number."""
import json

from piezo_lab.cli import main


def test_quick_main_job_writes_report_table_figures_and_bags(tmp_path):
    out = tmp_path / 'results'
    assert main(['main', '--engine', 'batch', '--quick', '--workers', '2', '--profiles',
                 'paper', '--out', str(out)]) == 0
    report = (out / 'report.md').read_text()
    assert 'Table II' in report and 'seed: RMS error' in report
    for fig in ('sr_curve', 'tracking_error', 'contour', 'dither_level', 'input_output',
                'hysteresis'):
        assert (out / 'paper' / f'{fig}.png').stat().st_size > 5000
        assert f'paper/{fig}.png' in report
    table = json.loads((out / 'paper' / 'table2.json').read_text())
    assert [r['controller'] for r in table['rows']] == ['pfc', 'dither', 'adaptive', 'feedback']
    assert len(table['sweep']['sweep']) == 5
    bags = sorted((out / 'bags' / 'paper').iterdir())
    assert len(bags) == 6 + 8 + 4 + 4 + 3  # sweep, table II, multi, hysteresis (+ baselines)
    serial = tmp_path / 'serial'
    assert main(['main', '--engine', 'batch', '--quick', '--workers', '1', '--profiles',
                 'paper', '--out', str(serial)]) == 0
    assert json.loads((serial / 'paper' / 'results.json').read_text()) == \
        json.loads((out / 'paper' / 'results.json').read_text())
