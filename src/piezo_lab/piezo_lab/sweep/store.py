"""The sweep's store: one JSON file per finished point, named by the point's hash.

Each record is written to a temporary file in the same directory and renamed into place, so a
point is either stored whole or not at all, whenever the writer is killed; a reader takes
whatever is there. Resuming a sweep is reading the store: only points whose hash has no file
are computed.
"""
from __future__ import annotations

import json
import os
from pathlib import Path


class Store:
    """Finished points under ``root/points/<hash>.json``."""

    def __init__(self, root: Path) -> None:
        self.dir = Path(root) / 'points'
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The file of point ``key``."""
        return self.dir / f'{key}.json'

    def get(self, key: str) -> dict | None:
        """The stored record of point ``key``, or None (also for an unreadable file)."""
        try:
            return json.loads(self.path(key).read_text())
        except (OSError, ValueError):
            return None

    def put(self, record: dict) -> None:
        """Store a record (its ``hash`` is the key) atomically."""
        key = record['hash']
        tmp = self.dir / f'.{key}.{os.getpid()}.tmp'
        with open(tmp, 'w') as fh:
            json.dump(record, fh, allow_nan=True)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path(key))

    def keys(self) -> set[str]:
        """Hashes of every stored point."""
        return {p.stem for p in self.dir.glob('*.json')}

    def __len__(self) -> int:
        return len(self.keys())
