"""MonitorSteps -> Rerun (rerun-sdk 0.41): live viewer and/or .rrd file.

One logger for every monitor: the monitor's :class:`~fdi_service.monitor_contract.PlotLayout`
names the series it draws, lays out the views, and fills each step's rows (the RAKF's are the
paper's figures, ``fdi_service.monitor.rakf_layout``; an identified airframe's the command
path's, ``fdi_service.command_monitor.command_path_layout``). Every recording also has, on two
timelines, ``step`` (monitor step) and ``time`` (seconds since the first step, as a duration):

- ``supervisor/mode``: the monitor's state (Fig. B-1) as a state timeline;
- ``events``: detections, isolations, clears, dropped streams and restarts as text logs;
- the recording property ``provenance`` (``/__properties/provenance``): the version, the
  airframe and its file's SHA-256 (fdi_service.provenance), in every segment.

Series are buffered and sent as columns every ``flush_steps`` steps (one ``send_columns`` per
entity instead of one ``log`` call per value), which keeps an hour-long replay cheap.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fdi_service.config import ConfigError, section_to_dataclass
from fdi_service.monitor_contract import Panel, Plot, PlotLayout
from fdi_service.outputs.paths import OutputPathError

MODE_COLORS = {
    "nominal": (80, 170, 80),
    "isolating": (230, 170, 40),
    "sensor_fault": (220, 60, 60),
    "actuator_fault": (160, 60, 220),
}
_LEVELS = {"detected": "WARN", "isolated": "CRITICAL", "cleared": "INFO"}


@dataclass(frozen=True)
class RerunConfig:
    """The [rerun] section of the configuration."""

    application_id: str = "fdi-service"
    flush_steps: int = 50
    serve_bind: str = "127.0.0.1"
    serve_port: int = 9876
    server_memory_limit: str = "64MiB"
    connect_url: str = "rerun+http://127.0.0.1:9876/proxy"
    spawn_port: int = 9876
    segment_minutes: float = 10.0  # `save`: a new .rrd every this much flight time; 0 = one file

    def validate(self) -> None:
        if not (isinstance(self.segment_minutes, int | float) and self.segment_minutes >= 0):
            raise ConfigError(
                "rerun.segment_minutes", self.segment_minutes, "must be minutes >= 0 (0: one file)"
            )
        if not 1 <= self.flush_steps <= 10_000:
            raise ConfigError("rerun.flush_steps", self.flush_steps, "must be 1..10000")
        for key in ("serve_port", "spawn_port"):
            if not 1 <= getattr(self, key) <= 65535:
                raise ConfigError(f"rerun.{key}", getattr(self, key), "must be a TCP port")
        limit = self.server_memory_limit.strip()
        if not limit or not (limit[0].isdigit() or limit.endswith("%")):
            raise ConfigError(
                "rerun.server_memory_limit", limit, "must be a size like '64MiB' or '10%'"
            )
        if not self.connect_url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ConfigError(
                "rerun.connect_url", self.connect_url, "must be a rerun+http:// gRPC url"
            )


def _view(plot: Plot) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=plot.origin, name=plot.title)


def _container(panel: Panel) -> rrb.Container | rrb.View:
    """A panel's views: one view alone as itself, else a grid or a row."""
    views = [_view(plot) for plot in panel.plots]
    if panel.columns:
        return rrb.Grid(*views, grid_columns=panel.columns, name=panel.title or None)
    if len(views) == 1:
        return views[0]
    return rrb.Horizontal(*views, name=panel.title or None)


def layout_blueprint(layout: PlotLayout) -> rrb.Blueprint:
    """Top: is something wrong (the layout's overview; the monitor state, the events and the
    layout's views beside it). Below: the layout's panels, one row each."""
    side = rrb.Vertical(
        rrb.StateTimelineView(origin="supervisor", name="Monitor state"),
        rrb.TextLogView(origin="events", name="Events"),
        *[_view(plot) for plot in layout.beside],
    )
    top = rrb.Horizontal(_container(layout.overview), side, column_shares=[2, 1])
    rows = [top, *[_container(panel) for panel in layout.panels]]
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=list(layout.row_shares)), collapse_panels=True
    )


