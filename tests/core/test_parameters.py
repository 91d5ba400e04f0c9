"""Parameter specs, builders, the shipped YAML files and the ros2_ws colcon build."""
from pathlib import Path
import shutil
import subprocess
import sys

import pytest
import yaml

from piezo_controllers.closed_loop import ControllerConfig
from piezo_controllers.parameters import (
    ADAPTIVE_SPECS,
    build_adaptive_config,
    build_feedforward_config,
    build_trajectory_config,
    controller_values,
    FEEDFORWARD_SPECS,
    graph_values,
    profile_yaml,
    servo_values,
    TRAJECTORY_SPECS,
    trajectory_values,
)
from piezo_controllers.trajectories import circle, MultiSine, Sine
from piezo_msgs_py.params import defaults, ParamSpec, resolve
from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.parameters import (
    build_plant_config,
    plant_specs,
    plant_values,
    stage_params_from,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize('profile', ['paper', 'lab'])
def test_plant_values_round_trip_to_the_profile(profile):
    assert stage_params_from(plant_values(stage_profile(profile), profile)) == \
        stage_profile(profile)
    assert stage_params_from(defaults(plant_specs(profile))) == stage_profile(profile)


@pytest.mark.parametrize('profile', ['paper', 'lab'])
@pytest.mark.parametrize('package', ['piezo_stage_sim', 'piezo_controllers'])
def test_shipped_yaml_is_the_generated_one(profile, package):
    path = ROOT / 'src' / package / 'config' / f'{profile}.yaml'
    assert path.read_text() == profile_yaml(profile, package)
    doc = yaml.safe_load(path.read_text())
    assert all('ros__parameters' in v for v in doc.values())


def test_controller_values_rebuild_the_config():
    cfg = ControllerConfig(name='feedback', dither_amplitude=2e-10)
    adaptive, ff = controller_values(cfg)
    a = build_adaptive_config({**defaults(ADAPTIVE_SPECS), **adaptive})
    f = build_feedforward_config({**defaults(FEEDFORWARD_SPECS), **ff})
    plant = build_plant_config({**defaults(plant_specs('paper')), **servo_values(cfg)})
    assert a.controller.adaptive == cfg.adaptive
    assert plant.servo == cfg.pid and plant.servo_enabled  # the servo runs in the stage
    assert not build_plant_config({**defaults(plant_specs('paper')), **servo_values(
        ControllerConfig(name='pfc'))}).servo_enabled
    assert f.controller.dither == cfg.dither and f.controller.dither_amplitude == 2e-10
    assert (f.controller.model_x, f.controller.model_y) == (cfg.model_x, cfg.model_y)


@pytest.mark.parametrize('traj', [Sine(), circle(110e-6, 1.0), MultiSine()])
def test_experiment_trajectories_are_expressible(traj):
    assert trajectory_values(traj)


@pytest.mark.parametrize('value, ok', [
    (100, True), (1.5, True), (float('nan'), False), (True, False), (2e3, False),
    # strings that read as a finite number: `ros2 param set` sends 5e-05 as a STRING (YAML
    # needs a dot for a float)
    ('1', True), ('5e-05', True), ('-1.5E2', True), ('.5', True), (' 7e1 ', True),
    ('abc', False), ('1e999', False), ('nan', False), ('inf', False), ('1_0', False),
    ('0x10', False), ('', False), ('\u0661', False), ('2e3', False)])
def test_double_spec_check(value, ok):
    spec = ParamSpec('k', 1.0, 'gain [1]', -1e3, 1e3)
    assert (spec.check(value) is None) == ok
    if ok:
        assert spec.coerce(value) == float(value)


def test_unparsable_string_for_a_double_is_refused_saying_so():
    reason = ParamSpec('amplitude', 1e-4, 'peak [m]', -1e-3, 1e-3).check('5e-5m')
    assert 'not a number' in reason and '5e-05' in reason


def test_open_bound_is_refused_at_the_bound_and_the_descriptor_shows_the_largest_accepted():
    spec = ParamSpec('f', 100.0, 'frequency [Hz]', 1e-6, 500.0, high_open=True,
                     constraint='below half the command rate')
    assert spec.check(500.0) and 'half the command rate' in spec.check(500.0)
    low, high = spec.bounds()
    assert spec.check(high) is None and high < 500.0 and low == 1e-6
    assert spec.descriptor().floating_point_range[0].to_value == high
    assert 'half the command rate' in spec.descriptor().additional_constraints


@pytest.mark.parametrize('rate', [1.0, 3.0, 200.0, 1000.0, 1e5])
def test_rate_bounds_and_defaults_follow_the_command_rate(rate):
    """dither.frequency and the trajectory frequency: range below half the rate, default
    valid at every rate command_rate_hz allows (the builders accept the defaults)."""
    for specs, build, name in ((FEEDFORWARD_SPECS, build_feedforward_config, 'dither.frequency'),
                               (TRAJECTORY_SPECS, build_trajectory_config, 'frequency')):
        resolved = {s.name: s for s in resolve(specs, {'command_rate_hz': rate})}
        values = {**{n: s.default for n, s in resolved.items()}, 'command_rate_hz': rate}
        build(values)
        spec = resolved[name]
        low, high = spec.bounds()
        assert high < rate / 2 and spec.default <= rate / 4
        for value in (low, high, spec.default):
            assert spec.check(value) is None
            build({**values, name: value})
        assert spec.check(rate / 2) is not None
    assert resolve(FEEDFORWARD_SPECS) == FEEDFORWARD_SPECS  # as written: the 1 kHz case


def test_trajectory_peak_stays_within_the_travel():
    values = defaults(TRAJECTORY_SPECS)
    build_trajectory_config({**values, 'amplitude': 150e-6})
    build_trajectory_config({**values, 'shape': 'circle', 'amplitude': 150e-6, 'offset': 1e-4})
    with pytest.raises(ValueError, match='amplitude.*offset'):
        build_trajectory_config({**values, 'amplitude': 100e-6, 'offset': 60e-6})


def test_consistency_refusal_has_the_core_reason():
    with pytest.raises(ValueError, match='a_min'):
        build_adaptive_config({**defaults(ADAPTIVE_SPECS), 'a_min': 20.0})
    with pytest.raises(ValueError, match='waveform'):
        build_feedforward_config({**defaults(FEEDFORWARD_SPECS), 'dither.waveform': 'saw'})


def test_colcon_build_of_ros2_ws(tmp_path):
    """About 3 s: symlinked packages build; executables and ament index entries installed."""
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists() and shutil.which('colcon') is None:
        pytest.skip('colcon not installed')
    ws = ROOT / 'ros2_ws'
    for pkg in ('piezo_msgs_py', 'piezo_stage_sim', 'piezo_controllers', 'piezo_lab',
                'piezo_gcs'):
        link = ws / 'src' / pkg
        assert link.is_symlink() and not Path(link.readlink()).is_absolute()
        assert link.resolve() == (ROOT / 'src' / pkg).resolve()
    res = subprocess.run([str(colcon), '--log-base', str(tmp_path / 'log'), 'build',
                          '--symlink-install', '--base-paths', 'src',
                          '--build-base', str(tmp_path / 'build'),
                          '--install-base', str(tmp_path / 'install')],
                         cwd=ws, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    inst = tmp_path / 'install'
    for pkg, exe in [('piezo_stage_sim', 'dahl_plant'),
                     ('piezo_controllers', 'trajectory_generator'),
                     ('piezo_controllers', 'adaptive_dither_pid'),
                     ('piezo_controllers', 'inverse_dahl_feedforward'),
                     ('piezo_controllers', 'composed_graph'),
                     ('piezo_msgs_py', 'bag_recorder'),
                     ('piezo_gcs', 'gcs_bridge'), ('piezo_gcs', 'gcs_emulator')]:
        assert (inst / pkg / 'lib' / pkg / exe).exists(), exe
        assert (inst / pkg / 'share/ament_index/resource_index/packages' / pkg).exists()
    assert (inst / 'piezo_controllers/share/piezo_controllers/launch/lab.launch.py').exists()
    assert (inst / 'piezo_stage_sim/share/piezo_stage_sim/config/lab.yaml').exists()
    assert (inst / 'piezo_gcs/share/piezo_gcs/config/lab.yaml').exists()


@pytest.mark.parametrize('profile', ['paper', 'lab'])
def test_shipped_bridge_yaml_is_generated_and_has_the_graphs_stage_contract(profile):
    """gcs_bridge's config/<profile>.yaml is generated, its values pass the bridge's one
    builder, and its servo, guard and start values are those dahl_plant gets in the graph."""
    from piezo_gcs.parameters import bridge_specs, build_bridge_config
    from piezo_gcs.parameters import profile_yaml as bridge_yaml
    path = ROOT / 'src' / 'piezo_gcs' / 'config' / f'{profile}.yaml'
    assert path.read_text() == bridge_yaml(profile)
    doc = yaml.safe_load(path.read_text())['gcs_bridge']['ros__parameters']

    def flat(d, prefix=''):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f'{prefix}{k}.')
            else:
                yield f'{prefix}{k}', v
    values = dict(flat(doc))
    cfg = build_bridge_config({**{s.name: s.default for s in bridge_specs()}, **values})
    plant = graph_values(profile)['dahl_plant']
    assert cfg.servo_enabled == plant['servo.enabled']
    for key in ('servo.k_p', 'servo.k_i', 'servo.u_max', 'command_rate_hz'):
        assert values[key] == plant[key], key


def test_the_stage_block_is_10_ms_of_periods_unless_set():
    from piezo_stage_sim.parameters import block_periods, MAX_BLOCK_PERIODS
    assert [block_periods(0, ts) for ts in (1e-3, 5e-3, 1e-4, 0.5)] == [10, 2, 100, 1]
    assert block_periods(0, 1e-5) == MAX_BLOCK_PERIODS
    assert block_periods(7, 1e-3) == 7
    values = {s.name: s.default for s in plant_specs('lab')}
    assert build_plant_config({**values, 'command_rate_hz': 200.0}).rt_block == 2


def test_a_message_carries_20_ms_of_periods():
    from piezo_msgs_py.topics import burst_periods, MAX_SAMPLE_POINTS
    assert [burst_periods(ts) for ts in (1e-3, 5e-3, 1e-4, 0.5)] == [20, 4, 200, 1]
    assert burst_periods(1e-6) == MAX_SAMPLE_POINTS
    with pytest.raises(ValueError):
        burst_periods(0.0)


def test_lockstep_amplitudes_come_before_the_feedforward_waits_for_them():
    # with the adaptive law the feedforward computes period k once the amplitude of
    # k - amplitude_delay is in, and lockstep steps no period before its command: a burst
    # of amplitudes longer than the delay stalls the graph until the burst's flush timer
    from piezo_controllers.parameters import (
        ADAPTIVE_SPECS,
        build_adaptive_config,
        FEEDFORWARD_SPECS,
    )
    delay = defaults(FEEDFORWARD_SPECS)['amplitude_delay']
    for rate in (200.0, 1000.0, 10000.0):
        values = {**defaults(ADAPTIVE_SPECS), 'command_rate_hz': rate}
        lock = build_adaptive_config({**values, 'mode': 'lockstep'})
        assert lock.publish_burst < delay
        real = build_adaptive_config({**values, 'mode': 'realtime'})
        assert real.publish_burst == round(0.02 * rate)
        assert build_adaptive_config({**values, 'publish_burst': 3}).publish_burst == 3
