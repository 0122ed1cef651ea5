"""A short run of the robustness script (fdi_service/evaluation/robustness.py) on loopback.

Asserted are the targets for what the link and records own (spoofing, a 25,000/s
flood, memory with Rerun on); the loss rows depend on the estimator's handling of missing input
and are only checked to run (the script prints them)."""

from __future__ import annotations

import random

import pytest
from _replay_support import shared_sim_log

from fdi_service.evaluation import robustness as rb
from fdi_service.mavlink import dialect

pytestmark = [pytest.mark.network, pytest.mark.slow]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The script's flights: the q bias flight test_service_trust and test_replay_times fly too
    (the simulator in this process, shared: tests/_shared.py), and the fault-free one by the
    script's own sim_log (the simulator's command as a process)."""
    folder = tmp_path_factory.mktemp("rb")
    q, _ = shared_sim_log(tmp_path_factory, "q", "--fault", rb.FAULT, duration=50.0)
    ok = rb.sim_log(folder, "ok", 30.0, "--seed", "1")
    return folder, q, ok


def test_spoofing_targets(logs, tmp_path):
    _, q, _ = logs
    key = tmp_path / "key"
    key.write_text("robustness passphrase\n")
    frames = [f for _, f in rb.tlog_records(q.read_bytes())]
    signed_row, unsigned_row = rb.spoof_figures(dialect.load(), frames, key, 0, 1000)
    assert signed_row["refused"]["unsigned"] == 1000
    assert (signed_row["restarts"], signed_row["false_alarms"], signed_row["q_found"]) == (
        0, 0, True)  # fmt: skip
    assert unsigned_row["restarts"] <= 1 and unsigned_row["q_found"]


def test_a_25000_per_second_flood_costs_at_most_one_percent(logs):
    folder, _, _ = logs
    row = rb.flood_run(folder, 3.0, 25_000.0)
    assert row["foreign_sent_per_s"] > 20_000  # the flood really ran at about that rate
    assert row["autopilot_lost_percent"] <= 1.0 and row["false_alarms"] == 0


def test_memory_stays_flat_with_rerun_segments(logs):
    folder, _, ok = logs
    figures = rb.memory_figures(ok, 0.2, folder)
    lines: list[str] = []
    rb._print_memory(figures, lines.append)  # the script's own line for it
    assert "after the first quarter hour" in lines[0]
    assert figures["growth_mb_after_warmup"] < 10.0
    assert figures["segments"] == 2  # 12 minutes of flight: cut once at 10 minutes


def test_the_loss_rows_run(logs):
    folder, q, _ = logs
    records = {"q": rb.tlog_records(q.read_bytes())}
    rows = rb.loss_figures(records, 1, 0, folder, cases=(("drop", 0.01),))
    assert rows[0]["runs"] == 1 and rows[0]["q_found"] in (0, 1)
    assert rb.damaged(records["q"], "drop", 0.5, random.Random(0)) != records["q"]
