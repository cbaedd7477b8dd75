"""Shared fixtures, and the marker rule that keeps ``-m "not slow"`` a fast loop.

Markers (registered in pyproject.toml): ``slow`` (real processes, or long runs),
``browser`` (headless Chromium) and ``network`` (a real socket: a Zenoh session or a
viser server). A ``browser`` or ``network`` test is also ``slow``: this file adds the
mark at collection, so ``-m "not slow"`` leaves them out without marking them twice.

Helpers stay plain modules beside the tests (``import web_helpers as wh``,
``from docs_scripts import readme_blocks``): pytest puts tests/ on ``sys.path``.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import web_helpers as wh

from swarm.scenario import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[1]
IMPLY_SLOW = ("browser", "network")


@pytest.hookimpl(tryfirst=True)  # before -m deselects (the mark plugin's own hook)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if any(item.get_closest_marker(name) for name in IMPLY_SLOW):
            item.add_marker(pytest.mark.slow)


# ---------------------------------------------------------------------------------------
# scenarios


@pytest.fixture(scope="module")
def paper() -> Scenario:
    """scenarios/paper_step.toml, as shipped."""
    return load_scenario(REPO / "scenarios" / "paper_step.toml")


# ---------------------------------------------------------------------------------------
# the web view (tests/test_web_*.py)


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A synthetic run directory (web_helpers.write_run_dir) where drone 2 is lost at 12 s."""
    return wh.write_run_dir(tmp_path / "run", lose=(2, 12.0))


@pytest.fixture
def server() -> Iterator[Any]:
    """A viser server on 127.0.0.1 at a free port: a real socket (mark its tests
    ``network``)."""
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _small_scenario(tmp: Path, duration: float) -> Path:
    path = tmp / "small_path.toml"
    path.write_text(wh.SMALL_PATH_SCENARIO.format(duration=duration))
    return path


@pytest.fixture(scope="session")  # (read only, by test_web_view.py and test_web_browser.py)
def swarm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory written by ``swarm run`` of the small path-frame scenario (a
    subprocess: its tests are ``slow``; the first run compiles numba kernels, 20-40 s)."""
    tmp = tmp_path_factory.mktemp("swarm_run")
    out = tmp / "run"
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "run",
                           str(_small_scenario(tmp, 9.0)), "--out", str(out), "--no-plots"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


@pytest.fixture(scope="module")
def swarm_compare(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A compare directory written by ``swarm.analysis.compare.compare`` (the 2 x 2 design)."""
    from swarm.analysis.compare import compare

    tmp = tmp_path_factory.mktemp("swarm_compare")
    compare(load_scenario(_small_scenario(tmp, 3.0)), tmp / "cmp", plots=False)
    return tmp / "cmp"
