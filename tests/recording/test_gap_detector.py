"""The recorder's gap detector (pure: receive times and sequence numbers in, markers out)."""
from piezo_msgs_py.recorder_node import GapDetector

MS = 1_000_000


def _run(samples, **kw):
    marks = []
    det = GapDetector(lambda kind, a, b, d: marks.append((kind, a, b, d)), **kw)
    for t, seq in samples:
        det.sample(t, seq)
    return marks


def test_steady_stream_has_no_marker():
    assert _run([(k * MS, k + 1) for k in range(5000)]) == []


def test_a_long_silence_is_one_gap_with_its_ends():
    samples = [(k * MS, k + 1) for k in range(100)] + [(400 * MS + k * MS, 101 + k)
                                                       for k in range(50)]
    marks = _run(samples)
    assert [(m[0], m[1], m[2]) for m in marks] == [('gap', 99 * MS, 400 * MS)]


def test_a_short_hiccup_is_not_a_gap():
    samples = [(k * MS, k + 1) for k in range(100)] + [(99 * MS + 50 * MS, 101)]
    assert _run(samples) == []  # 50 ms < max(0.1 s, 20 x 1 ms)


def test_a_silence_across_which_the_sequence_went_back_is_a_restart():
    samples = [(k * MS, k + 1) for k in range(100)] + [(1500 * MS + k * MS, k + 1)
                                                       for k in range(10)]
    marks = _run(samples)
    assert [m[0] for m in marks] == ['publisher restarted']
    assert marks[0][3] == {'last_sequence': 100, 'sequence': 1}


def test_interleaving_publishers_mark_nothing():
    # two live publishers: sequence numbers go back and forth without a silence
    samples = [(k * MS, k // 2 + 1 + (1000 if k % 2 else 0)) for k in range(200)]
    assert _run(samples) == []


def test_a_slow_topic_is_judged_by_its_own_interval():
    # 1 Hz diagnostics: 5 s of silence is not a gap (< 20 x 1 s), 30 s is
    samples = [(k * 1000 * MS, k + 1) for k in range(20)]
    samples += [(24_000 * MS, 21), (54_000 * MS, 22)]
    marks = _run(samples)
    assert [(m[0], m[1], m[2]) for m in marks] == [('gap', 24_000 * MS, 54_000 * MS)]
