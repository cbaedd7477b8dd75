"""Benchmark: a new user's first run, measured as the user meets it.

    python bench/first_run.py [--json]

It builds the wheel of this checkout's tracked files, installs it into a fresh virtual
environment (``--system-site-packages``, so that no package is downloaded: the
dependencies come from this machine's site-packages, the package itself only from the
wheel), and from an empty folder outside the clone, with an empty cache folder
(``XDG_CACHE_HOME``), runs ``swarm launch triangle_wind --no-plots`` with the default
timeouts: once on a quiet machine and once beside a CPU-bound process (one core busy),
each with a cold cache, then once more warm. Per launch it prints the wall time of the
command, the time the launcher spent compiling (or loading) the kernels, the drones'
spawn-to-first-tick time and the run's status (``manifest.json``). A benchmark: it
prints, it does not fail. ``tests/test_new_user.py`` runs the same steps and asserts.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Install:
    """A fresh install of the wheel: its virtual environment's ``bin`` folder."""

    bin: Path

    @property
    def python(self) -> Path:
        return self.bin / "python"

    @property
    def swarm(self) -> Path:
        return self.bin / "swarm"


def tracked_copy(dest: Path) -> Path:
    """The files of this checkout that git tracks or would (not ignored), copied to
    ``dest``: what a clone of it has, without the build outputs and caches here."""
    names = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                            "--exclude-standard"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, names):
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


def fresh_install(work: Path) -> Install:
    """Build the wheel of this checkout's tracked files and install it into a new
    virtual environment under ``work``, from no index: every dependency must already be
    installed here (the environment sees this interpreter's site-packages)."""
    src = tracked_copy(work / "src")
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir",
                    str(work / "dist"), str(src)], check=True, capture_output=True)
    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True)
    wheel = next((work / "dist").glob("*.whl"))
    # --ignore-installed: a copy of this package in the site-packages the environment
    # sees (CI's own `pip install .`) would otherwise satisfy the wheel and be what runs.
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-index",
                    "--no-deps", "--ignore-installed", str(wheel)], check=True, capture_output=True)
    return Install(venv / "bin")


def user_env(cache: Path) -> dict[str, str]:
    """A new user's environment: an empty cache folder, no numba cache or Python path
    inherited from this process."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "VIRTUAL_ENV")}
    env["XDG_CACHE_HOME"] = str(cache)
    return env


@contextlib.contextmanager
def busy_core(on: bool) -> Iterator[None]:
    """A CPU-bound process for the duration, if ``on``."""
    burner = (subprocess.Popen([sys.executable, "-c", "while True: pass"]) if on else None)
    try:
        yield
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()


def first_launch(inst: Install, folder: Path, cache: Path, busy: bool = False,
                 scenario: str = "triangle_wind") -> dict:
    """``swarm launch SCENARIO --no-plots`` from ``folder`` with the cache ``cache``:
    its exit code, output, wall time [s] and what its manifest says (status, the
    launcher's kernel time, spawn to first tick)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "run"
    with busy_core(busy):
        t0 = time.perf_counter()
        done = subprocess.run([str(inst.swarm), "launch", scenario, "--no-plots",
                               "--out", str(out)], cwd=folder, env=user_env(cache),
                              capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - t0
    manifest = out / "manifest.json"
    man = json.loads(manifest.read_text()) if manifest.exists() else {}
    return {"rc": done.returncode, "output": done.stdout + done.stderr, "wall_s": wall,
            "status": man.get("status"), "kernels_s": man.get("kernels_s"),
            "startup_s": man.get("startup_s")}


def measure() -> dict:
    """The three launches of the module docstring, on one fresh install."""
    with tempfile.TemporaryDirectory(prefix="first-run-") as tmp:
        work = Path(tmp)
        inst = fresh_install(work)
        res = {}
        for case, busy in (("quiet", False), ("busy", True)):
            cache = work / f"cache-{case}"
            res[case] = first_launch(inst, work / f"user-{case}", cache, busy=busy)
        res["warm"] = first_launch(inst, work / "user-warm", work / "cache-quiet")
    for r in res.values():
        del r["output"]
    return {"scenario": "triangle_wind", "cpus": os.cpu_count(), **res}


def main(as_json: bool) -> None:
    res = measure()
    if as_json:
        print(json.dumps(res, indent=2, allow_nan=False))
        return
    print(f"{'launch':>7} {'rc':>3} {'status':>10} {'wall s':>7} {'kernels s':>10} "
          f"{'spawn to first tick s':>22}")
    for case in ("quiet", "busy", "warm"):
        r = res[case]
        print(f"{case:>7} {r['rc']:>3} {r['status']!s:>10} {r['wall_s']:>7.1f} "
              f"{r['kernels_s'] or 0:>10.1f} {r['startup_s'] or 0:>22.2f}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    main(p.parse_args().json)
