"""The planner's numba kernels survive a corrupt on-disk cache (an interrupted write).

numba itself raises EOFError on a truncated cache file instead of recompiling (numba issue
#10434); `kernel_build.compile_all` empties that kernel's cache index and compiles again. Run in
subprocesses with their own NUMBA_CACHE_DIR (never the package's cache)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

STEP = """
import numpy as np
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot
from companion.planner.obstacles import ObstacleState
snap = TeamSnapshot(t_s=3.0, positions_m=np.array([[900.0, 0, 1200], [700, 300, 1000]]),
                    velocities_mps=np.array([[0.0, 50, 0], [10, 48, 1]]),
                    target_position_m=np.zeros(3), target_velocity_mps=np.array([5.0, 0, 0]),
                    obstacles=(ObstacleState("s", "sphere", np.array([1000.0, 500, 1200]),
                                             np.zeros(3), radius_m=300.0),))
print(repr(Planner(PlannerParams(n_uavs=2)).step(snap, 1.0).velocity_mps.tolist()))
"""


def _run(cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    return subprocess.run([sys.executable, "-c", STEP], env=env, capture_output=True,
                          text=True, timeout=300, check=False)


@pytest.mark.slow
def test_a_truncated_kernel_cache_is_rebuilt_not_fatal(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    first = _run(cache)
    assert first.returncode == 0, first.stderr
    files = [f for f in cache.rglob("*") if f.is_file()]
    assert any(f.suffix == ".nbi" for f in files), files   # the kernels were cached there
    for f in files:                                        # every cache file cut to nothing
        f.write_bytes(b"")
    second = _run(cache)
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout                   # the same command, recompiled
    assert "unreadable" in second.stderr                   # and said so
    third = _run(cache)                                    # the rebuilt cache loads cleanly
    assert third.returncode == 0 and third.stdout == first.stdout, third.stderr
    assert "unreadable" not in third.stderr
