"""`cict bench --json [--only NAME[,NAME]] [--quick]`: hot-path timings as one JSON object."""

from __future__ import annotations

import argparse
import importlib
import json
import sys


def available() -> dict:
    from cict_jax.benchmarks import BENCHMARK_MODULES

    out = {}
    for module in BENCHMARK_MODULES:
        try:
            out.update(importlib.import_module(module).BENCHMARKS)
        except ImportError as err:  # a module whose optional parts are absent
            print(f"bench: skipping {module}: {err}", file=sys.stderr)
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench",
        help="benchmark the hot paths; prints one JSON object",
        description=(
            "Time the jitted hot paths (medians over repetitions after warm-up, compilation "
            "excluded) at the paper configuration and print one JSON object with the machine "
            "description. Benchmarks: " + ", ".join(sorted(available()))
        ),
    )
    p.add_argument("--json", action="store_true", help="print JSON only (no progress lines)")
    p.add_argument("--only", default=None, help="comma-separated benchmark names")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax.benchmarks.common import machine

    benches = available()
    names = list(benches) if not args.only else [n.strip() for n in args.only.split(",")]
    unknown = [n for n in names if n not in benches]
    if unknown:
        raise ValueError(
            f"--only: unknown benchmark(s) {unknown}; expected some of {sorted(benches)}"
        )
    result = {"machine": machine(), "quick": bool(args.quick)}
    for name in names:
        if not args.json:
            print(f"bench: {name} ...", file=sys.stderr)
        result.update(benches[name](args.quick))
    print(json.dumps(result, indent=2))
    return 0
