"""The node graph in lockstep against the batch loop: tracks, reproducible, bit-exact.

``run_closed_loop_ros`` starts the four node processes (and bag_recorder when installed) on
an isolated domain and collects the run. The bound stated and checked: zero difference
(``numpy.array_equal``) in every series, r, r', y, velocity, F_h, u, A, A_eff, e_t, since every
float64 passes through the messages unchanged and the nodes call the core in the batch
loop's order.
"""
import numpy as np
import pytest
from ros_helpers import next_domain

from piezo_controllers.closed_loop import run_closed_loop
from piezo_lab.experiments import controller_config, experiment
from piezo_lab.ros_engine import run_closed_loop_ros
from piezo_stage_sim.model import stage_profile

pytestmark = pytest.mark.ros
DURATION = 0.3
FIELDS = ('r', 'rd', 'y', 'v', 'f_h', 'u', 'a', 'a_eff', 'e_t')


def _ros(profile, controller, name='tracking', record=None):
    exp = experiment(name)
    return run_closed_loop_ros(stage_profile(profile), exp.trajectory,
                               controller_config(controller), DURATION,
                               domain_id=next_domain(), record=record)


def _batch(profile, controller, name='tracking'):
    exp = experiment(name)
    return run_closed_loop(stage_profile(profile), exp.trajectory, controller_config(controller),
                           DURATION)


@pytest.fixture(scope='module')
def adaptive_runs():
    return _ros('paper', 'adaptive'), _ros('paper', 'adaptive', record=False)


def test_stage_tracks_end_to_end(adaptive_runs):
    run = adaptive_runs[0]
    assert run.counters['lockstep_faults'] == 0
    assert run.counters['periods_stepped'] == run.counters['steps']  # stops at max_steps
    e = (run.r - run.y)[100:, 0]
    assert np.sqrt(np.mean(e ** 2)) < 2e-8  # paper: model = plant; start-up transient
    assert np.ptp(run.y[:, 0]) > 100e-6     # it moved along the 110 um sine
    assert np.all((run.a[:, 0] >= 1.0) & (run.a[:, 0] <= 10.0))
    print(f'lockstep: {run.counters["steps_per_s"]:.0f} periods/s')


def test_two_runs_are_identical_bag_and_subscription(adaptive_runs):
    a, b = adaptive_runs
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_equal_to_batch_bit_for_bit_paper_adaptive(adaptive_runs):
    batch = _batch('paper', 'adaptive')
    for f in FIELDS:
        assert np.array_equal(getattr(adaptive_runs[0], f), getattr(batch, f)), f


def test_equal_to_batch_bit_for_bit_lab_feedback_contour():
    """Lab: mismatched plant, DAC, seeded sensor noise, coupling, position PID; a circle."""
    ros, batch = _ros('lab', 'feedback', 'contour'), _batch('lab', 'feedback', 'contour')
    for f in FIELDS:
        assert np.array_equal(getattr(ros, f), getattr(batch, f)), f
    assert ros.counters['periods_stepped'] == batch.counters['steps'] == 300
    assert ros.counters['dac_clips'] == batch.counters['dac_clips']
