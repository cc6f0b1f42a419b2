"""tools/model_info.py: the table on success, a one-line error (no traceback) on a bad YAML."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "tools" / "model_info.py"), *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_prints_table_and_totals():
    proc = _run("yolov8n.yaml", "--nc", "1")
    assert proc.returncode == 0, proc.stderr
    assert "3,011,043 parameters" in proc.stdout
    assert "GFLOPs at 640: 8.1" in proc.stdout  # thop reference 8.19


def test_misspelled_module_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("backbone:\n  - [-1, 1, Conv, [16, 3, 2]]\n  - [-1, 1, SPFF, [16]]\nhead: []\n")
    proc = _run(str(bad))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0] == f"error: {bad}: layer 1: unknown module 'SPFF'; did you mean SPPF?"


def test_not_a_mapping_is_one_line_error(tmp_path):
    bad = tmp_path / "list.yaml"
    bad.write_text("[1, 2, 3]\n")
    proc = _run(str(bad))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "expected a YAML mapping at the top level, got list" in proc.stderr
