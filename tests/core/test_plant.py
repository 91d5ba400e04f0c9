"""Spec facts and numerics of the plant (spec section 1)."""
import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.integrate import solve_ivp

from piezo_stage_sim.dahl import dahl_advance, hysteresis_force, rk4_stage, stage_rhs
from piezo_stage_sim.model import AxisParams, DacParams, stage_profile, StageParams
from piezo_stage_sim.stage import DahlStage, quantize


def test_table_one_poles_and_static_gain():
    p = AxisParams()
    assert_allclose(p.linear_poles(), [-1.42e4, -10.04], rtol=2e-3)
    assert_allclose(p.static_gain(), 1.796e-6, rtol=1e-3)
    assert 60.5 < 110e-6 / p.static_gain() < 61.5


def test_rk4_substep_above_stability_limit_is_refused():
    with pytest.raises(ValueError, match='RK4 stability'):
        StageParams(max_substep=2e-4)
    assert StageParams().substeps == 10


def _open_loop(params: StageParams, seconds=1.0):
    stage = DahlStage(params)
    n = int(round(seconds / params.command_period))
    t = np.arange(n) * params.command_period
    u = np.column_stack([61.0 * np.sin(2 * np.pi * t), 30.0 * np.cos(2 * np.pi * 3 * t)])
    x = np.zeros((n, 2))
    for k in range(n):
        x[k] = stage.position
        stage.step(u[k])
    return t, u, x


@pytest.mark.parametrize('form', ['path', 'literal'])
def test_halving_the_step_changes_a_1s_trajectory_by_less_than_1e3_of_amplitude(form):
    _, _, coarse = _open_loop(StageParams(dahl_form=form, max_substep=1e-4))
    _, _, fine = _open_loop(StageParams(dahl_form=form, max_substep=5e-5))
    amplitude = np.abs(fine).max()
    assert np.abs(coarse - fine).max() < 1e-3 * amplitude
    assert np.abs(coarse - fine).max() > 0.0  # the two runs really differ in step


def test_compiled_plant_matches_solve_ivp_on_the_same_equations():
    params = StageParams()
    t, u, x = _open_loop(params, 0.3)
    ts = params.command_period

    def u_of(tt):
        return u[min(int(tt / ts + 1e-9), len(u) - 1)]

    ref = np.zeros_like(x)
    y = np.zeros(8)
    for k in range(len(t) - 1):  # integrate period by period so the hold is exact
        sol = solve_ivp(stage_rhs, (t[k], t[k + 1]), y, method='LSODA', rtol=1e-10,
                        atol=1e-16, args=(lambda _t, k=k: u[k], lambda _t: np.zeros(2),
                                          params.axis_matrix(), False))
        y = sol.y[:, -1]
        ref[k + 1] = y.reshape(2, 4)[:, 0]
    assert np.abs(ref - x).max() < 1e-4 * np.abs(ref).max()
    del u_of


def _settled_loop_width(form: str, peak_to_peak=220e-6, cycles=60, n=400):
    p = AxisParams().as_array()
    literal = form == 'literal'
    q1 = q2 = 0.0
    up = np.linspace(0.0, peak_to_peak, n)
    for _ in range(cycles):
        f_up, f_down = [], []
        for branch, out, direction in ((up[1:], f_up, 1.0), (up[::-1][1:], f_down, -1.0)):
            last = branch[0] - direction * (up[1] - up[0])
            for xx in branch:
                q1, q2 = dahl_advance(q1, q2, xx - last, p, literal)
                last = xx
                out.append(hysteresis_force(q1, q2, direction, p))
    f_down = np.array(f_down)[::-1]
    f_up = np.array(f_up)
    width = np.abs(f_up[:-1] - f_down[1:]).max()
    return width / (AxisParams().K * peak_to_peak)


def test_path_form_opens_about_a_fifth_and_literal_form_is_nearly_reversible():
    path = _settled_loop_width('path')
    literal = _settled_loop_width('literal')
    # measured here: path ~0.09-0.12 of K*220um after 30-100 cycles (the path-domain
    # oscillator is lightly damped and still rings), literal ~0.2 %
    assert 0.05 < path < 0.35, path
    assert literal < 0.003, literal
    small = _settled_loop_width('path', peak_to_peak=22e-6)
    assert small * 22e-6 < 0.1 * path * 220e-6  # much less at small amplitude (absolute)


def test_path_form_is_rate_independent_and_literal_form_too():
    """Driving the Dahl state along the same x path at 1 Hz and 7 Hz gives the same F_h."""
    p = AxisParams().as_array()
    from piezo_stage_sim.dahl import axis_rhs

    def loop(freq, literal):
        def rhs(t, q):
            w = 2 * np.pi * freq
            v = 110e-6 * w * np.cos(w * t)
            _, _, d1, d2 = axis_rhs(0.0, v, q[0], q[1], 0.0, 0.0, p, literal)
            return [d1, d2]
        t_eval = np.linspace(0, 3 / freq, 601)
        sol = solve_ivp(rhs, (0, 3 / freq), [0.0, 0.0], t_eval=t_eval, rtol=1e-10,
                        atol=1e-18, max_step=0.002 / freq)
        return p[6] * sol.y[0]

    for literal in (False, True):
        slow, fast = loop(1.0, literal), loop(7.0, literal)
        assert np.abs(slow - fast).max() < 1e-5 * np.abs(slow).max()


