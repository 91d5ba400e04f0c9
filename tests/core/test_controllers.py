"""Feedforward, dither, adaptive law and position PID (spec sections 2-5)."""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from piezo_controllers import metrics as mt
from piezo_controllers.adaptive_dither import AdaptiveDither, AdaptiveDitherParams, SlidingRms
from piezo_controllers.closed_loop import ControllerConfig, ControlStack, run_closed_loop
from piezo_controllers.dither import DitherGenerator, DitherParams, WAVEFORMS
from piezo_controllers.trajectories import Sine
from piezo_lab.experiments import run_experiment
from piezo_stage_sim.model import stage_profile
from piezo_stage_sim.servo import PidGains, PositionPid


def _tracking_rms_nm(profile, config, duration=3.0):
    run = run_closed_loop(stage_profile(profile), Sine(), config, duration)
    m = mt.settled(run.t)
    return mt.nm(mt.rms((run.r - run.y)[m, 0])), run


def test_pure_feedforward_tracks_under_5nm_on_paper_at_1khz():
    rms_nm, _ = _tracking_rms_nm('paper', ControllerConfig('pfc'))
    assert rms_nm < 5.0


def test_sampling_at_period_start_costs_the_half_period_hold_delay():
    mean_nm, _ = _tracking_rms_nm('paper', ControllerConfig('pfc'))
    start_nm, _ = _tracking_rms_nm('paper', ControllerConfig('pfc', evaluation='start'))
    assert 150 < start_nm < 400  # spec: about 245 nm
    assert start_nm > 50 * mean_nm


def test_feedforward_with_literal_form_inverts_literal_plant():
    cfg = ControllerConfig('pfc', dahl_form='literal')
    run = run_closed_loop(stage_profile('paper', dahl_form='literal'), Sine(), cfg, 2.0)
    assert mt.nm(mt.rms((run.r - run.y)[run.t > 0.5, 0])) < 5.0


def test_feedforward_with_wrong_model_does_not_track():
    rms_nm, _ = _tracking_rms_nm('lab', ControllerConfig('pfc'), 2.5)
    assert rms_nm > 1000.0  # 8 % stiffness error: micrometres, which feedback must fix


def test_feedback_meets_lab_targets_with_disturbance():
    tr, _ = run_experiment('tracking', 'lab', 'feedback')
    co, _ = run_experiment('contour', 'lab', 'feedback')
    assert tr['rms_error_nm'] <= 10.0
    assert co['rms_contour_error_nm'] <= 20.0


@pytest.mark.parametrize('waveform', WAVEFORMS)
def test_dither_waveforms_are_unit_amplitude_and_reproducible(waveform):
    t = np.arange(0, 1, 1e-4)
    g1 = DitherGenerator(DitherParams(waveform, 100.0, seed=3))
    g2 = DitherGenerator(DitherParams(waveform, 100.0, seed=3))
    w1, _, _ = g1.evaluate(t)
    w2, _, _ = g2.evaluate(t)
    assert_allclose(w1, w2, rtol=0, atol=0)
    if waveform == 'gaussian':
        assert 0.8 < np.std(w1) < 1.2
    else:
        assert np.abs(w1).max() <= 1.0 + 1e-12
        assert np.abs(w1).max() > 0.9


def test_sine_dither_derivatives_are_exact():
    g = DitherGenerator(DitherParams('sine', 50.0))
    t = np.linspace(0, 0.1, 100001)
    w, wd, wdd = g.evaluate(t)
    assert_allclose(np.gradient(w, t)[1:-1], wd[1:-1], atol=1e-3 * np.abs(wd).max())
    assert_allclose(np.gradient(wd, t)[1:-1], wdd[1:-1], atol=1e-3 * np.abs(wdd).max())


def test_dither_frequency_must_stay_below_half_the_command_rate():
    with pytest.raises(ValueError, match='below half'):
        DitherParams('sine', 500.0).validate(1000.0)
    with pytest.raises(ValueError, match='unknown dither waveform'):
        DitherParams('saw', 10.0).validate(1000.0)


def test_sliding_rms_matches_direct_computation():
    rng = np.random.default_rng(0)
    e = rng.normal(size=2500)
    s = SlidingRms(100)
    got = [s.push(v) for v in e]
    assert_allclose(got[-1], np.sqrt(np.mean(e[-100:] ** 2)), rtol=1e-12)
    assert_allclose(got[49], np.sqrt(np.mean(e[:50] ** 2)), rtol=1e-12)


def test_adaptive_level_moves_inside_its_range_on_tracking():
    _, run = _tracking_rms_nm('paper', ControllerConfig('adaptive'), 4.0)
    a = run.a[run.t > 1.5, 0]
    assert a.min() > 1.0 and a.max() < 10.0  # inside, not pinned
    assert a.max() - a.min() > 0.05  # and it moves


