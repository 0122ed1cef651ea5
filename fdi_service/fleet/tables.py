"""Rows -> Parquet: flights.parquet (one row a log) and events.parquet (one row an event).

The schemas are fixed here, so a table of only failed logs or without any truth has the same
columns and types as any other; rows are sorted by path (and event index), so the same logs give
the same tables whatever ran them and in whatever order they finished.

Each flight row says what made it: ``version``, ``airframe`` and ``airframe_sha256`` (the
SHA-256 of the airframe file, fdi_service.provenance), and ``airframe_problems`` what makes
the log unfit for an identified airframe (replay's, joined by "; "; empty where it fits). Tables
written before these columns existed are read with them empty.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

FLIGHTS_FILE = "flights.parquet"
EVENTS_FILE = "events.parquet"

FLIGHTS_SCHEMA = pa.schema(
    [
        ("path", pa.string()),
        ("name", pa.string()),
        ("sha256", pa.string()),
        ("log_kind", pa.string()),
        ("duration_s", pa.float64()),
        ("frames", pa.int64()),
        ("bad_frames", pa.int64()),
        ("steps", pa.int64()),
        ("rejected_steps", pa.int64()),
        ("restarts", pa.int64()),
        ("events", pa.int64()),
        ("first_fault_s", pa.float64()),
        ("fault_class", pa.string()),
        ("channel", pa.string()),
        ("confidence", pa.float64()),
        ("truth_type", pa.string()),
        ("truth_class", pa.string()),
        ("truth_channel", pa.string()),
        ("truth_onset_s", pa.float64()),
        ("detected", pa.bool_()),
        ("detection_time_s", pa.float64()),
        ("detection_delay_s", pa.float64()),
        ("detected_within_5s", pa.bool_()),
        ("false_alarms", pa.int64()),
        ("class_correct", pa.bool_()),
        ("channel_correct", pa.bool_()),
        ("error", pa.string()),
        ("airframe_problems", pa.string()),
        ("version", pa.string()),
        ("airframe", pa.string()),
        ("airframe_sha256", pa.string()),
    ]
)

EVENTS_SCHEMA = pa.schema(
    [
        ("sha256", pa.string()),
        ("path", pa.string()),
        ("index", pa.int64()),
        ("time_s", pa.float64()),
        ("boot_time_s", pa.float64()),
        ("step", pa.int64()),
        ("type", pa.string()),
        ("fault_class", pa.string()),
        ("channel", pa.string()),
        ("nqi", pa.float64()),
        ("confidence", pa.float64()),
        ("detail", pa.string()),
    ]
)


def flights_table(rows: Iterable[dict[str, Any]]) -> pa.Table:
    ordered = sorted(rows, key=lambda r: r["path"])
    return pa.Table.from_pylist(ordered, schema=FLIGHTS_SCHEMA)


def events_table(rows: Iterable[dict[str, Any]]) -> pa.Table:
    ordered = sorted(rows, key=lambda r: (r["path"], r["index"]))
    return pa.Table.from_pylist(ordered, schema=EVENTS_SCHEMA)


def read_previous(out: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows already in ``out`` (for --resume); empty lists if there are none."""
    flights, events = out / FLIGHTS_FILE, out / EVENTS_FILE
    if not flights.is_file():
        return [], []
    old_flights = _conform(pq.read_table(flights), FLIGHTS_SCHEMA).to_pylist()
    old_events = (
        _conform(pq.read_table(events), EVENTS_SCHEMA).to_pylist() if events.is_file() else []
    )
    return old_flights, old_events


def _conform(table: pa.Table, schema: pa.Schema) -> pa.Table:
    """``table`` in ``schema``: columns it lacks (an older table) are added empty."""
    for column in schema:
        if column.name not in table.column_names:
            table = table.append_column(column, pa.nulls(len(table), column.type))
    return table.select(schema.names).cast(schema)


def write_tables(out: Path, flights: pa.Table, events: pa.Table) -> None:
    """Write both files, each to a temporary name first and then renamed into place."""
    out.mkdir(parents=True, exist_ok=True)
    for table, name in ((flights, FLIGHTS_FILE), (events, EVENTS_FILE)):
        tmp = out / (name + ".tmp")
        pq.write_table(table, tmp)
        tmp.replace(out / name)
