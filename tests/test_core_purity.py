"""core/ never imports the robot, web or 3-D view libraries."""

import ast
from pathlib import Path

FORBIDDEN = {"pybullet", "pybullet_data", "fastapi", "uvicorn", "viser", "starlette"}


def test_core_imports_no_embodiment_or_web_library():
    root = Path(__file__).resolve().parent.parent / "core"
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not offenders
    assert len(list(root.rglob("*.py"))) > 10
