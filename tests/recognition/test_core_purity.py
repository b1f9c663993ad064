"""core.recognition stays pure: importing it pulls in no simulator, web or viewer package."""

from __future__ import annotations

import subprocess
import sys


def test_core_recognition_imports_no_robot_or_web_packages() -> None:
    code = (
        "import sys, pkgutil, importlib, core.recognition as r\n"
        "for m in pkgutil.iter_modules(r.__path__):\n"
        "    importlib.import_module('core.recognition.' + m.name)\n"
        "bad = [m for m in ('pybullet', 'fastapi', 'uvicorn', 'viser') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
