"""The compiled kernels on numba's generic CPU target take the host's decisions, and their
numbers agree to 1e-9: a cheap stand-in, in every run of the suite, for running it on another
CPU (whose vector width reorders the kernels' fused and reassociated sums)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _compare import assert_same
from _portable_work import run

ROOT = Path(__file__).resolve().parents[2]
WORK = Path(__file__).with_name("_portable_work.py")


@pytest.mark.slow
def test_the_generic_cpu_target_takes_the_hosts_decisions(tmp_path):
    env = {**os.environ, "NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(tmp_path)}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    done = subprocess.run(
        [sys.executable, str(WORK)], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    generic, host = json.loads(done.stdout), run()
    assert generic["alarms"], "the bias raised no alarm: nothing was decided"
    # the alarms and window widths exactly; the NQI and estimates to the last bits the sums'
    # order may change (measured here: NQI up to 3e-14 apart relative, the alarms the same)
    assert_same(generic, host, rtol=1e-9, atol=1e-12)
