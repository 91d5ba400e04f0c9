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
    # the robustness study: 8 plants x (pfc, feedback), its distribution in the report
    assert 'Robustness: tracking on plants off Table I' in report
    assert (out / 'robustness' / 'distribution.png').stat().st_size > 5000
    robust = json.loads((out / 'summary.json').read_text())['robustness']
    assert robust['points'] == 16 and set(robust['stats']) == {'pfc', 'feedback'}
    assert robust['stats']['feedback']['median'] < robust['stats']['pfc']['median']
    serial = tmp_path / 'serial'
    assert main(['main', '--engine', 'batch', '--quick', '--workers', '1', '--profiles',
                 'paper', '--out', str(serial)]) == 0
    assert json.loads((serial / 'paper' / 'results.json').read_text()) == \
        json.loads((out / 'paper' / 'results.json').read_text())
    # (the study ran on a 2-worker local cluster, then in this process: the same numbers)
    assert (serial / 'robustness' / 'results.csv').read_text() == \
        (out / 'robustness' / 'results.csv').read_text()


def test_quick_main_job_identifies_lab_and_reports_both_models(tmp_path):
    """The lab section adds the excitation, the fit and pfc/feedback on the identified model."""
    out = tmp_path / 'results'
    assert main(['main', '--engine', 'batch', '--quick', '--profiles', 'lab',
                 '--out', str(out)]) == 0
    report = (out / 'report.md').read_text()
    assert '### Identification' in report and 'status ok' in report
    ident = json.loads((out / 'lab' / 'results.json').read_text())['identification']
    assert ident['fit']['status'] == 'ok'
    assert (out / 'lab' / 'identification' / 'identified.yaml').exists()
    rows = {(r['experiment'], r['controller'], r['model']): r for r in ident['rows']}
    assert len(rows) == 8
    assert rows[('tracking', 'pfc', 'identified')]['rms_error_before_disturbance_nm'] <= 20
    for exp in ('tracking', 'contour'):
        for key in ('rms_error_nm', 'rms_error_before_disturbance_nm'):
            assert rows[(exp, 'pfc', 'identified')][key] < rows[(exp, 'pfc', 'nominal')][key]
            assert (rows[(exp, 'feedback', 'identified')][key]
                    <= rows[(exp, 'feedback', 'nominal')][key])
    # paper's 25 bags, the excitation and the 4 identified-model runs
    assert len(list((out / 'bags' / 'lab').iterdir())) == 25 + 1 + 4
