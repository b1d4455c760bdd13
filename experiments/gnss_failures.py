"""Were a closed-loop run's failures where the GPS read the car far from where it was?

G crops the route map around the GPS position, so a large GPS error shifts the route it is
shown. The error has its own random stream in the world (``sim.world.gnss_error_track``), the
same whatever the car does, so any finished ``cict drive`` run can be checked afterwards from
its ``run.json`` and ``episodes.jsonl``, without driving again:

    python -m experiments.gnss_failures --run runs/nocrash_train [--window-s 5] [--out DIR]

For every failed episode it gives the GPS position error (metres, world frame, the correlated
part) at the end and its largest value over the last ``--window-s`` seconds. It compares the
share of failures whose window reached the run's 90th percentile of the error (over every step
of every episode) with the share of all windows of every episode that reached it: what the
failures would show if the GPS had nothing to do with them.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

PERCENTILE = 90.0


def episode_error_norms(spec, town_config, time_s: float, gnss_config=None,
                        dt: float = 0.05, town=None) -> np.ndarray:
    """|GPS position error| (metres) at every step of the episode ``spec`` that lasted
    ``time_s`` seconds, from its initial world: (round(time_s / dt) + 1,). ``town``: the
    episode's town when already generated."""
    from cict_jax.sim import suites
    from cict_jax.sim import world as world_lib

    state = suites.make_world(spec, town_config, dt=dt, gnss=gnss_config, town=town)
    track = world_lib.gnss_error_track(state, round(time_s / dt))
    return np.hypot(track[:, 0], track[:, 1])


def trailing_max(values: np.ndarray, window: int) -> np.ndarray:
    """(N,) the largest of ``values`` over each step and the ``window - 1`` before it."""
    values = np.asarray(values, np.float64)
    if window < 1:
        raise ValueError(f"window: expected >= 1 steps, got {window}")
    padded = np.concatenate([np.full(window - 1, -np.inf), values])
    return np.lib.stride_tricks.sliding_window_view(padded, window).max(axis=1)


def analyse(records: list[dict], norms: Mapping[str, np.ndarray], window: int) -> dict:
    """The failures against the GPS error (module docstring); ``norms`` maps each record's
    episode id to its per-step errors (:func:`episode_error_norms`), ``window`` in steps."""
    every = np.concatenate([norms[r["episode_id"]] for r in records])
    threshold = float(np.percentile(every, PERCENTILE))
    windows = np.concatenate([trailing_max(norms[r["episode_id"]], window) for r in records])
    failures = []
    for r in records:
        if r["success"]:
            continue
        n = norms[r["episode_id"]]
        detail = r.get("collision_detail") or {}
        failures.append({
            "episode_id": r["episode_id"],
            "failure": r["failure"],
            "collision_type": detail.get("type"),
            "error_at_end_m": float(n[-1]),
            "window_max_m": float(n[-window:].max()),
        })
    # A run with exact GPS (``--gnss-noise-scale 0``) has no error to reach.
    reached = [threshold > 0 and f["window_max_m"] >= threshold for f in failures]
    return {
        "episodes": len(records),
        "window_steps": window,
        "threshold_m": threshold,
        "median_error_m": float(np.median(every)),
        "failures": failures,
        "failures_reaching_threshold": int(sum(reached)),
        "failure_share_reaching_threshold": float(np.mean(reached)) if failures else 0.0,
        "window_share_reaching_threshold": float(np.mean(windows >= threshold))
        if threshold > 0 else 0.0,
    }


def markdown(result: dict, window_s: float) -> str:
    lines = [
        f"GPS error over {result['episodes']} episodes: median {result['median_error_m']:.2f} m, "
        f"{PERCENTILE:.0f}th percentile {result['threshold_m']:.2f} m.",
        "",
        f"| episode | failure | collision | GPS error at the end (m) | largest in the last "
        f"{window_s:g} s (m) |",
        "| --- | --- | --- | ---: | ---: |",
    ]
    for f in result["failures"]:
        lines.append(f"| {f['episode_id']} | {f['failure']} | {f['collision_type'] or ''} | "
                     f"{f['error_at_end_m']:.2f} | {f['window_max_m']:.2f} |")
    if result["threshold_m"] == 0:
        return "\n".join(lines + ["", "The run's GPS was exact."]) + "\n"
    lines += [
        "",
        f"{result['failures_reaching_threshold']} of {len(result['failures'])} failures "
        f"({100 * result['failure_share_reaching_threshold']:.0f} %) reached the "
        f"{PERCENTILE:.0f}th percentile within the window; of all windows of every episode, "
        f"{100 * result['window_share_reaching_threshold']:.0f} % did.",
    ]
    return "\n".join(lines) + "\n"


def run_analysis(run_dir: str | Path, window_s: float = 5.0) -> dict:
    """:func:`analyse` of the ``cict drive`` output directory ``run_dir``."""
    from cict_jax.closed_loop import episodes, runner
    from cict_jax.commands.drive import dataset_towns
    from cict_jax.sim import gnss as gnss_lib
    from cict_jax.sim import suites
    from cict_jax.sim import town as town_lib

    run_dir = Path(run_dir)
    try:
        settings = json.loads((run_dir / "run.json").read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"--run {run_dir}: no run.json (not a `cict drive` output)"
                                ) from None
    records = runner.read_episodes(run_dir / "episodes.jsonl")
    if not records:
        raise ValueError(f"--run {run_dir}: episodes.jsonl holds no episodes")
    train_towns, _, town_config = dataset_towns(settings["dataset"])
    tasks = tuple(settings["tasks"]) if settings.get("tasks") else None
    specs = {s.episode_id: s for s in suites.episode_specs(
        settings["suite"], settings["towns"], settings["episodes_per_task"], train_towns,
        seed=settings["seed"], tasks=tasks, route_length=settings.get("route_length"))}
    unknown = [r["episode_id"] for r in records if r["episode_id"] not in specs]
    if unknown:
        raise ValueError(f"{run_dir / 'episodes.jsonl'}: episodes {unknown[:3]} are not of the "
                         "run's suite")
    scale = float(settings.get("gnss_noise_scale", 1.0))
    gnss = None if scale == 1.0 else gnss_lib.scaled(gnss_lib.GnssConfig(), scale)
    dt = episodes.ClockConfig().dt  # the runner's world step
    towns = {}  # one generation per town, as the runner caches them
    norms = {}
    for r in records:
        spec = specs[r["episode_id"]]
        if spec.town_seed not in towns:
            towns[spec.town_seed] = town_lib.generate_town(spec.town_seed, town_config)
        norms[r["episode_id"]] = episode_error_norms(spec, town_config, r["time_s"], gnss, dt,
                                                     town=towns[spec.town_seed])
    return analyse(records, norms, max(1, round(window_s / dt)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a `cict drive` output directory")
    p.add_argument("--window-s", type=float, default=5.0,
                   help="seconds before the end searched for the largest error (default 5)")
    p.add_argument("--out", default=None, help="writes summary.json and summary.md here")
    args = p.parse_args(argv)
    if not args.window_s > 0:
        p.error(f"--window-s: expected seconds > 0, got {args.window_s}")
    try:
        result = run_analysis(args.run, args.window_s)
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    text = markdown(result, args.window_s)
    print(text, end="")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, content in (("summary.json", json.dumps(result, indent=1)),
                              ("summary.md", text)):
            tmp = out / (name + ".tmp")
            tmp.write_text(content)
            os.replace(tmp, out / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
