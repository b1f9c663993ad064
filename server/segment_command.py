"""`nudge segment LOG.json`: segment a log, return the JSON object DESIGN.md specifies."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from core.segmentation.api import segment
from core.segmentation.gibbs import GibbsConfig, ShapePrior
from core.segmentation.interaction_log import InteractionLog


def run_segment(args: argparse.Namespace) -> dict[str, Any]:
    """The result as a JSON-ready dict. Bad input raises ValueError (exit status 2)."""
    log = InteractionLog.load(args.log)
    if args.method != "gibbs":
        if args.visual:
            raise ValueError(f"--visual needs --method gibbs (the {args.method} baseline has none)")
        if args.prior is not None:
            raise ValueError(f"--prior needs --method gibbs and --visual, not {args.method}")
    if args.prior is not None and not args.visual:
        raise ValueError("--prior is only used with --visual")
    clue = getattr(args, "clue", None)
    if clue is not None and not args.visual:
        raise ValueError("--clue is only used with --visual")
    if args.samples < 1:
        raise ValueError("--samples must be at least 1")
    visual = None
    if args.visual:
        from core.segmentation.visual import builtin_prior, load_prior

        if log.positions is None:
            raise ValueError(f"{args.log}: --visual needs part positions in the log")
        if args.prior:
            visual = load_prior(args.prior)
            kind = "shape" if isinstance(visual, ShapePrior) else "compact"
            if clue is not None and clue != kind:
                raise ValueError(f"{args.prior} holds the {kind} clue, not --clue {clue}")
        else:
            visual = builtin_prior(clue=clue or "compact")
    config = GibbsConfig(n_samples=args.samples)
    res = segment(log, args.method, rng=np.random.default_rng(args.seed), config=config,
                  visual=visual)
    mi = None
    if res.mutual_information is not None:
        mi = [None if np.isnan(x) else round(float(x), 6) for x in res.mutual_information]
    return {
        "coassignment": np.round(res.coassignment, 6).tolist(),
        "consensus": [int(x) for x in res.consensus],
        "mutual_information": mi,
        "fowlkes_mallows": None if res.fowlkes_mallows is None else round(res.fowlkes_mallows, 6),
    }
