"""The printed summary of a fleet run (pure: rows in, text out)."""

from __future__ import annotations

from collections import Counter
from typing import Any

from fdi_service.fleet.runner import FleetRun


def _share(part: int, whole: int) -> str:
    return f"{part}/{whole}" + (f" ({100.0 * part / whole:.0f} %)" if whole else "")


def summary(run: FleetRun) -> str:
    rows = [r.row for r in run.results]
    failed = [r for r in rows if r["error"]]
    flown = sum(r["duration_s"] or 0.0 for r in rows)
    replay_s = sum(r.wall_s for r in run.results)
    lines = [
        f"fleet: {len(run.logs)} logs, {len(rows)} replayed, {run.skipped} skipped (--resume), "
        f"{len(failed)} with an error; {run.executor}, {run.workers} worker(s)",
        f"  {flown / 3600.0:.2f} flight hours in {run.wall_s:.1f} s wall: "
        f"{flown / max(run.wall_s, 1e-9):.0f}x real time overall, "
        f"{flown / max(replay_s, 1e-9):.0f}x per busy core",
    ]
    classes = Counter(r["fault_class"] or "none" for r in rows if not r["error"])
    lines.append("  isolated: " + ", ".join(f"{k} {v}" for k, v in sorted(classes.items())))
    scored = [r for r in rows if r["truth_type"] is not None]
    if scored:
        faulty = [r for r in scored if r["truth_onset_s"] is not None]
        within = sum(bool(r["detected_within_5s"]) for r in faulty)
        detected = sum(bool(r["detected"]) for r in faulty)
        alarms = sum(r["false_alarms"] or 0 for r in scored)
        lines.append(
            f"  scored {len(scored)}: faults detected {_share(detected, len(faulty))}, within 5 s "
            f"{_share(within, len(faulty))}; false alarms before onset {alarms}"
        )
    unfit = [r for r in rows if r.get("airframe_problems")]
    if unfit:
        lines.append(f"  {len(unfit)} log(s) unfit for the airframe (column airframe_problems)")
    for row in unfit[:5]:
        lines.append(f"  unfit {row['name']}: {row['airframe_problems']}")
    for row in failed[:5]:
        lines.append(f"  error {row['name']}: {row['error']}")
    if len(failed) > 5:
        lines.append(f"  ... {len(failed) - 5} more errors in flights.parquet (column error)")
    return "\n".join(lines)


def describe_row(row: dict[str, Any]) -> str:
    return f"{row['name']}: {row['error'] or row['fault_class'] or 'no fault'}"
