"""``amr-console bench [--json] [--only SECTION]``: the benchmark figures the issues ask for.

Each section is a module exposing ``run(quick: bool) -> dict[str, Any]``; the JSON output
merges the sections' dicts at the top level (keys must not collide). Each section's dict
carries ``<section>_inputs``, what its figures were measured on (:mod:`server.bench.inputs`).

A section that cannot run (its module does not import, or it raises
:class:`~server.errors.BenchError`, e.g. a real log missing from ``$AMR_SHARED_DATA``) is an
error: the other sections still run and print, then ``bench`` names every failed section
on stderr and exits 1. Nothing is skipped silently.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

from server.errors import BenchError

SECTIONS = {
    "mapping": "server.bench.mapping",
    "submaps": "server.bench.submaps",
    "laser": "server.bench.laser",
    "bus": "server.bench.bus",
    "scanmatch": "server.bench.scanmatch",
    "server": "server.bench.server",
    "sim": "server.bench.sim",
    "revisions": "server.bench.revisions",
    "control": "server.bench.control",
    "video": "server.bench.video",
    "console": "server.bench.console",
    "autonomy": "server.bench.autonomy",
    "autonomy_link": "server.bench.autonomy_link",
    "safety": "server.bench.safety",
    "localize": "server.bench.localize",
}


#: Exit code when a section could not run.
EXIT_SECTION_FAILED = 1


def _bench(args: argparse.Namespace) -> int:
    results: dict[str, Any] = {}
    failed: dict[str, str] = {}
    names = [args.only] if args.only else list(SECTIONS)
    for name in names:
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        try:
            module = importlib.import_module(SECTIONS[name])
            section = module.run(quick=args.quick)
        except (ImportError, BenchError) as exc:
            failed[name] = str(exc)
            print(f"bench: section {name} cannot run: {exc}", file=sys.stderr, flush=True)
            continue
        results.update(section)
        if not args.json:
            for key, value in section.items():
                print(f"{key}: {json.dumps(value)}")
    if args.json:
        print(json.dumps(results))
    if failed:
        print(f"bench: {len(failed)} section(s) could not run: {', '.join(failed)}", file=sys.stderr)
        return EXIT_SECTION_FAILED
    return 0


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register ``bench``."""
    p = sub.add_parser("bench", help="print benchmark figures (medians on this machine)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--only", choices=sorted(SECTIONS), help="run one section")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for tests)")
    p.set_defaults(func=_bench)
