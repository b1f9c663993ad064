"""The layers, enforced over the import graph: core <- robots <- {server, benchmarks}.

Every import in a package's source (module level or inside a function) is read with `ast`.
core imports none of robots, server, benchmarks; robots none of server, benchmarks; the
benchmarks use core and robots.episodes, never server (the two that measure the service,
`benchmarks.server` and `benchmarks.operator`, reach it over HTTP and start `nudge serve` as
a separate process: they import nothing from server either)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: package -> the top-level packages of this project it must not import
FORBIDDEN = {
    "core": {"robots", "server", "benchmarks", "web"},
    "robots": {"server", "benchmarks", "web"},
    "benchmarks": {"server", "web"},
}


def imports_of(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def test_layers_hold() -> None:
    offenders = []
    for package, forbidden in FORBIDDEN.items():
        files = list((ROOT / package).rglob("*.py"))
        assert len(files) > 5, package
        for path in files:
            offenders += [f"{path.relative_to(ROOT)} imports {name}"
                          for name in imports_of(path) if name.split(".")[0] in forbidden]
    assert offenders == []


def test_the_check_sees_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from server.sessions import Session\n    import robots.sim\n")
    assert imports_of(bad) == ["server.sessions", "robots.sim"]


def test_benchmarks_drive_the_episodes() -> None:
    """The benchmarks that push on the robot do it through robots.episodes."""
    for name in ("pipeline", "worlds"):
        mods = imports_of(ROOT / "benchmarks" / f"{name}.py")
        assert any(m.startswith("robots.episodes") for m in mods), name
