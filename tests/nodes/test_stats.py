"""The diagnostics' duration histogram (``piezo_msgs_py.stats.Histogram``): percentiles as
bin centres, an exact maximum, and reads while another thread adds (the stage's fast loop
adds, its executor thread reports)."""
import threading
import time

from piezo_msgs_py.stats import Histogram


def test_percentiles_are_bin_centres_and_the_maximum_is_exact():
    h = Histogram(limit=1.0, resolution=1e-5)
    assert h.summary('x') == {}
    for us in range(1, 101):                     # 1.5 .. 100.5 us (no sample on a bin edge)
        h.add((us + 0.5) * 1e-6)
    h.add(2.0)                                   # beyond the limit: the overflow bin
    p50, p99 = h.percentiles([50, 99])
    assert p50 == 55.0 and p99 == 105.0          # bins of 10 us: the 51st, 51.5 us, in [50, 60)
    assert h.max == 2e6 and h.summary('x')['x_samples'] == '101'


def test_a_summary_read_while_another_thread_adds_stays_within_the_samples():
    """The percentiles come from one pass over the bins: samples added meanwhile (the
    count moved on) do not push them into the overflow bin (seen: p99 1000005 us with a
    maximum of 1761 us in the bridge's first reports)."""
    h = Histogram(limit=1.0, resolution=1e-5)
    stop = threading.Event()

    def add():
        while not stop.is_set():
            h.add(1e-3)

    t = threading.Thread(target=add)
    t.start()
    try:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            s = h.summary('x')
            if s:
                assert float(s['x_p99_us']) <= float(s['x_max_us']) + 10.0, s
                assert float(s['x_p50_us']) <= float(s['x_max_us']) + 10.0, s
    finally:
        stop.set()
        t.join()
