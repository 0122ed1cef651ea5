"""The import graph of fdi_service and sim_bridge: no circle, and imports run down the floors.

A *room* is a top-level module or sub-package of fdi_service (``replay``, ``estimation``, ...);
sim_bridge is one room. Every ``import`` and ``from ... import`` counts, at any depth (inside
functions too), except those under ``if TYPE_CHECKING:``, which never run.

The floors, lowest first (a room imports only rooms on lower floors):

0. config, threads, links, mavlink: settings, worker threads, sockets, the MAVLink codec;
1. model, logs: the airframe physics and linear model (eq. A-3); log-format facts;
2. estimation: the RAKF itself, pure numpy and its compiled kernels;
3. ingest, monitor_contract: messages -> samples on the filter's grid, the log readers; the
   contract every monitor keeps and the step it hands out;
4. identification, replay_batch: fitting an airframe's command path; the fast log route;
5. airframes, command_monitor: the loader that picks an airframe's format; the identified
   airframe's monitor;
6. monitor, outputs: the monitor the airframe calls for; alerts, reports, Rerun;
7. replay, rehearsal: a log through a monitor; the daemon's start-up self-check;
8. service, sim_bridge: the two programs (the daemon, the simulator);
9. evaluation: Monte Carlo, paper reproduction, benchmarks, scoring;
10. fleet: many logs at once;
11. commands: the ``fdi-service`` sub-commands and the install tools beside them;
12. cli: the ``fdi-service`` entry point.

An import that runs back up (to a room on the same or a higher floor) must be listed in
BACK_UP with its reason; the list is compared exactly, so a new one fails here and a removed
one must be struck off.
"""

from __future__ import annotations

import ast
import itertools
from collections import defaultdict
from collections.abc import Iterator, Mapping
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("fdi_service", "sim_bridge")

FLOORS: tuple[tuple[str, ...], ...] = (
    ("config", "threads", "links", "mavlink", "provenance"),
    ("model", "logs"),
    ("estimation",),
    ("ingest", "monitor_contract"),
    ("identification", "replay_batch"),
    ("airframes", "command_monitor"),
    ("monitor", "outputs"),
    ("replay", "rehearsal"),
    ("service", "sim_bridge"),
    ("evaluation",),
    ("fleet",),
    ("commands",),
    ("cli",),
)

# (from room, to room) -> why it may run back up. None today.
BACK_UP: dict[tuple[str, str], str] = {}


def _modules() -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's __init__)."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            found[".".join(parts)] = (path, is_package)
    return found


def _runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node of ``tree`` except the bodies of ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                stack.extend(child.orelse)
            else:
                stack.append(child)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _targets(node: ast.AST, module: str, is_package: bool, modules: Mapping) -> list[str]:
    """The dotted names an import statement loads: for ``from X import n``, the submodule X.n
    where n is one, else X (for the names X itself defines)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        source = ".".join([*base, node.module] if node.module else base)
    else:
        source = node.module or ""
    named = [f"{source}.{alias.name}" for alias in node.names]
    return [n if n in modules else source for n in named]


@cache
def module_graph() -> dict[str, frozenset[str]]:
    """Module -> the project modules it imports (a name that is not a module: its package)."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, (path, is_package) in modules.items():
        for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
            for target in _targets(node, name, is_package, modules):
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return {name: frozenset(targets) for name, targets in graph.items()}


def room_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "sim_bridge":
        return "sim_bridge"
    return parts[1] if len(parts) > 1 else "fdi_service"


def room_graph(modules: Mapping[str, frozenset[str]]) -> dict[str, dict[str, list[str]]]:
    """Room -> room it imports -> the module imports that make that edge."""
    rooms: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for source, targets in modules.items():
        for target in sorted(targets):
            a, b = room_of(source), room_of(target)
            if a != b:
                rooms[a][b].append(f"{source} -> {target}")
    return {a: dict(edges) for a, edges in rooms.items()}


def find_cycle(graph: Mapping[str, object]) -> list[str] | None:
    """One circle of ``graph`` (node -> iterable of nodes), as a path back to its start."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):  # type: ignore[call-overload]
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def floor_of() -> dict[str, int]:
    return {room: level for level, rooms in enumerate(FLOORS) for room in rooms}


def test_the_cycle_finder_finds_a_circle_and_the_parser_sees_imports_in_functions():
    assert find_cycle({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": ["b"], "b": ["c"], "d": ["a", "c"]}) is None
    graph = module_graph()
    assert "fdi_service.monitor" in graph["fdi_service.replay"]  # imported inside replay_log
    assert "fdi_service.estimation.supervisor" not in graph["fdi_service.estimation.compiled_step"]


def test_every_room_has_a_floor():
    rooms = {room_of(m) for m in module_graph()} - {"fdi_service"}
    placed = floor_of()
    assert rooms - placed.keys() == set(), "give the new room a floor in FLOORS"
    assert placed.keys() - rooms == set(), "a room in FLOORS no longer exists"


def test_no_circle_between_rooms():
    rooms = room_graph(module_graph())
    cycle = find_cycle(rooms)
    if cycle:
        steps = [f"{a} -> {b}: {rooms[a][b][0]}" for a, b in itertools.pairwise(cycle)]
        raise AssertionError("import circle between rooms:\n  " + "\n  ".join(steps))


def test_no_circle_between_modules():
    cycle = find_cycle(module_graph())
    assert cycle is None, "import circle between modules: " + " -> ".join(cycle or ())


def test_imports_run_down_the_floors_except_the_listed_ones():
    floors = floor_of()
    back_up = {}
    for a, edges in room_graph(module_graph()).items():
        for b, where in edges.items():
            if "fdi_service" not in (a, b) and floors[b] >= floors[a]:
                back_up[(a, b)] = where
    unexplained = {edge: where for edge, where in back_up.items() if edge not in BACK_UP}
    assert unexplained == {}, "imports that run back up (fix, or list in BACK_UP with a reason)"
    assert set(BACK_UP) - set(back_up) == set(), "listed in BACK_UP but no longer imported"
    assert all(reason.strip() for reason in BACK_UP.values())
