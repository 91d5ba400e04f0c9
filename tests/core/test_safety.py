"""The plant's always-on CommandGuard (piezo_stage_sim.safety): limits, slew, counters."""
import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from piezo_controllers.closed_loop import run_closed_loop
from piezo_lab.experiments import controller_config, experiment
from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.safety import CommandGuard, GuardLimits, hardware_limits, HARDWARE_MAX_SLEW
from piezo_stage_sim.stage import DahlStage


def test_voltage_and_slew_limits_are_counted():
    g = CommandGuard(GuardLimits(), GuardLimits(-50.0, 50.0, 1000.0))
    assert g.apply([10.0, -0.5], 1e-3).tolist() == [1.0, -0.5]   # slew: 1 V per ms
    assert g.counters.slew_clips == 1
    g.reset()
    g.set_limits(GuardLimits(-50.0, 50.0, 1e5))
    assert g.apply([80.0, -80.0], 1e-3).tolist() == [50.0, -50.0]
    assert g.counters.voltage_clips == 2
    assert g.apply([math.nan, 0.0], 1e-3).tolist() == [50.0, -50.0]  # refused: held
    assert g.counters.refused == 1


def test_limits_cannot_be_widened_past_the_hardware():
    g = CommandGuard(hardware_limits(stage_profile('lab')))
    with pytest.raises(ValueError, match='hardware'):
        g.set_limits(GuardLimits(-150.0, 100.0))
    with pytest.raises(ValueError, match='hardware'):
        g.set_limits(GuardLimits(max_slew=2 * HARDWARE_MAX_SLEW))
    with pytest.raises(ValueError):
        GuardLimits(10.0, -10.0)
    g.narrow_to(GuardLimits(-500.0, 20.0, 1e9))  # intersected, never wider
    assert (g.limits.u_min, g.limits.u_max, g.limits.max_slew) == (-100.0, 20.0, 1e5)


@settings(max_examples=300, deadline=None)
@given(us=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1,
                            max_size=3), min_size=1, max_size=40),
       lo=st.floats(-100, 0), width=st.floats(1e-3, 100), slew=st.floats(1e-3, 1e5))
def test_nothing_outside_the_limits_reaches_the_model(us, lo, width, slew):
    stage = DahlStage(stage_profile('paper'))
    stage.guard.set_limits(GuardLimits(lo, lo + width, slew))
    prev = np.zeros(2)
    for u in us:
        applied = stage.step(u)
        assert np.all(np.isfinite(applied))
        assert np.all(applied >= lo) and np.all(applied <= lo + width)
        # moved toward the range at most slew Ts, unless the range itself forced it
        inside = (prev >= lo) & (prev <= lo + width)
        assert np.all(np.abs(applied - prev)[inside] <= slew * 1e-3 * (1 + 1e-12) + 1e-12)
        prev = applied


@pytest.mark.parametrize('profile, controller, name', [
    ('lab', 'feedback', 'tracking'), ('paper', 'pfc', 'tracking'),
    ('lab', 'feedback', 'contour')])
def test_default_guard_never_clips_the_normal_experiments(profile, controller, name):
    exp = experiment(name)
    stage_params = stage_profile(profile)
    run = run_closed_loop(stage_params, exp.trajectory, controller_config(controller), 1.0)
    stage = DahlStage(stage_params)
    assert stage.guard.limits.max_slew == 1e5
    u = np.vstack([np.zeros((1, 2)), run.u])
    assert np.abs(np.diff(u, axis=0)).max() / stage_params.command_period < 0.5e5
    assert np.abs(run.u).max() < 100.0
