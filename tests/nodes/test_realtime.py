"""The fast loop's clock (``piezo_msgs_py.realtime``): absolute deadlines, late and skipped
periods; and the setup a process may or may not be allowed."""
import gc
import os
import time

import pytest

from piezo_msgs_py.realtime import (
    DeadlineClock,
    executor_setup,
    freeze_startup,
    GcPauses,
    lateness_floor,
    realtime_setup,
    StealMeter,
)


def test_deadlines_are_absolute_a_late_period_does_not_shift_the_next():
    c = DeadlineClock(1e-3)
    c.start(100.0)
    assert c.due() == 100.0
    c.take(100.0004)  # on time (less than Ts/2 late)
    assert c.due() == pytest.approx(100.001)
    c.take(100.0019)  # 0.9 ms late: a late period
    assert c.due() == pytest.approx(100.002)  # still on the grid t0 + k Ts
    assert (c.counters.steps, c.counters.late, c.counters.skipped) == (2, 1, 0)
    assert c.counters.max_late_s == pytest.approx(0.0009)


def test_catching_up_after_a_short_stall_steps_every_period_counting_them_late():
    c = DeadlineClock(1e-3, max_lag=200)
    c.start(0.0)
    now = 0.050  # the process did not run for 50 ms: 50 periods are due
    while c.due() <= now:
        assert c.take(now) == 0
    assert c.counters.steps == 51 and c.counters.skipped == 0
    assert c.counters.late == 50  # period 50 itself is on time


def test_a_long_stall_skips_periods_counts_them_and_re_anchors():
    c = DeadlineClock(1e-3, max_lag=200)
    c.start(0.0)
    skipped = c.take(1.0)  # one second without running: 1000 periods behind
    assert skipped == 1000
    assert c.counters.skipped == 1000 and c.counters.steps == 1
    assert c.due() == pytest.approx(1.001)  # the grid goes on from now
    # wall periods since the start count the skipped ones: the stage ran slower than real time
    assert c.wall_periods(1.001) == pytest.approx(1001)


def test_a_block_is_due_at_its_last_period_and_judged_late_against_it():
    c = DeadlineClock(1e-3, max_lag=200)
    c.start(0.0)
    assert c.due(10) == pytest.approx(0.009)  # periods 0-9, stepped at period 9's deadline
    assert c.take(0.0094, 10) == 0  # 0.4 ms after it: on time
    assert (c.counters.steps, c.counters.late) == (10, 0)
    assert c.due() == pytest.approx(0.010) and c.due(10) == pytest.approx(0.019)
    c.take(0.0196, 10)  # 0.6 ms after the block's deadline: its ten periods are late
    assert (c.counters.steps, c.counters.late) == (20, 10)
    assert c.counters.max_late_s == pytest.approx(0.0006)
    # a long stall skips whole periods up to now; the block after them is on the grid
    assert c.take(1.0292, 10) == 1000
    assert (c.counters.steps, c.counters.late, c.counters.skipped) == (30, 10, 1000)
    assert c.due(10) == pytest.approx(1.039)


def test_wait_reaches_each_deadline_and_never_returns_early():
    c = DeadlineClock(2e-3)
    c.start(time.monotonic() + 2e-3)
    for _ in range(20):
        c.wait()
        assert time.monotonic() >= c.due()
        c.take()
    assert c.counters.steps == 20


def test_lateness_floor_reports_its_distribution():
    f = lateness_floor(1e-3, 0.2)
    assert f['samples'] == 200
    assert 0 <= f['lateness_p50_us'] <= f['lateness_p99_us'] <= f['lateness_p999_us']
    assert 0.0 <= f['late_half_period_fraction'] <= 1.0


