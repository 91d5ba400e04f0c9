"""Remove the Fast DDS shared-memory files that no live process holds (ROS-free).

A process killed with SIGKILL cannot delete its shared-memory segment
(``/dev/shm/fastrtps_<16 hex>``, about 0.5 MB) nor its port files
(``fastrtps_port<N>``, ``sem.fastrtps_port<N>_mutex``); Fast DDS reclaims some of them later
(in the fault runs of 2026-12-15 the killed processes' segments were gone by the end), but
about 240 segments had piled up here over earlier sessions. Fast DDS keeps a lock file next
to each (``<name>_el`` or ``<name>_sl``) flock-ed by the process that
has it open, so a lock nobody holds marks the files as left behind. This is the rule of
Fast DDS's own ``fastdds shm clean`` (not in the PyPI wheels): take an exclusive flock
without waiting; if it can be taken, no process has the files open.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path
import re

SHM_DIR = Path('/dev/shm')
_SEGMENT_LOCK = re.compile(r'^fastrtps_[0-9a-z]{16}_(el|sl)$')
_PORT_LOCK = re.compile(r'^fastrtps_port\d{1,5}_(el|sl)$')


def _held(lock: Path) -> bool:
    """True if some process holds ``lock`` (a Fast DDS lock file) flock-ed."""
    try:
        with open(lock, 'ab') as fh:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released when closed
    except OSError:
        return True
    return False


def clean_left_behind(shm_dir: Path = SHM_DIR) -> dict[str, int]:
    """Delete segment and port files whose lock no process holds; return how many segments
    and ports went and how many are in use."""
    out = dict(segments_removed=0, ports_removed=0, in_use=0)
    try:
        names = sorted(os.listdir(shm_dir))
    except OSError:
        return out
    for name in names:
        segment, port = _SEGMENT_LOCK.match(name), _PORT_LOCK.match(name)
        if not (segment or port):
            continue
        lock = shm_dir / name
        if _held(lock):
            out['in_use'] += 1
            continue
        base = name[:-3]
        files = [shm_dir / base, lock] + ([shm_dir / f'sem.{base}_mutex'] if port else [])
        for f in files:
            try:
                f.unlink()
            except OSError:
                pass
        out['ports_removed' if port else 'segments_removed'] += 1
    return out