class RerunLogger:
    """Logs MonitorSteps to one Rerun recording, laid out and filled as ``layout`` says (the
    monitor's ``plot_layout``), with the sinks asked for.

    ``save``: an .rrd path. ``spawn``: start a local viewer. ``serve``: a gRPC server the viewer
    connects to, buffering at most ``server_memory_limit`` (bounded for onboard use).
    ``connect``: push to a running viewer at that url. Several may be combined.
    ``provenance`` (fdi_service.provenance.Provenance) is sent as a recording property.
    A ``save`` path that cannot be created raises OutputPathError naming ``save_option``.
    """

    def __init__(
        self,
        config: RerunConfig | None = None,
        *,
        layout: PlotLayout,
        save: str | Path | None = None,
        spawn: bool = False,
        serve: bool = False,
        connect: str | None = None,
        provenance: Any = None,
        save_option: str = "--rerun save:",
    ) -> None:
        self.config = config or RerunConfig()
        self.save_option = save_option  # how the command line named ``save``, for its errors
        self.provenance = provenance
        self.layout = layout
        self.rec = rr.RecordingStream(self.config.application_id)
        self.rec.set_log_time_enabled(False)  # log time is not data time in a replay
        self.blueprint = layout_blueprint(layout)
        self.serve_url: str | None = None
        self.save = None if save is None else Path(save)
        self.segments: list[Path] = []  # .rrd files written so far (the last one open)
        self._segment_s = 60.0 * self.config.segment_minutes
        self._set_sinks(save, spawn, serve, connect)
        self._log_styles()
        self._log_provenance()
        self._rows: dict[str, list[np.ndarray]] = {}
        self._steps: list[int] = []
        self._times: list[float] = []
        self._origin: float | None = None
        self._mode: str | None = None
        self._stale: frozenset[str] = frozenset()
        self._closed = False

    @classmethod
    def from_config(cls, section: Mapping[str, Any] | None, **kwargs: Any) -> RerunLogger:
        config = section_to_dataclass(RerunConfig, dict(section or {}), "rerun")
        return cls(config, **kwargs)

    # ----------------------------------------------------------------- sinks
    def _set_sinks(self, save: Any, spawn: bool, serve: bool, connect: str | None) -> None:
        cfg = self.config
        sinks: list[Any] = []
        if save is not None:
            self.segments.append(Path(save))
            sinks.append(rr.FileSink(str(save)))
        if serve:
            sinks.append(
                rr.GrpcServerSink(
                    bind_ip=cfg.serve_bind,
                    port=cfg.serve_port,
                    server_memory_limit=cfg.server_memory_limit,
                )
            )
            self.serve_url = f"rerun+http://{cfg.serve_bind}:{cfg.serve_port}/proxy"
        if spawn:
            rr.spawn(port=cfg.spawn_port, connect=False, server_memory_limit="256MiB")
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.spawn_port}/proxy"))
        if connect is not None:
            sinks.append(rr.GrpcSink(connect or cfg.connect_url))
        if not sinks:
            raise ValueError("RerunLogger needs at least one of save, spawn, serve, connect")
        if save is None or len(sinks) > 1:
            self._segment_s = 0.0  # a viewer's stream is not cut; segments only for `save` alone
        try:
            self.rec.set_sinks(*sinks)
        except RuntimeError as exc:  # what no check beforehand foresees (/proc, a full disk)
            if save is None or "file" not in str(exc).lower():
                raise
            raise OutputPathError(self.save_option, save, f"cannot be written ({exc})") from None
        # the layout once the sinks are open, not with them: a blueprint handed to a set_sinks
        # that fails is dropped by rerun with a warning on stderr, after our error
        self.rec.send_blueprint(self.blueprint, make_active=False, make_default=True)
        if self._segment_s > 0:
            self.blueprint.save(self.config.application_id, str(blueprint_path(Path(save))))

    def _next_segment(self) -> None:
        """Finish the current .rrd (its footer is written, so it verifies) and start the next,
        with the styles again so that each segment opens on its own. The layout is not sent
        again: rerun-sdk 0.41 keeps every blueprint stream it is given alive (two threads and
        about 1 MB each), which grew the process by 13 MB in 3 hours; later segments open with
        the layout of ``blueprint_path`` (written once) or of the first segment."""
        self.flush()
        assert self.save is not None
        path = segment_path(self.save, len(self.segments))
        self.segments.append(path)
        self.rec.set_sinks(rr.FileSink(str(path)))
        self._log_styles()
        self._log_provenance()
        self._mode = None  # the new file starts with the current state
        self._stale = frozenset()

    def _log_styles(self) -> None:
        for lines in self.layout.lines:
            colors = [list(c) for c in lines.colors] or None
            style = rr.SeriesLines(names=list(lines.names), colors=colors)
            self.rec.log(lines.entity, style, static=True)
        self._log_mode_styles()

    def _log_provenance(self) -> None:
        """What made the recording, as its ``provenance`` property (a missing hash is left out:
        an airframe identified in memory has no file)."""
        if self.provenance is not None:
            self.rec.send_property("provenance", rr.AnyValues(**self.provenance.as_dict()))

    def _log_mode_styles(self) -> None:
        """The monitor state's names and colours (every recording has the timeline)."""
        self.rec.log(
            "supervisor/mode",
            rr.StateConfiguration(
                values=list(MODE_COLORS),
                labels=list(MODE_COLORS),
                colors=list(MODE_COLORS.values()),
            ),
            static=True,
        )

    # ----------------------------------------------------------------- steps
    def log_step(self, monitor_step: Any) -> None:
        """Buffer one step's series; events and state changes go out at once."""
        j, t = self._begin(monitor_step)
        for entity, values in self.layout.rows(monitor_step).items():
            self._row(entity, values)
        self._events(monitor_step, j, t)
        self._end()

    def _begin(self, monitor_step: Any) -> tuple[int, float]:
        """The step's index and time on the recording's clock (a new segment when due)."""
        if self._origin is None:
            self._origin = monitor_step.time_s
        t = monitor_step.time_s - self._origin
        if self._segment_s > 0 and t >= self._segment_s * len(self.segments):
            self._next_segment()
        j = int(monitor_step.step.step)
        self._steps.append(j)
        self._times.append(t)
        return j, t

    def _end(self) -> None:
        if len(self._steps) >= self.config.flush_steps:
            self.flush()

    def _row(self, entity: str, values: Any) -> None:
        self._rows.setdefault(entity, []).append(np.asarray(values, dtype=float))

    def _at(self, j: int, t: float) -> None:
        self.rec.set_time("step", sequence=j)
        self.rec.set_time("time", duration=t)

    def _events(self, monitor_step: Any, j: int, t: float) -> None:
        result = monitor_step.step
        mode = str(result.mode)
        if mode != self._mode:
            self._at(j, t)
            self.rec.log("supervisor/mode", rr.StateChange(state=mode))
            self._mode = mode
        for event in result.events:
            self._at(j, t)
            text = self.layout.event_text(event)
            self.rec.log("events", rr.TextLog(text, level=_LEVELS.get(event.type, "INFO")))
        stale = frozenset(monitor_step.stale)
        if stale != self._stale:
            self._at(j, t)
            label = self.layout.label
            for channel in sorted(stale - self._stale):
                self.rec.log(
                    "events", rr.TextLog(f"stream dropped: {label(channel)}", level="WARN")
                )
            for channel in sorted(self._stale - stale):
                self.rec.log("events", rr.TextLog(f"stream back: {label(channel)}", level="INFO"))
            self._stale = stale
        if monitor_step.restart is not None:
            self._at(j, t)
            self.rec.log(
                "events", rr.TextLog(f"filter restarted ({monitor_step.restart})", level="WARN")
            )

    def flush(self) -> None:
        """Send the buffered series as columns."""
        if not self._steps:
            return
        indexes = [
            rr.TimeColumn("step", sequence=np.asarray(self._steps, dtype=np.int64)),
            rr.TimeColumn("time", duration=np.asarray(self._times, dtype=float)),
        ]
        for entity, rows in self._rows.items():
            self.rec.send_columns(
                entity, indexes=indexes, columns=rr.Scalars.columns(scalars=np.vstack(rows))
            )
        self._rows.clear()
        self._steps.clear()
        self._times.clear()

    def close(self) -> None:
        """Flush everything and finish the recording (the .rrd is complete after this)."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        self.rec.flush()
        self.rec.disconnect()


def segment_path(save: Path, index: int) -> Path:
    """Segment ``index`` of ``--rerun save:PATH``: PATH itself, then PATH-stem.001.rrd, ..."""
    if index == 0:
        return save
    return save.with_name(f"{save.stem}.{index:03d}{save.suffix or '.rrd'}")


def blueprint_path(save: Path) -> Path:
    """The layout of a segmented ``--rerun save:PATH``, for any segment: PATH-stem.rbl."""
    return save.with_suffix(".rbl")