def test_adaptive_law_clips_and_integrator_holds_while_clipped():
    p = AdaptiveDitherParams(window=0.01)
    law = AdaptiveDither(p, 1e-3)
    for _ in range(50):
        a = law.step(1e-6)  # error far above c: A_d large, A clipped at A_min
    assert a == p.a_min and law.clipped
    assert law.integral == 0.0  # never integrated while clipped
    law2 = AdaptiveDither(AdaptiveDitherParams(window=0.01, k_s=1e9), 1e-3)
    for _ in range(50):
        a = law2.step(0.0)  # error below c with a big scale: clipped at A_max
    assert a == 10.0 and law2.integral == 0.0
    law3 = AdaptiveDither(AdaptiveDitherParams(window=0.01, k_s=1e6), 1e-3)
    for _ in range(50):
        law3.step(3e-9)  # inside the range: integrator runs
    assert not law3.clipped and law3.integral != 0.0
    assert math.isfinite(law3.integral)


def test_adaptive_law_follows_equations_8_to_10():
    p = AdaptiveDitherParams(window=0.002, k_s=1e6, k_d=0.5)
    law = AdaptiveDither(p, 1e-3)
    law.step(2e-9)
    a = law.step(4e-9)
    e_t = math.sqrt((2e-9 ** 2 + 4e-9 ** 2) / 2)
    d1, d2 = 2e-9 - p.c, e_t - p.c
    integral = (d1 + d2) * 1e-3
    expected = p.a1 - p.k_s * (p.k_p * d2 + p.k_i * integral + p.k_d * (d2 - d1) / 1e-3)
    assert_allclose(a, np.clip(expected, 1, 10), rtol=1e-12)


def test_adaptive_step_guards_its_inputs():
    law = AdaptiveDither(AdaptiveDitherParams(), 1e-3)
    a0 = law.step(1e-9)
    assert law.step(5e-9, dt=0.0) == a0
    with pytest.raises(ValueError):
        law.step(1e-9, dt=-1e-3)
    state = (law.integral, law.e_t, law.a)
    with pytest.raises(ValueError, match='finite'):
        law.step(float('nan'))
    assert (law.integral, law.e_t, law.a) == state
    with pytest.raises(ValueError, match='a_min'):
        AdaptiveDitherParams(a_min=5, a_max=2)


@pytest.mark.parametrize('name', ['adaptive', 'feedback'])
def test_a_block_of_dither_amplitudes_equals_them_period_by_period(name):
    """The adaptive node's one call per block of periods gives, bit for bit, the numbers
    of the batch loop's one call per period: through window refreshes, clipping and
    blocks of every size."""
    rng = np.random.default_rng(3)
    errors = rng.normal(0.0, 4e-9, (2600, 2))
    errors[700:760] = 1e-6  # A clipped at a_min
    errors[1500:2600] = 0.0  # e_t falls below c: A rises above a1
    config = ControllerConfig(name=name, dither_amplitude=2e-9)
    one, block = ControlStack(config, 1e-3), ControlStack(config, 1e-3)
    want = []
    for e in errors:
        a, a_eff = one.dither_amplitude(e)
        want.append(np.concatenate([a, a_eff, [law.e_t for law in one.adaptive]]))
    got, i = [], 0
    while i < len(errors):
        n = int(rng.integers(1, 14))
        got.append(np.hstack(block.dither_amplitudes(errors[i:i + n])))
        i += n
    want, got = np.array(want), np.vstack(got)
    assert np.array_equal(got, want)
    if name == 'adaptive':  # the law really moved: clipped, then above its a1 of 6
        assert got[:, 0].min() == 1.0 and got[:, 0].max() > 7.0


def test_pid_output_limits_and_anti_windup():
    pid = PositionPid(PidGains(k_p=1e6, k_i=1e9, u_min=-5, u_max=5))
    for _ in range(200):
        out = pid.step([1e-6, -1e-6], [0.0, 0.0], 1e-3)
    assert_allclose(out, [5.0, -5.0])
    # the integrator did not wind up: one step of opposite error leaves saturation at once
    out = pid.step([-1e-6, 1e-6], [0.0, 0.0], 1e-3)
    assert out[0] < 5.0 and out[1] > -5.0


def test_pid_matches_pi_law_inside_limits_and_filters_derivative():
    g = PidGains(k_p=2.0, k_i=3.0, k_d=0.0, u_min=-1e9, u_max=1e9)
    pid = PositionPid(g, n_axes=1)
    e = [1.0, 0.5, -0.25]
    outs = [pid.step([v], [0.0], 0.1)[0] for v in e]
    integ = np.cumsum(np.array(e) * 3.0 * 0.1)
    assert_allclose(outs, 2.0 * np.array(e) + integ)
    pd = PositionPid(PidGains(k_p=0, k_i=0, k_d=1.0, tau_d=0.01, u_min=-1e9, u_max=1e9), 1)
    pd.step([0.0], [0.0], 1e-3)
    first = pd.step([0.0], [1e-3], 1e-3)[0]  # measurement steps by 1 mm
    assert -1.0 < first < 0.0  # filtered: far less than the raw -k_d dy/dt = -1
    later = [pd.step([0.0], [1e-3], 1e-3)[0] for _ in range(100)]
    assert abs(later[-1]) < 1e-3 * abs(first)  # decays with tau_d