def test_dac_clip_is_counted_and_limits_hold():
    stage = DahlStage(StageParams(dac=DacParams(bits=16, u_min=-100, u_max=100)))
    applied = stage.step([250.0, -20.0])
    assert applied[0] == 100.0
    assert stage.counters.dac_clips == 1
    assert abs(applied[1] + 20.0) < 200 / 2 ** 16


def test_non_finite_command_is_refused_and_last_command_held():
    stage = DahlStage(StageParams())
    stage.step([10.0, 0.0])
    applied = stage.step([np.nan, 0.0])
    assert_allclose(applied, [10.0, 0.0])
    assert stage.counters.refused_commands == 1
    assert np.all(np.isfinite(stage.state))


def test_lab_profile_is_spec_section_6():
    lab = stage_profile('lab')
    base = AxisParams()
    assert_allclose([lab.x.M / base.M, lab.x.D / base.D, lab.x.K / base.K, lab.x.T / base.T,
                     lab.x.b1 / base.b1, lab.x.a2 / base.a2], [1.05, 0.95, 1.08, 0.96, 1.1, 0.95])
    assert lab.e_xy == lab.e_yx == 0.01
    assert lab.disturbance.force == 0.02 and lab.disturbance.t_on == 2.0
    assert lab.sensor.noise_std == 0.5e-9 and lab.dac.bits == 16
    paper = stage_profile('paper')
    assert paper.dac is None and paper.sensor is None and paper.disturbance is None


def test_disturbance_starts_at_two_seconds():
    stage = DahlStage(stage_profile('lab'))
    assert stage.disturbance_force(1.999)[0] == 0.0
    assert stage.disturbance_force(2.0)[0] == 0.02


def test_sensor_noise_is_seeded():
    a = DahlStage(stage_profile('lab', seed=3))
    b = DahlStage(stage_profile('lab', seed=3))
    c = DahlStage(stage_profile('lab', seed=4))
    ya, yb, yc = ([s.measure() for _ in range(50)] for s in (a, b, c))
    assert_allclose(ya, yb, rtol=0, atol=0)
    assert not np.allclose(ya, yc, rtol=0, atol=1e-12)


def _array_measure(stage: DahlStage) -> np.ndarray:
    """The sensor sample as numpy arrays (what ``measure`` computed before it went through
    ``measure_xy``): coupling matrix, noise, ADC."""
    p = stage.params
    y = np.array([[1.0, p.e_xy], [p.e_yx, 1.0]]) @ stage.state[:, 0]
    if p.sensor is not None:
        if p.sensor.noise_std > 0.0:
            y = y + stage._rng.normal(0.0, p.sensor.noise_std, 2)
        y, n = quantize(y, -p.sensor.range_m, p.sensor.range_m, p.sensor.bits)
        stage.counters.adc_clips += n
    return y


def _array_step(stage: DahlStage, u: np.ndarray) -> np.ndarray:
    """One period as numpy arrays (what ``step`` computed before it went through
    ``step_xy``): refusal, guard, DAC (``_accept``, as ``advance`` still does), model."""
    applied = stage._accept(u, stage.params.command_period)
    rk4_stage(stage.state, applied, stage.disturbance_force(stage.time), stage._axis,
              stage._literal, stage._dt, stage._n)
    stage.k += 1
    stage.counters.steps += 1
    return applied


@pytest.mark.parametrize('profile', ['lab', 'paper'])
def test_the_float_path_equals_the_array_path_bit_for_bit(profile):
    """measure / step (through measure_xy / step_xy, on floats) compute what the array
    formulation does: the same samples, voltages, state and counters, through noise, DAC and
    guard clips, slew limits, refused commands and the step disturbance."""
    params = stage_profile(profile, command_period=2e-4, seed=3)
    a, b = DahlStage(params), DahlStage(params)
    rng = np.random.default_rng(0)
    for k in range(12000):   # 2.4 s: past the lab profile's disturbance at 2 s
        assert np.array_equal(_array_measure(a), b.measure())
        u = rng.normal(0.0, 60.0, 2)
        if k % 997 == 0:
            u[k % 2] = np.nan
        assert np.array_equal(_array_step(a, u), b.step(u))
    assert np.array_equal(a.state, b.state)
    assert a.counters == b.counters and vars(a.guard.counters) == vars(b.guard.counters)
    assert a.counters.refused_commands > 0 and a.guard.counters.slew_clips > 0
    if profile == 'lab':
        assert a.counters.dac_clips > 0


def test_a_wrongly_shaped_command_is_refused_and_the_last_held():
    stage = DahlStage(StageParams())
    stage.step([10.0, 0.0])
    assert_allclose(stage.step([1.0, 2.0, 3.0]), [10.0, 0.0])
    assert stage.counters.refused_commands == 1

