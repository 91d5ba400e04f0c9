"""Metrics on hand-computed cases (spec section 7)."""
import numpy as np
from numpy.testing import assert_allclose
import pytest

from piezo_controllers import metrics as mt
from piezo_controllers.trajectories import circle, MultiSine, SmoothStep, Triangle


def test_circle_offset_by_known_radius_error():
    th = np.linspace(0, 2 * np.pi, 1000, endpoint=False)
    r_true = 110e-6 + 20e-9
    pts = np.column_stack([r_true * np.cos(th), r_true * np.sin(th)])
    assert_allclose(mt.rms(mt.contour_error_circle(pts, 110e-6)), 20e-9, rtol=1e-6)
    path = np.column_stack([110e-6 * np.cos(th), 110e-6 * np.sin(th)])
    path = np.vstack([path, path[:1]])
    assert_allclose(mt.contour_error_path(pts, path), 20e-9, rtol=1e-3)


def test_contour_error_ignores_motion_along_the_path():
    th = np.linspace(0, 2 * np.pi, 500)
    lagging = np.column_stack([np.cos(th - 0.1), np.sin(th - 0.1)]) * 110e-6
    assert mt.rms(mt.contour_error_circle(lagging, 110e-6)) < 1e-15


def test_shoelace_areas():
    assert_allclose(mt.loop_area([0, 1, 1, 0], [0, 0, 1, 1]), 1.0)
    th = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    assert_allclose(mt.loop_area(2 * np.cos(th), 3 * np.sin(th)), 6 * np.pi, rtol=1e-5)


def test_rms_max_reduction_and_settling():
    e = np.array([3.0, -4.0])
    assert_allclose(mt.rms(e), np.sqrt(12.5))
    assert mt.max_abs(e) == 4.0
    assert_allclose(mt.rms(np.array([[3.0, 4.0]])), 5.0)  # vector norm of both axes
    assert mt.percent_reduction(37.22, 29.546) == pytest.approx(20.618, abs=1e-3)
    assert list(mt.settled(np.array([0.0, 0.4, 0.5, 0.6]))) == [False, False, True, True]
    with pytest.raises(ValueError):
        mt.rms(np.array([]))


def test_multi_schedule_is_continuous_at_each_switch():
    tr = MultiSine()
    for ts in tr.switch_times()[1:]:
        r, _, _ = tr.evaluate(np.array([ts - 1e-9, ts + 1e-9]))
        assert abs(r[0, 0] - r[1, 0]) < 1e-11  # slope * 2 ns; a jump would be um
    assert tr.duration == 12.0


@pytest.mark.parametrize('traj', [circle(), Triangle(), SmoothStep(), MultiSine()])
def test_trajectory_derivatives_are_consistent(traj):
    t = np.linspace(0.01, 2.9, 200001)
    r, rd, rdd = traj.evaluate(t)
    scale = np.abs(rd).max()
    assert np.abs(np.gradient(r[:, 0], t) - rd[:, 0])[1:-1].max() < 2e-3 * scale
