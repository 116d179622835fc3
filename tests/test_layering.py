"""The package layering of docs/architecture.md ("Rules"): ``server/`` imports neither
``haptics_bridge/`` nor viser; the bridge imports only the shared light layer ``server.protocol``,
which imports nothing else of ``server/``; importing the bridge loads neither MuJoCo nor
viser."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("mujoco", "viser", "mink", "qpsolvers", "daqp", "scipy")


def imported_modules(package: str) -> dict[str, set[str]]:
    """File (relative to the repository) → the absolute module names it imports (relative
    imports resolved against the file's package)."""
    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        names: set[str] = set()
        here = list(path.relative_to(ROOT).with_suffix("").parts)
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and (node.level or node.module):
                base = here[: len(here) - node.level] if node.level else []
                module = ".".join([*base, *([node.module] if node.module else [])])
                names.add(module)
                names.update(f"{module}.{a.name}" for a in node.names)
        out[str(path.relative_to(ROOT))] = names
    return out


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def test_server_imports_neither_the_bridge_nor_viser() -> None:
    bad = {
        f: sorted(n for n in names if _within(n, "haptics_bridge") or _within(n, "viser"))
        for f, names in imported_modules("server").items()
    }
    assert {f: n for f, n in bad.items() if n} == {}


def test_the_bridge_imports_only_the_shared_layer_of_server() -> None:
    bad = {
        f: sorted(
            n
            for n in names
            if _within(n, "server") and not _within(n, "server.protocol") and n != "server"
        )
        for f, names in imported_modules("haptics_bridge").items()
    }
    assert {f: n for f, n in bad.items() if n} == {}


def test_the_shared_layer_imports_nothing_else_of_server() -> None:
    """What the bridge imports of ``server/`` stays light: ``server.protocol`` imports only
    itself (and ``server/__init__.py`` is empty)."""
    assert (ROOT / "server" / "__init__.py").read_text().strip() == ""
    bad = {
        f: sorted(n for n in names if _within(n, "server") and not _within(n, "server.protocol"))
        for f, names in imported_modules("server/protocol").items()
    }
    assert {f: n for f, n in bad.items() if n} == {}


def test_importing_the_bridge_loads_neither_mujoco_nor_viser() -> None:
    modules = [
        "haptics_bridge",
        "haptics_bridge.__main__",
        "haptics_bridge.bridge",
        "haptics_bridge.devices",
        "server.protocol",
        "server.protocol.certs",
        "server.protocol.realtime",
        "server.protocol.recording",
    ]
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


CONTROL = (
    "server/control",
    "server/model",
    "server/ik",
    "server/safety",
    "server/sensing",
    "server/teleop",
)
"""The controller's modules: what decides the robot's next command, and the models it uses.
``server/loop/`` is the tick that wires a plant to them (it builds ``SimRobot`` and records
its truth), not one of them."""

LOOSE_MAX = 5
"""Modules at ``server/``'s top, outside any package (docs/architecture.md, "Layout")."""


def test_server_keeps_its_modules_in_packages() -> None:
    """At most ``LOOSE_MAX`` modules stay loose at ``server/``'s top (the entry points and the
    configuration); everything else sits in the package of its part of the data flow."""
    loose = sorted(p.name for p in (ROOT / "server").glob("*.py"))
    assert len(loose) <= LOOSE_MAX, loose
    assert {"__init__.py", "__main__.py", "pytest_plugin.py"} <= set(loose)


def test_no_two_modules_of_server_share_a_name() -> None:
    """A module's name says which it is (``server/commands.py`` beside
    ``server/protocol/commands.py`` was two places to look for one thing)."""
    seen: dict[str, list[str]] = {}
    for path in (ROOT / "server").rglob("*.py"):
        if path.name not in ("__init__.py", "__main__.py"):
            seen.setdefault(path.name, []).append(str(path.relative_to(ROOT)))
    assert {name: paths for name, paths in seen.items() if len(paths) > 1} == {}


def test_the_controller_never_imports_the_plant() -> None:
    """The controller sees the plant only through ``server.control.robot_interface.Robot``:
    none of its modules imports ``server.plant`` (the simulation, the FBG simulator, the
    patient), nor the simulation's old home ``server.sim``."""
    files = {
        f: names
        for f, names in imported_modules("server").items()
        if any(f == c or f.startswith(c + "/") for c in CONTROL)
    }
    assert {"server/ik/solver.py", "server/control/arm.py"} <= files.keys(), "the scan sees them"
    bad = {
        f: sorted(n for n in names if _within(n, "server.plant") or _within(n, "server.sim"))
        for f, names in files.items()
    }
    assert {f: n for f, n in bad.items() if n} == {}


def test_the_controller_never_imports_what_runs_it() -> None:
    """The data flows one way: the tick (``server/loop/``), the bus and the page's adapter
    (``server/app/``), the evaluation and the client use the controller, never the reverse;
    so an ``ArmController`` runs on any robot and under any driver."""
    users = ("server.loop", "server.app", "server.eval", "server.client")
    bad = {
        f: sorted(n for n in names if any(_within(n, u) for u in users))
        for f, names in imported_modules("server").items()
        if any(f == c or f.startswith(c + "/") for c in CONTROL)
    }
    assert {f: n for f, n in bad.items() if n} == {}


MAX_LINES = 450
"""The longest module in ``server/`` (issue #28: a module that fits in one reading)."""


def test_no_module_of_server_is_longer_than_max_lines() -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for p in (ROOT / "server").rglob("*.py")
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


def test_the_kernels_import_only_numpy_and_numba() -> None:
    """``server/kernels/`` is maths on arrays: numpy, numba, a few modules of the standard
    library (math, time, typing, collections), and itself; never MuJoCo, mink or another
    part of ``server/``."""
    allowed = ("numpy", "numba", "math", "time", "typing", "collections", "__future__")
    files = {
        f: names
        for f, names in imported_modules("server").items()
        if f.startswith("server/kernels/")
    }
    assert {"server/kernels/qp.py", "server/kernels/geometry.py"} <= files.keys()
    bad = {
        f: sorted(
            n
            for n in names
            if not _within(n, "server.kernels") and not any(_within(n, a) for a in allowed)
        )
        for f, names in files.items()
    }
    assert {f: n for f, n in bad.items() if n} == {}
