"""``ruff check src tests`` is clean under the root ``pyproject.toml`` (E, F, W, I, B; 99
columns)."""
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_check_is_clean():
    ruff = Path(sys.executable).parent / 'ruff'
    if not ruff.exists():
        found = shutil.which('ruff')
        if found is None:
            pytest.fail('ruff is not installed (it is pinned in requirements.lock: ./lab env)')
        ruff = Path(found)
    res = subprocess.run([str(ruff), 'check', 'src', 'tests'], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
