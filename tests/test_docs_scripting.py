"""The examples in docs/scripting.md run as written: the ten-line arc script against a live
server, and the experiment test file under ``pytest -p server.pytest_plugin``."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.protocol import DEFAULT_CONNECT
from server.pytest_plugin import SherServer, start_server

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "scripting.md"
ENV = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}


def example(name: str) -> str:
    """The python block that follows ``<!-- example: name -->`` in docs/scripting.md."""
    found = re.search(
        rf"<!-- example: {re.escape(name)} -->\n```python\n(.*?)```", DOC.read_text(), re.S
    )
    assert found, f"no example {name!r} in {DOC}"
    return found.group(1)


@pytest.fixture(scope="module")
def sher_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SherServer]:
    server = start_server(tmp_path_factory.mktemp("docs-server"))
    try:
        yield server
    finally:
        server.stop()


def test_ten_line_script_runs_the_arc(sher_server: SherServer, tmp_path: Path) -> None:
    code = example("arc-script")
    assert len(code.strip().splitlines()) <= 10
    assert DEFAULT_CONNECT in code
    script = tmp_path / "arc.py"
    script.write_text(code.replace(DEFAULT_CONNECT, sher_server.endpoint))
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=180, env=ENV
    )
    assert out.returncode == 0, out.stderr
    print("\n" + out.stdout)
    error = re.search(r"final tip error: ([\d.]+) µm", out.stdout)
    assert error and float(error.group(1)) <= 50.0


def test_experiment_test_passes_under_the_plugin(tmp_path: Path) -> None:
    (tmp_path / "test_experiment.py").write_text(example("experiment-test"))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "server.pytest_plugin",
            "-q",
            "-p",
            "no:cacheprovider",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=ENV,
        cwd=tmp_path,
    )
    print("\n" + out.stdout[-600:])
    assert out.returncode == 0, out.stdout + out.stderr
    assert "4 passed" in out.stdout
