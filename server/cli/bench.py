"""``amr-console bench [--json] [--only SECTION]``: the benchmark figures the issues ask for.

Each section is a module exposing ``run(quick: bool) -> dict[str, Any]``; the JSON output
merges the sections' dicts at the top level (keys must not collide). Sections whose module
is not there yet are skipped.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

SECTIONS = {
    "mapping": "server.bench.mapping",
    "laser": "server.bench.laser",
    "bus": "server.bench.bus",
    "scanmatch": "server.bench.scanmatch",
    "server": "server.bench.server",
    "sim": "server.bench.sim",
    "revisions": "server.bench.revisions",
}


def _bench(args: argparse.Namespace) -> int:
    results: dict[str, Any] = {}
    names = [args.only] if args.only else list(SECTIONS)
    for name in names:
        try:
            module = importlib.import_module(SECTIONS[name])
        except ModuleNotFoundError:
            continue
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        section = module.run(quick=args.quick)
        results.update(section)
        if not args.json:
            for key, value in section.items():
                print(f"{key}: {json.dumps(value)}")
    if args.json:
        print(json.dumps(results))
    return 0


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register ``bench``."""
    p = sub.add_parser("bench", help="print benchmark figures (medians on this machine)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--only", choices=sorted(SECTIONS), help="run one section")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for tests)")
    p.set_defaults(func=_bench)
