import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import sylva  # noqa: F401  (registers the schemas before any test touches USD)

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_stages"


def run_sylva(*args, env=None, cwd=None, check=None):
    """Run the CLI in a fresh interpreter, as a user would."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    proc = subprocess.run([sys.executable, "-m", "sylva", *map(str, args)], capture_output=True,
                          text=True, env=full_env, cwd=cwd, timeout=900)
    if check is not None:
        assert proc.returncode == check, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture
def sample_copy(tmp_path):
    """A private copy of sample_stages/ that a test may break."""
    dst = tmp_path / "stages"
    shutil.copytree(SAMPLES, dst, ignore=shutil.ignore_patterns("render", "*.bake.*", ".sylva-cache", "trees_detailed",
                                                                  "detailed_forest*"))
    return dst
