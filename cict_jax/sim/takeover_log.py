"""Takeover logs on disk: one closed-loop episode recorded by
:class:`cict_jax.closed_loop.takeover.TakeoverRecorder`, as a NumPy ``.npz`` holding the
episode spec (JSON) and the 10 Hz recorded arrays, written atomically. :func:`load_log`
regenerates the episode's town, route and driver from the spec and returns the
:class:`cict_jax.sim.drive.DriveLog` the dataset builder (``synthetic_driving/drive_takeover``)
turns into examples.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from cict_jax.sim import drive as drive_lib
from cict_jax.sim import suites as suites_lib
from cict_jax.sim import town as town_lib

LOG_FORMAT_VERSION = 2
# Version 2 adds the optional per-frame expert rollouts of relabelled logs; version 1 logs
# (takeovers only) read unchanged.
READABLE_FORMATS = (1, 2)
_OPTIONAL_FIELDS = ("expert_rollouts",)


def log_file_name(episode_id: str) -> str:
    return episode_id.replace("/", "_") + ".npz"


def save_log(path: str | Path, spec: suites_lib.EpisodeSpec, log: drive_lib.DriveLog) -> None:
    """Writes one episode's log (its spec and recorded arrays) to ``path`` atomically."""
    path = Path(path)
    arrays = {
        name: np.asarray(getattr(log, name))
        for name in ("times", "poses", "speeds", "accel", "steer", "route_s",
                     "dynamic_boxes", "perturbed", "steer_offset", "accel_offset")
    }
    for name in _OPTIONAL_FIELDS:
        if getattr(log, name) is not None:
            arrays[name] = np.asarray(getattr(log, name))
    meta = {
        "format": LOG_FORMAT_VERSION,
        "spec": dataclasses.asdict(spec),
        "collisions": log.collisions,
        "lane_departures": log.lane_departures,
        "emergencies": log.emergencies,
    }
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(tmp, path)


def _read(path: Path) -> tuple[dict, dict]:
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files if k != "meta"}
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{path}: not a takeover log written by save_log ({err})") from None
    if meta.get("format") not in READABLE_FORMATS:
        raise ValueError(
            f"{path}: log format {meta.get('format')!r}; expected one of {READABLE_FORMATS}"
        )
    return meta, arrays


def read_spec(path: str | Path) -> suites_lib.EpisodeSpec:
    """The episode spec of a log written by :func:`save_log` (without rebuilding its town)."""
    meta, _ = _read(Path(path))
    return suites_lib.EpisodeSpec(**meta["spec"])


def load_log(
    path: str | Path, town_config: town_lib.TownConfig, town: town_lib.Town | None = None
) -> tuple[suites_lib.EpisodeSpec, drive_lib.DriveLog]:
    """Reads a log written by :func:`save_log`: (its episode spec, the DriveLog), with the
    town (generated from the spec's seed with ``town_config`` unless given), route and driver
    of the episode regenerated."""
    path = Path(path)
    meta, arrays = _read(path)
    spec = suites_lib.EpisodeSpec(**meta["spec"])
    if town is not None and town.seed != spec.town_seed:
        raise ValueError(f"{path}: recorded in town {spec.town_seed}, given town {town.seed}")
    state = suites_lib.make_world(spec, town_config, town=town)
    n = len(arrays["times"])
    for name, value in arrays.items():
        if len(value) != n:
            raise ValueError(f"{path}: field {name!r} has {len(value)} rows; expected {n}")
    frames = {
        "t": arrays["times"], "pose": arrays["poses"], "v": arrays["speeds"],
        "s": arrays["route_s"], "boxes": arrays["dynamic_boxes"], "a": arrays["accel"],
        "steer": arrays["steer"],
    }
    noise = np.stack(
        [arrays["perturbed"].astype(np.float64), arrays["steer_offset"], arrays["accel_offset"]],
        axis=1,
    )
    state = dataclasses.replace(
        state, expert=dataclasses.replace(state.expert, emergencies=int(meta["emergencies"]))
    )
    log = drive_lib.drive_log_from_frames(
        state, frames, collisions=meta["collisions"], lane_departures=meta["lane_departures"],
        noise=noise, expert_rollouts=arrays.get("expert_rollouts"),
    )
    return spec, log
