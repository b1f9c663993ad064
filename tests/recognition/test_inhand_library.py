"""The object library's command line: teach, list, rename, delete, recognise, bad input."""

from __future__ import annotations

import json

import numpy as np

from robots.inhand_library import main


def _run(capsys, *argv: str) -> tuple[int, dict | None, str]:
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def test_library_command_line(tmp_path, capsys) -> None:
    lib = str(tmp_path / "lib")
    code, out, _ = _run(capsys, "teach", lib, "--set", "cups", "--object", "cup-plain",
                        "--object", "cup-red-side", "--max-frames", "20")
    assert code == 0 and [o["name"] for o in out["objects"]] == ["cup-plain", "cup-red-side"]
    assert all(o["keyframes"] >= 2 for o in out["objects"])
    code, out, _ = _run(capsys, "teach", lib, "--set", "cups", "--object", "cup-blue-low",
                        "--as", "blue", "--max-frames", "20")
    assert code == 0 and out["objects"][-1]["name"] == "blue"
    code, out, _ = _run(capsys, "rename", lib, "blue", "cup-blue")
    assert [o["name"] for o in out["objects"]] == ["cup-plain", "cup-red-side", "cup-blue"]
    code, out, _ = _run(capsys, "recognise", lib, "--set", "cups", "--object", "cup-red-side",
                        "--iterations", "2", "--calibration-views", "3")
    assert code == 0 and out["held"] == "cup-red-side"
    # Held-out views for the per-cell likelihood scale: the set's objects only ("cup-blue" is
    # not a name of the set), cached beside the library.
    with np.load(tmp_path / "lib.calibration-3-10-0.npz") as z:
        assert z["names"].tolist() == ["cup-plain", "cup-red-side"] and z["vp0"].shape == (3, 2)
    code, _, err = _run(capsys, "recognise", lib, "--set", "cups", "--object", "cup-red-side",
                        "--calibration-views", "-1")
    assert code == 2 and "calibration-views" in err
    assert out["recognised"] in ("cup-plain", "cup-red-side", "cup-blue")
    assert abs(sum(out["probabilities"].values()) - 1) < 1e-3 and 1 <= len(out["iterations"]) <= 3
    code, out, _ = _run(capsys, "delete", lib, "cup-plain")
    assert [o["name"] for o in out["objects"]] == ["cup-red-side", "cup-blue"]
    code, out, _ = _run(capsys, "list", lib)
    assert [o["name"] for o in out["objects"]] == ["cup-red-side", "cup-blue"]


def test_library_command_line_errors(tmp_path, capsys) -> None:
    lib = str(tmp_path / "lib")
    for argv in (("list", lib),
                 ("teach", lib, "--set", "cups", "--object", "cup-teapot"),
                 ("teach", lib, "--set", "cups", "--as", "x"),
                 ("teach", lib, "--set", "spheres"),
                 ("delete", lib, "cup-plain")):
        code, out, err = _run(capsys, *argv)
        assert code == 2 and out is None and err.count("\n") == 1
    assert not (tmp_path / "lib").exists()
