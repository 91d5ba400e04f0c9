"""The ROS-free core imports and runs a batch experiment with rclpy made unimportable.

A child Python gets a meta-path finder (through a ``sitecustomize`` on its path) that refuses
rclpy, every ``*_msgs`` / ``*_interfaces`` package, rosidl and launch; it imports the stage
model, safety guard, controllers, trajectories, metrics, the excitation and identification,
the control stack and batch engine and the topic contract, then runs 0.2 s of the ``paper``
profile and the identification's forward model on it."""
from pathlib import Path
import subprocess
import sys
import textwrap

BLOCKER = textwrap.dedent('''
    import sys

    def _blocked(name):
        top = name.split('.')[0]
        return (top in ('rclpy', 'rpyutils', 'launch', 'launch_ros', 'ament_index_python')
                or top.startswith('rosidl') or top.endswith(('_msgs', '_interfaces')))

    class _NoRos:
        def find_spec(self, name, path=None, target=None):
            if _blocked(name):
                raise ImportError(f'{name} is blocked: the core must not need ROS')
            return None

    sys.meta_path.insert(0, _NoRos())
    ''')

CORE = ('piezo_stage_sim.model', 'piezo_stage_sim.dahl', 'piezo_stage_sim.stage',
        'piezo_stage_sim.safety', 'piezo_stage_sim.servo', 'piezo_controllers.trajectories',
        'piezo_controllers.feedforward', 'piezo_controllers.dither',
        'piezo_controllers.adaptive_dither', 'piezo_controllers.closed_loop',
        'piezo_controllers.metrics', 'piezo_controllers.nodes', 'piezo_controllers.excitation',
        'piezo_stage_sim.identify', 'scipy.optimize', 'piezo_msgs_py.topics',
        'piezo_msgs_py.validation', 'piezo_msgs_py.periods', 'piezo_msgs_py.cdr',
        'piezo_lab.live_feed')

PROGRAM = textwrap.dedent(f'''
    import importlib
    import sys

    try:
        import rclpy  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit('rclpy is importable: the blocker is not active')
    for name in {CORE!r}:
        importlib.import_module(name)
    from piezo_controllers.closed_loop import ControllerConfig, run_closed_loop
    from piezo_controllers.trajectories import Sine
    from piezo_stage_sim.model import stage_profile
    run = run_closed_loop(stage_profile('paper'), Sine(), ControllerConfig(name='pfc'), 0.2)
    loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs'))
    assert not loaded, loaded
    assert run.y.shape == (200, 2) and run.counters['steps'] == 200, run.counters
    from piezo_stage_sim.identify import simulate_axis
    assert (simulate_axis(run.u[:, 0], stage_profile('paper').x, 1e-3) == run.x[:, 0]).all()
    print('core ok', float(abs(run.y - run.r).max()))
    ''')


def test_core_runs_a_batch_experiment_without_rclpy(tmp_path: Path):
    (tmp_path / 'sitecustomize.py').write_text(BLOCKER)
    env = {'PATH': '/usr/bin:/bin', 'PYTHONPATH': str(tmp_path), 'MPLBACKEND': 'Agg'}
    res = subprocess.run([sys.executable, '-c', PROGRAM], env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert 'core ok' in res.stdout