def test_executor_setup_puts_the_thread_one_below_the_loop_and_never_raises():
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        assert executor_setup(0) == 'executor thread normal scheduling'
        assert os.sched_getscheduler(0) == before[0]
        line = executor_setup(10)
        assert line.startswith('executor thread SCHED_FIFO')
        if 'refused' not in line:  # a process that may: one below the loop's priority
            assert line == 'executor thread SCHED_FIFO priority 9'
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 9
            assert executor_setup(1) == 'executor thread SCHED_FIFO priority 1'
    finally:
        os.sched_setscheduler(0, before[0], before[1])


def test_realtime_setup_says_what_it_did_and_never_raises():
    before = os.sched_getscheduler(0), os.sched_getaffinity(0)
    try:
        line = realtime_setup(priority=0, cpu=-1)
        assert line == 'gc frozen' and gc.get_freeze_count() > 0
        line = realtime_setup(priority=5, cpu=10**6)  # no such CPU: said, not raised
        assert 'SCHED_FIFO' in line and 'affinity refused' in line
        line = realtime_setup(priority=0, cpu=-2)  # the last CPU the process may use
        assert f'pinned to CPU {max(before[1])}' in line
    finally:
        os.sched_setscheduler(0, before[0], os.sched_param(0))
        os.sched_setaffinity(0, before[1])
        gc.unfreeze()


def test_steal_is_the_cpu_lines_eighth_number_in_clock_ticks(tmp_path):
    stat = tmp_path / 'stat'
    stat.write_text('cpu  4506608 243209 635519 3815278 13860 0 24046 28750 0 0\n'
                    'cpu0 1 2 3 4 5 6 7 8 0 0\n')
    assert StealMeter.read(str(stat)) == pytest.approx(28750 / os.sysconf('SC_CLK_TCK'))
    assert StealMeter.read(str(tmp_path / 'absent')) is None
    stat.write_text('cpu 1 2\n')  # a kernel without the column
    assert StealMeter.read(str(stat)) is None


def test_steal_fraction_of_a_run_is_a_fraction_where_the_kernel_reports_it():
    meter = StealMeter()
    time.sleep(0.2)
    f = meter.fraction()
    if StealMeter.read() is None:
        assert f != f  # NaN: not reported (not Linux)
    else:
        assert 0.0 <= f <= 1.0


def test_steal_max_burst_is_the_largest_steal_between_two_samples():
    meter = StealMeter()
    readings = iter([10.0, 10.01, 10.07, 10.08, None, 10.09])
    meter.read = lambda: next(readings)  # /proc/stat's steal [s], one per call
    meter.start()  # 10.0
    assert meter.max_burst_s == 0.0
    for _ in range(5):
        meter.sample()
    # 10 ms, then one burst of 60 ms, 10 ms; a failed read changes nothing, 10 ms after it
    assert meter.max_burst_s == pytest.approx(0.06)


def test_gc_pauses_times_each_collection_by_generation():
    pauses = GcPauses()
    try:
        before = list(pauses.collections)
        junk = []
        for _ in range(1000):
            a: list = []
            a.append(a)  # a cycle: only the collector frees it
            junk.append(a)
        del junk, a
        gc.collect()
        assert pauses.collections[2] == before[2] + 1
        assert pauses.max_s > 0.0
        v = pauses.values()
        assert v['gc_collections'] == '/'.join(str(n) for n in pauses.collections)
        assert float(v['gc_pause_max_ms']) == pytest.approx(1e3 * pauses.max_s, abs=0.01)
        assert int(v['gc_frozen_objects']) == gc.get_freeze_count()
    finally:
        gc.callbacks.remove(pauses._on_gc)


def test_freeze_startup_leaves_the_objects_alive_out_of_every_collection():
    try:
        gc.unfreeze()
        alive = len(gc.get_objects())
        freeze_startup()
        # every object alive then is in the permanent generation, none left to traverse
        assert gc.get_freeze_count() >= 0.9 * alive
        assert len(gc.get_objects()) < 0.1 * alive
    finally:
        gc.unfreeze()
