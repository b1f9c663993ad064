"""The `nudge` command line: serve, segment, bench, reperceive, library.

Errors the user can fix (a malformed log, a bad flag) print one line on stderr and exit with
status 2; nothing is written in that case.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence

#: `nudge bench NAME` -> the module that runs it. Each module has
#: `add_arguments(parser)` and `run(args) -> dict` (the one JSON shape of DESIGN.md).
BENCHES = {
    "segmentation": "benchmarks.segmentation",
    "speed": "benchmarks.speed",
    "pipeline": "benchmarks.pipeline",
    "recognition": "benchmarks.recognition",
    "selection": "benchmarks.selection",
    "visual": "benchmarks.visual",
    "server": "benchmarks.server",
    "operator": "benchmarks.operator",
    "mi": "benchmarks.mi",
    "runner": "benchmarks.runner_bench",
}


class UsageError(Exception):
    """A problem with the user's input: reported as one line, exit status 2."""


def _fail(message: str) -> int:
    print(f"nudge: error: {message}", file=sys.stderr)
    return 2


def _add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the dashboard with a robot (default: simulated)")
    p.add_argument("--host", default=None, help="API host (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="API port (default 8000)")
    p.add_argument("--viser-port", type=int, default=None, help="3-D view port (default 8080)")
    p.add_argument("--db", default=None, help="SQLite file (default: under the user's data folder)")
    p.add_argument("--robot", default=None, help="'sim' or a 'module:Class' driver")
    p.add_argument("--scene", default=None, help="scene for the simulated robot: a built-in name "
                   "(cluster4, ...) or a scene file (nudge.scene/1, .json)")
    p.add_argument("--seed", type=int, default=None)


def _add_segment(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("segment", help="segment an interaction log, print JSON")
    p.add_argument("log", help="interaction log (JSON, nudge.interaction-log/1)")
    p.add_argument("--method", choices=["gibbs", "pairwise", "rigid"], default="gibbs")
    p.add_argument("--samples", type=int, default=400, help="posterior samples (gibbs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--visual", action="store_true", help="multiply in the spatial likelihood")
    p.add_argument("--prior", default=None, help="visual prior JSON (sigma, v; or a shape prior)")
    p.add_argument("--clue", choices=["compact", "shape"], default=None,
                   help="with --visual and no --prior: the paper's clue (compact, default) or "
                        "each object its own covariance (shape)")


def _add_reperceive(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reperceive", help="re-run perception on a recording -> a new log")
    p.add_argument("recording")
    p.add_argument("--radius", type=float, default=None, help="part radius in metres")
    p.add_argument("--out", default=None, help="write the log here (default: stdout)")


def _add_operators(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("operators", help="named operators: add (prints a token), revoke, list")
    ops = p.add_subparsers(dest="op", required=True)
    for name, what in (("add", "a new operator; prints their token once"),
                       ("revoke", "revoke an operator's token")):
        q = ops.add_parser(name, help=what)
        q.add_argument("name", help="the operator's name (letters, digits, . _ -)")
        q.add_argument("--db", default=None, help="SQLite file (default: the server's)")
    q = ops.add_parser("list", help="list the operators")
    q.add_argument("--db", default=None, help="SQLite file (default: the server's)")


def _operators(args: argparse.Namespace) -> int:
    import re
    from pathlib import Path

    from server.db import Store
    from server.sessions.audit import ADMIN, new_token, token_hash
    from server.settings import default_data_dir

    db = Path(args.db) if args.db else default_data_dir() / "nudge.sqlite3"
    if args.op != "add" and not db.exists():
        raise ValueError(f"no database at {db}")
    store = Store(db)
    try:
        if args.op == "list":
            for o in store.operators():
                print(f"{o['name']}\t{'revoked' if o['revoked'] else 'active'}")
            return 0
        if not re.fullmatch(r"[A-Za-z0-9._-]{1,64}", args.name) or args.name in (ADMIN, "auto", "anonymous"):
            raise ValueError(f"bad operator name {args.name!r}: 1-64 letters, digits, . _ -, "
                             "not admin, auto or anonymous")
        if args.op == "add":
            token = new_token()
            store.add_operator(args.name, token_hash(token))
            print(token)
        else:
            store.revoke_operator(args.name)
            print(f"revoked {args.name}", file=sys.stderr)
    finally:
        store.close()
    return 0


def _add_sweeps(sub: argparse._SubParsersAction) -> None:
    from benchmarks.sweeps import add_arguments

    add_arguments(sub.add_parser("sweeps", help="list stored benchmark sweeps, or show one's "
                                 "JSON summary (nudge sweeps show ID)"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nudge", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_serve(sub)
    _add_segment(sub)
    _add_reperceive(sub)
    _add_sweeps(sub)
    _add_operators(sub)
    lib = sub.add_parser("library", help="the recognition object library: teach, list, rename, "
                         "delete, recognise (nudge library -h)", add_help=False)
    lib.add_argument("rest", nargs=argparse.REMAINDER, help="the library command and its flags")
    b = sub.add_parser("bench", help="run an experiment, print one JSON summary")
    b.add_argument("name", choices=sorted(BENCHES))
    b.add_argument("rest", nargs=argparse.REMAINDER, help="the experiment's own flags")
    return parser


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def _bench(name: str, rest: list[str]) -> int:
    module = importlib.import_module(BENCHES[name])
    parser = _Parser(prog=f"nudge bench {name}")
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    summary = module.run(args)
    json.dump(summary, sys.stdout)
    sys.stdout.write("\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    parser.__class__ = _Parser
    for action in parser._subparsers._group_actions:  # type: ignore[union-attr]
        for sp in action.choices.values():
            sp.__class__ = _Parser
    try:
        args = parser.parse_args(argv)
        if args.command == "segment":
            from server.segment_command import run_segment

            result = run_segment(args)
            json.dump(result, sys.stdout)
            sys.stdout.write("\n")
            return 0
        if args.command == "bench":
            return _bench(args.name, args.rest)
        if args.command == "sweeps":
            from benchmarks.sweeps import command as sweeps_command

            return sweeps_command(args)
        if args.command == "serve":
            from server.main import serve

            return serve(args)
        if args.command == "library":
            from robots.inhand_library import main as library_main

            return library_main(args.rest, prog="nudge library")
        if args.command == "operators":
            return _operators(args)
        if args.command == "reperceive":
            from robots.reperceive import run_reperceive

            return run_reperceive(args)
    except UsageError as exc:
        return _fail(str(exc))
    except ValueError as exc:
        return _fail(str(exc))
    except FileNotFoundError as exc:
        return _fail(f"no such file: {exc.filename}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
