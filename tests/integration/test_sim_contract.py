"""The sim/ingest contract: the service's Monitor rebuilds from a sim-bridge tlog exactly the
channel values and inputs the simulator sent (truth file), on the same step grid."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fdi_service.config import load_config
from fdi_service.mavlink import dialect as dialect_mod
from fdi_service.monitor import Monitor
from sim_bridge import cli
from sim_bridge.tlog import read_tlog

NAMES = ("u", "w", "q", "theta", "h", "beta", "p", "r", "phi")
INPUTS = ("elevator", "throttle", "aileron", "rudder")


def table(rows, key, names):
    return np.array([[np.nan if r[key][n] is None else r[key][n] for n in names] for r in rows])


@pytest.mark.parametrize("fidelity", ["linear", "nonlinear"])
def test_monitor_ingest_rebuilds_what_the_sim_sent(tmp_path, fidelity):
    tlog, truth = tmp_path / "s.tlog", tmp_path / "s.jsonl"
    argv = ["run", "--fast", "--udp", "off", "--duration", "20", "--seed", "9", "--quiet",
            "--fidelity", fidelity, "--fault", "bias:theta:0.1@5-8", "--fault", "spike:p:0.2@9-12",
            "--tlog", str(tlog), "--truth", str(truth)]  # fmt: skip
    assert cli.main(argv) == 0
    rows = [json.loads(line) for line in truth.read_text().splitlines()[1:]]
    monitor = Monitor(load_config())
    steps = []
    for stamp, msg in read_tlog(tlog, dialect_mod.load()):
        steps += monitor.feed(msg, stamp)
    steps += monitor.flush()
    assert len(steps) == len(rows) == 201
    z = np.array([s.measurement for s in steps])
    atol = np.array([1e-4, 1e-4, 1e-6, 1e-6, 1e-3, 1e-6, 1e-6, 1e-6, 1e-6])
    err = np.abs(z - table(rows, "z_sent", NAMES))
    assert np.all(err <= atol), err.max(axis=0)
    # the control given with step j is the command applied from t_(j-1) to t_j
    u = np.array([s.control for s in steps])
    np.testing.assert_allclose(u[1:], table(rows, "commanded_input", INPUTS)[:-1], atol=1e-12)
