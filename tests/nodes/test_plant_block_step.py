"""The realtime stage's block step (``realtime.block_periods``): one wake, at the deadline of
the block's last period, steps every period of the block; a period's input counts only if it
arrived before that period's own deadline, as if each period had been stepped at its own.

The plant runs in this process at 20 Hz (50 ms periods, long against this machine's
scheduling noise; every input is taken less than the 0.5 s after which a realtime node drops
it as a backlog); the test calls its fast loop's ``due`` and ``step`` as ``runner.spin``
does, and publishes the commands over DDS as a feedforward would.
"""
import time

import pytest
from ros_helpers import next_domain, wait_for

from piezo_msgs_py import topics as tp
from piezo_msgs_py.packing import sample_block_bytes
from piezo_msgs_py.periods import Periods
from piezo_msgs_py.ros_util import use_graph_profile

pytestmark = pytest.mark.ros
RATE = 20.0
BLOCK = 8


def _plant_values() -> dict:
    return {'command_rate_hz': RATE, 'realtime.block_periods': BLOCK, 'max_steps': BLOCK,
            'start_subscribers': 0, 'start.reference': 0, 'start.dither_amplitude': 0,
            'start.reference_publishers': 0, 'start.command': 1, 'start_delay': 0.0,
            'start_lead': 0.0, 'realtime.priority': 0}


def test_a_wake_steps_its_block_and_a_command_after_its_deadline_is_a_miss():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from piezo_stage_sim.plant_node import DahlPlantNode
    use_graph_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=next_domain(),
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        plant = DahlPlantNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in _plant_values().items()])
        driver = rclpy.create_node('feedforward_stand_in', context=ctx)
        pub = driver.create_publisher(tp.message_type(tp.COMMAND), tp.COMMAND.name,
                                      tp.qos_profile(tp.COMMAND))
        applied = []
        driver.create_subscription(tp.message_type(tp.APPLIED_COMMAND),
                                   tp.APPLIED_COMMAND.name, applied.append,
                                   tp.qos_profile(tp.APPLIED_COMMAND))
        exe = SingleThreadedExecutor(context=ctx)
        exe.add_node(plant)
        exe.add_node(driver)

        def spin_until(predicate, timeout: float) -> bool:
            return wait_for(lambda: exe.spin_once(timeout_sec=0.01) or predicate(), timeout)

        # the start gate waits for this command publisher; period 0 is due when the fast
        # loop's clock starts (no command is queued for it: period 0 is an input miss)
        assert spin_until(lambda: plant.clock.running, 30.0), plant.counters
        periods = Periods(1.0 / RATE)
        t0 = plant.clock.t0
        u = {k: [0.01 * k, -0.01 * k] for k in range(BLOCK)}

        def send(k: int) -> None:
            pub.publish(sample_block_bytes(periods.stamp_fields(k), effort=u[k]))

        for k in (3, 5, 6, 7):  # ahead of their deadlines (period 3's: 0.15 s from t0)
            send(k)
        assert plant.due() == pytest.approx(t0 + (BLOCK - 1) / RATE)  # the block's last period
        time.sleep(max(0.0, t0 + 4.6 / RATE - time.monotonic()))
        send(4)  # 30 ms after period 4's deadline, 120 ms before the block's wake
        assert plant.stage.k == 0
        time.sleep(max(0.0, plant.due() - time.monotonic()))
        plant.step()
        assert plant.stage.k == BLOCK and plant.finished  # one wake stepped the whole block
        c = plant.counters
        assert c['input_misses'] == 4, c  # periods 0-2 (none sent) and 4 (it came late)
        assert c['stale_commands'] == 1, c  # the late one, counted, not applied
        assert c['expired_inputs'] == 0, c
        assert c['late_periods'] == 0 and c['deadline_misses'] == 4, c
        assert spin_until(lambda: sum(len(m.points) for m in applied) == BLOCK, 10.0), applied
        volts = [list(p.effort) for m in applied for p in m.points]
        # period 4 held period 3's command; the others of 3-7 applied theirs
        assert volts[3] == pytest.approx(u[3]) and volts[4] == pytest.approx(u[3]), volts
        assert volts[5:] == [pytest.approx(u[k]) for k in (5, 6, 7)], volts
        exe.shutdown()
        plant.destroy_node()
        driver.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