def test_pid_step_xy_is_step_on_floats_bit_for_bit():
    """The stage's period step runs ``step_xy``; the batch loop and the bridge ``step``."""
    g = PidGains(k_p=3e7, k_i=8e9, k_d=2e2, tau_d=1e-4, u_min=-2.0, u_max=3.0)
    a, b = PositionPid(g), PositionPid(g)
    rng = np.random.default_rng(4)
    outs = []
    for r, y in zip(rng.normal(0, 1e-7, (300, 2)), rng.normal(0, 1e-7, (300, 2))):
        want = a.step(r, y, 1e-3)
        got = b.step_xy(float(r[0]), float(r[1]), float(y[0]), float(y[1]), 1e-3)
        assert want.tolist() == list(got)
        outs.extend(got)
    assert np.array_equal(a.integral, b.integral) and np.array_equal(a.d_term, b.d_term)
    at_limit = sum(v in (-2.0, 3.0) for v in outs)
    assert 0 < at_limit < len(outs)  # both the saturated and the linear paths ran


def test_pid_step_guards_its_inputs():
    pid = PositionPid()
    out = pid.step([1e-9, 0], [0, 0], 1e-3)
    assert_allclose(pid.step([5e-9, 0], [0, 0], 0.0), out)
    with pytest.raises(ValueError):
        pid.step([0, 0], [0, 0], -1.0)
    integ = pid.integral.copy()
    with pytest.raises(ValueError):
        pid.step([np.inf, 0], [0, 0], 1e-3)
    assert_allclose(pid.integral, integ)
    with pytest.raises(ValueError, match='u_min'):
        PidGains(u_min=3, u_max=1)


def test_same_seed_same_numbers():
    a, _ = run_experiment('tracking', 'lab', 'adaptive')
    b, _ = run_experiment('tracking', 'lab', 'adaptive')
    assert a['rms_error_nm'] == b['rms_error_nm']
    assert a['max_error_nm'] == b['max_error_nm']


def test_period_sample_times_share_period_ends_exactly():
    from piezo_controllers.trajectories import period_sample_times
    ts = 1e-3
    t = period_sample_times(7, 3, ts)
    assert t.shape == (7,)
    # starts (and ends) are float64(k) * Ts exactly; middles t_k + Ts/2
    assert [t[2 * m] for m in range(4)] == [float(np.float64(k) * ts) for k in range(7, 11)]
    assert [t[2 * m + 1] for m in range(3)] == [float(np.float64(k) * ts) + ts / 2
                                                for k in range(7, 10)]


def test_lab_pid_gains_follow_a_slower_command_rate():
    from dataclasses import replace

    from piezo_controllers.parameters import profile_controller
    from piezo_stage_sim.servo import gains_for_rate
    assert gains_for_rate(1000.0) == PidGains() and gains_for_rate(5000.0) == PidGains()
    g = gains_for_rate(200.0)
    assert math.isclose(g.k_p, PidGains().k_p / 5) and math.isclose(g.k_i, PidGains().k_i / 25)
    with pytest.raises(ValueError):
        gains_for_rate(0.0)
    # the lab stage at 200 Hz: with the 1 kHz gains the PID chatters between its limits;
    # with the rate's gains it stays inside them and tracks far better
    stage = stage_profile('lab', command_period=5e-3)
    base = profile_controller('lab', 5e-3)
    assert base.pid == g
    worst, at_limit = {}, {}
    for name, gains in (('1 kHz gains', PidGains()), ('200 Hz gains', g)):
        ctrl = replace(base, pid=gains, dither=replace(base.dither, frequency=50.0))
        res = run_closed_loop(stage, Sine(), ctrl, 3.0)
        e = np.abs(res.r - res.y)[200:, 0]  # after the first second
        worst[name] = e.max()
        fb = res.u[200:, 0] - run_closed_loop(stage, Sine(), replace(ctrl, name='pfc'),
                                              3.0).u[200:, 0]
        at_limit[name] = float(np.mean(np.abs(fb) >= 30.0 - 1e-9))
    assert worst['200 Hz gains'] < 0.5e-6 < 2e-6 < worst['1 kHz gains'], worst
    assert at_limit['200 Hz gains'] == 0.0 < 0.1 < at_limit['1 kHz gains'], at_limit
