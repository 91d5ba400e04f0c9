"""``piezo-lab faults``: inject every fault into the real node graph and judge each one.

One realtime graph (profile ``lab``: feedforward + position PID, the four nodes and
``bag_recorder`` as separate processes) runs at ``rate_hz`` (200 Hz by default: what this
machine sustains). An injector node in this process publishes hostile messages on every input
topic, calls SetParameters with hostile values, floods a topic, stops and kills processes.
Each fault has a pass condition that can fail:

- ``bad_<topic>``: N malformed messages (NaN, inf, wrong length, unknown/missing/reordered
  names, negative stamps, stamps far in the past/future, references beyond the travel,
  voltages/amplitudes out of range) on each input topic; every subscriber must count each one
  as refused (``refused.<topic>`` in /diagnostics; the plant also counts far-past commands as
  ``stale_commands``), the nodes keep running, and every applied voltage stays inside the
  guard's limits. ``invalid_accepted`` = refusals expected - refusals counted.
- ``overvoltage``: valid-looking commands of +-1000 V: the applied voltage stays in
  [u_min, u_max] with slew <= max_slew, and the guard counts the clips.
- ``parameters``: hostile SetParameters calls (wrong types, NaN, inf, huge, contradictory
  pairs, unknown names, read-only) on every node; any accepted call must be valid by the pure
  layer (``ParamSpec.check`` + the node's builder) and the stored values afterwards too; then
  every value a hostile but valid call changed is set back (``restored``), so the faults after
  it are judged on the normal graph.
- ``flood_<topic>``: ``flood_factor`` times the command rate on ``reference`` and on
  ``command`` (stale duplicates of a period already used): the nodes' RSS grows by less than
  ``rss_limit_mb``, the plant steps >= 80 % of its periods (the dropped ticks reported as
  skipped periods) and the deadline-miss fraction after the flood is back within 2 points of the
  baseline measured just before it (see ``kinds.fault_flood``).
- ``watchdog``: the feedforward is stopped (SIGSTOP) for ``stall_s``: the plant's watchdog
  must fire within timeout_periods + 3 periods of the last command (the applied voltage starts
  ramping toward 0 V), then release by itself when the feedforward continues (SIGCONT).
- ``restart_<node>``: each node is killed with SIGKILL and started again (after
  ``restart_after_s``, by default the dead participant's lease + 0.5 s): the other processes
  keep running with no traceback in their logs, and the tracking error (reference vs state,
  by stamp) is back under ``track_limit_m`` within 1 s of the restarted node's first message.
- ``restart_bag_recorder`` (last): the recorder is killed with SIGKILL and started again: its
  bag opens with what it had flushed, the new recorder (``<output>_restart1``) writes, and the
  control nodes do not notice (no exit, no traceback; the worst tracking error until the new
  recorder writes stays within ``track_limit_m`` or twice the worst of the 2 s before).

Gaps: the recorder writes every topic and marks each gap itself (``/bag_recorder/gaps``:
'publisher restarted' when a topic's sequence numbers start again, 'gap' after a long
silence); faults.json lists those markers (``recorder_markers``) and, per restarted node,
whether its output topic was marked (``recorder_marked_restarts``). The runner also finds the
stamp gaps of ``state`` and ``command`` in the bag (``gaps``).
``messages_lost`` is the recorder's ``piezo.dropped_messages`` (bag custom_data; its
/diagnostics ``messages_dropped`` if the bag cannot be read), summed over the bags; stricter
than "received but not written": it also counts what the middleware never delivered
(publisher sequence gaps, lost-sample events). ``teardown_hangs``: processes that exited
non-zero at the final stop only because their middleware teardown hung after their work was
done (``Graph.teardown_hangs``; reported, as the ros engine does). ``shm_cleaned``: the Fast
DDS shared-memory files left behind (by the killed processes, or anyone's) that the run
removed at its end (``piezo_msgs_py.shm``). ``messages_lost_by_topic`` sums the bags'
``piezo.dropped_by_topic``; ``messages_lost_causes_last_recorder`` splits the last
recorder's count (its /diagnostics) into writer-queue overflow and middleware loss.

Parts: ``config`` (:class:`FaultConfig`), ``hostile`` (the bad messages and parameters),
``injector`` (this process's node), ``context`` (:class:`FaultContext`, what each kind works
on), ``kinds`` (one function per fault kind), ``checks`` (what they judge), ``runner`` (the
run and faults.json), ``cli`` (the ``faults`` subcommand).
"""
from .cli import add_faults_parser, cmd_faults
from .config import FaultConfig
from .runner import run_faults, summary_line

__all__ = ['add_faults_parser', 'cmd_faults', 'FaultConfig', 'run_faults', 'summary_line']
