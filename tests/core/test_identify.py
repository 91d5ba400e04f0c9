"""Identification (piezo_stage_sim.identify) against plants whose parameters the test knows.

The records come from the batch engine playing the excitation (piezo_controllers.excitation)
on a plant perturbed known amounts from Table I, with the lab's DAC, sensor noise and a sensor
cross-coupling; the fit must recover the identifiable combinations, report the overall scale
as fixed, and refuse bad records with one clear reason."""
from dataclasses import replace
import pickle

import numpy as np
import pytest

from piezo_controllers.closed_loop import open_loop_controller, run_closed_loop
from piezo_controllers.excitation import Excitation
from piezo_stage_sim.identify import (
    axis_cost,
    axis_from_combos,
    check_record,
    COMBOS,
    combos,
    fit_summary,
    IdentificationError,
    identify,
    Record,
    simulate_axis,
)
from piezo_stage_sim.model import AxisParams, DacParams, SensorParams, StageParams
from piezo_stage_sim.stage import DahlStage

TRUE_X = AxisParams().scaled(M=0.9, D=1.1, K=0.93, T=1.05, b1=0.85, a1=1.2, a2=1.1)
TRUE_Y = AxisParams().scaled(M=1.08, D=0.96, K=1.06, T=0.97, b1=1.12, a2=0.92)
PLANT = StageParams(x=TRUE_X, y=TRUE_Y, e_xy=0.02, e_yx=-0.01, dac=DacParams(),
                    sensor=SensorParams(seed=3))


@pytest.fixture(scope='module')
def excitation_run():
    exc = Excitation(frequency=2.0 / 6.0)  # 6 s: 3 s per axis
    return run_closed_loop(PLANT, exc, open_loop_controller(), exc.duration)


@pytest.fixture(scope='module')
def fit(excitation_run):
    run = excitation_run
    return identify([Record(run.u, run.y, PLANT.command_period, 'excitation')], maxiter=10)


def test_forward_model_is_the_stage_simulation(excitation_run):
    run = excitation_run
    for i, p in enumerate((TRUE_X, TRUE_Y)):
        np.testing.assert_array_equal(simulate_axis(run.u[:, i], p, 1e-3), run.x[:, i])


def test_excitation_stays_within_the_limits_and_moves_both_axes(excitation_run):
    run = excitation_run
    assert run.counters['dac_clips'] == 0 and run.counters['refused_commands'] == 0
    assert 70 < np.abs(run.u).max() <= 75.01
    half = len(run.t) // 2
    assert np.ptp(run.y[:half, 0]) > 100e-6 and np.ptp(run.y[half:, 1]) > 100e-6
    # the other axis rests at 0 V (the DAC's nearest code, 1.5 mV: 0 V is not one)
    assert np.abs(run.u[:half, 1]).max() < 2e-3 and np.abs(run.u[half:, 0]).max() < 2e-3


def test_identifiable_combinations_are_recovered(fit):
    assert fit.status == 'ok', fit.problems
    for name, true in (('x', TRUE_X), ('y', TRUE_Y)):
        got = np.array([fit.combos[name][c] for c in COMBOS])
        # the sub-percent limits are ours: the issue asks for 2 %
        rel = np.abs(got / combos(true) - 1)
        assert np.all(rel < [0.02, 1e-3, 1e-3, 2e-3, 0.01, 2e-3]), (name, rel)
        sigma = np.array([fit.sigma[name][c] for c in COMBOS])
        assert np.all(sigma > 0) and np.all(np.abs(got - combos(true)) < 10 * sigma + 1e-9 * got)
    assert fit.coupling['e_xy'] == pytest.approx(0.02, abs=1e-4)
    assert fit.coupling['e_yx'] == pytest.approx(-0.01, abs=1e-4)
    # the residual is the sensor's 0.5 nm noise (and the DAC's rounding), nothing more
    for name in 'xy':
        assert 0.4e-9 < fit.residual_rms[name] < 0.7e-9


def test_the_scale_is_reported_fixed_not_identified(fit):
    s = fit_summary(fit, {'x': TRUE_X, 'y': TRUE_Y})
    assert s['fixed'] == {'T': AxisParams().T, 'u_p': AxisParams().u_p, 'b0': 0.0}
    assert 'no measurement' in s['fixed_why']
    assert s['identifiable'] == list(COMBOS)
    assert all(abs(s['axes']['x'][c]['error_pct']) < 2 for c in COMBOS)
    # T is Table I's, not the true 1.05 x: only the combinations match
    assert s['axes']['x']['parameters']['T'] == AxisParams().T != TRUE_X.T
    assert set(s['evaluations']) >= {'de_x', 'de_y', 'least_squares'}


def test_combinations_round_trip_and_keep_the_feedforward_invariant():
    p = axis_from_combos(combos(TRUE_X))
    np.testing.assert_allclose(combos(p), combos(TRUE_X), rtol=1e-14)
    assert p.T == AxisParams().T and p.u_p == AxisParams().u_p


def test_global_search_takes_a_map_like_workers(excitation_run):
    calls = []

    def counting_map(func, iterable):
        items = list(iterable)
        calls.append(len(items))
        return map(func, items)

    run = excitation_run
    rec = Record(run.u, run.y, 1e-3)
    # the evaluation function and its arguments pickle (for process or Dask maps)
    pickle.loads(pickle.dumps((axis_cost, rec.u, rec.y)))
    fit = identify([rec], maxiter=1, popsize=4, workers=counting_map)
    assert calls and all(n > 1 for n in calls)
    assert fit.evaluations['de_x'] >= sum(calls) // 2


def _bad(u=None, y=None, n=3000):
    rng = np.random.default_rng(0)
    uu = np.column_stack([np.sin(np.arange(n) / 100), np.cos(np.arange(n) / 100)]) * 50
    yy = uu * 1.6e-6 + rng.normal(0, 1e-9, (n, 2))
    return Record(uu if u is None else u(uu), yy if y is None else y(yy), 1e-3, 'bad')


@pytest.mark.parametrize('record,why', [
    (_bad(n=500), 'too short'),
    (_bad(y=lambda y: np.where(np.arange(len(y))[:, None] == 7, np.nan, y)), 'non-finite'),
    (_bad(u=lambda u: np.clip(u * 3, -100, 100)), 'saturated: voltage'),
    (_bad(y=lambda y: np.clip(y * 2, -150e-6, 150e-6)), 'saturated: sensor'),
    (_bad(u=lambda u: u * [1, 0], y=lambda y: y * [1, 0]), 'axis y is not excited'),
])
def test_a_bad_record_is_one_clear_error(record, why):
    with pytest.raises(IdentificationError, match=why):
        check_record(record)
    with pytest.raises(IdentificationError, match=why):
        identify([record])


def test_a_record_that_cannot_separate_the_parameters_is_ill_conditioned():
    # a slow, small sine: its hysteresis loop is too thin to tell a1 and a2 apart
    plant = replace(PLANT, e_xy=0.0, e_yx=0.0)
    stage = DahlStage(plant)
    t = np.arange(3000) * 1e-3
    u = np.column_stack([2.0 * np.sin(2 * np.pi * 0.3 * t)] * 2)
    y = np.empty_like(u)
    for k in range(len(t)):
        y[k] = stage.measure()
        stage.step(u[k])
    fit = identify([Record(u, y, 1e-3)], maxiter=3, popsize=5)
    assert fit.status == 'ill-conditioned', fit.problems
    assert any(p.startswith('x.a2: relative uncertainty') for p in fit.problems)
