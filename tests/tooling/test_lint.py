"""``ruff check src tests`` is clean under the root ``pyproject.toml`` (E, F, W, I, B; 99
columns), and every module under ``src/`` is short enough to read in one sitting."""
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


MAX_MODULE_LINES = 600
"""One concept per module: a file longer than this is split by job (docs/testing.md)."""


def test_no_module_under_src_is_longer_than_the_limit():
    long = {str(p.relative_to(ROOT)): n for p in sorted((ROOT / 'src').rglob('*.py'))
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f'over {MAX_MODULE_LINES} lines (split them by job): {long}'
