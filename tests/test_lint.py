"""Hygiene: no unused imports or names, no syntax errors (ruff's F rules)."""
import shutil
import subprocess
import sys
from pathlib import Path

from conftest import REPO


def test_ruff_finds_nothing():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is a test dependency: pip install -e '.[test]'"
    proc = subprocess.run([ruff, "check", "--select", "F,E9,B007", "--output-format", "concise",
                           "pipeline", "plugins", "tests", "benchmarks", "sample_stages", "schemas"],
                          cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
