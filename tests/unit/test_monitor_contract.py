"""Both monitors keep the one contract (fdi_service.monitor_contract), and nothing outside the
monitor's factory asks which kind of monitor it has."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from fdi_service.config import load_config, with_airframe
from fdi_service.monitor import make_monitor
from fdi_service.monitor_contract import FaultMonitor, PlotLayout, Rehearsal

ROOT = Path(__file__).resolve().parents[2] / "fdi_service"
MEMBERS = ("feed", "tick", "flush", "note_frames", "close_steps_early", "stats")


@pytest.fixture(scope="module", params=["zagi", "carbonz"])
def monitor(request) -> FaultMonitor:
    config = with_airframe(load_config(), request.param)
    config["kernels"] = {**config.get("kernels", {}), "logs": "numpy"}  # no kernels to load
    return make_monitor(config)


def test_each_monitor_keeps_every_member_of_the_contract(monitor):
    assert isinstance(monitor, FaultMonitor)
    for name in MEMBERS:
        assert callable(getattr(monitor, name)), name
    assert monitor.channel_names and all(isinstance(n, str) for n in monitor.channel_names)
    assert monitor.input_names and all(isinstance(n, str) for n in monitor.input_names)
    assert isinstance(monitor.wanted_messages, frozenset) and monitor.wanted_messages
    assert isinstance(monitor.batch_route, bool)
    assert monitor.rehearsal is None or isinstance(monitor.rehearsal, Rehearsal)
    layout = monitor.plot_layout
    assert isinstance(layout, PlotLayout)
    entities = [lines.entity for lines in layout.lines]
    assert len(entities) == len(set(entities))
    plotted = [p.origin for panel in (layout.overview, *layout.panels) for p in panel.plots]
    plotted += [p.origin for p in layout.beside]
    for origin in plotted:  # every view shows something the rows fill
        assert any(e == origin or e.startswith(origin + "/") for e in entities), origin
    assert len(layout.row_shares) == 1 + len(layout.panels)
    assert monitor.tick(0.0) == [] and monitor.flush() == []  # nothing fed, nothing to close
    stats = monitor.stats()
    assert stats["steps"] == 0 and stats["frames"] == 0
    monitor.note_frames(frames=3, bad_frames=1)
    assert (monitor.stats()["frames"], monitor.stats()["bad_frames"]) == (3, 1)


def test_the_monitors_differ_by_what_they_declare():
    zagi = make_monitor(with_airframe(load_config(), "zagi"))
    carbonz = make_monitor(with_airframe(load_config(), "carbonz"))
    assert zagi.rehearsal is not None and carbonz.rehearsal is None
    assert carbonz.batch_route is False
    assert "airspeed" in carbonz.channel_names and "theta" in zagi.channel_names
    assert "aileron_right" in carbonz.input_names


def _shell_modules() -> list[Path]:
    """Every module of fdi_service but the two monitors and the contract itself."""
    mine = {"monitor.py", "command_monitor.py", "monitor_contract.py"}
    return [p for p in sorted(ROOT.rglob("*.py")) if p.relative_to(ROOT).as_posix() not in mine]


def _questions(tree: ast.AST) -> list[str]:
    """isinstance/type/hasattr/getattr calls whose subject is a monitor, and any use of the
    names that tell the monitors apart."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in ("CommandMonitor", "is_identified"):
            found.append(node.id)
        if isinstance(node, ast.alias) and node.name in ("CommandMonitor", "is_identified"):
            found.append(node.name)
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.args):
            continue
        if node.func.id in ("isinstance", "type", "hasattr", "getattr"):
            subject = ast.unparse(node.args[0])
            if "monitor" in subject.lower():
                found.append(ast.unparse(node))
    return found


def test_no_shell_asks_which_kind_of_monitor_it_has():
    asked = {}
    for path in _shell_modules():
        questions = _questions(ast.parse(path.read_text(), str(path)))
        if questions:
            asked[path.relative_to(ROOT).as_posix()] = questions
    assert asked == {}


def test_the_question_finder_finds_the_old_questions():
    old = (
        "fast = type(monitor) is Monitor and monitor.compiled\n"
        "if hasattr(self.monitor, 'note_frames'): pass\n"
        "from fdi_service.command_monitor import CommandMonitor\n"
    )
    assert len(_questions(ast.parse(old))) == 3  # type(), hasattr() and the import
