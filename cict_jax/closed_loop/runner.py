"""A benchmark run on disk: resumable episodes, the summary, videos and the HTML report.

    out/run.json          the run's settings (a resumed run must match them)
    out/episodes.jsonl    one record per finished episode, appended as each one ends
    out/summary.json      per-task scores (NoCrash layout) and the overall figures
    out/summary.md        the same as a markdown table
    out/videos/*.mp4      chosen and failed episodes (camera with I and the plan, the
                          potential map, a top view of the town)
    out/report.html       a self-contained page: table, plots, videos
    out/traces/*.jsonl    with ``traces``: one row per world step of every episode driven
                          (``closed_loop.trace``: lane offset, heading error, commands, where
                          each plan aims)
    out/timing.json       wall-clock figures summed over the calls that drove the run (kept
                          apart: everything else is deterministic)

Resuming: episodes already in ``episodes.jsonl`` are not run again (a line cut by a kill is
dropped and its episode re-run); given the seed every episode's record is the same whatever the
order or batch it ran in, so a resumed run writes the same summary as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from cict_jax.closed_loop import episodes as episodes_lib
from cict_jax.closed_loop import report as report_lib
from cict_jax.closed_loop import scores
from cict_jax.closed_loop import top_view as top_view_lib
from cict_jax.closed_loop import video as video_lib
from cict_jax.io import files, locks
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import world as world_lib


class RunMismatchError(ValueError):
    """The output directory holds a run with other settings."""


def read_episodes(path: Path) -> list[dict]:
    """The complete records of ``episodes.jsonl``; a truncated last line (a kill during the
    write) is dropped and the file rewritten without it."""
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    records = []
    for n, line in enumerate(lines):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as err:
            if n == len(lines) - 1:
                files.write_text(path, "".join(lines[:-1]))
                break
            raise ValueError(f"{path}: line {n + 1} is not JSON ({err})") from err
        if not isinstance(rec, dict) or "episode_id" not in rec:
            raise ValueError(f"{path}: line {n + 1}: expected an episode record")
        records.append(rec)
    return records


def append_line(path: Path, record: dict) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


def check_settings(out: Path, settings: dict) -> None:
    path = out / "run.json"
    if path.exists():
        saved = json.loads(path.read_text(encoding="utf-8"))
        if saved != settings:
            diff = {k: (saved.get(k), settings.get(k)) for k in set(saved) | set(settings)
                    if saved.get(k) != settings.get(k)}
            raise RunMismatchError(
                f"{out}: holds a run with other settings {diff} (saved, requested); use "
                "another --out or remove it"
            )
    else:
        files.write_text(path, json.dumps(settings, indent=2, sort_keys=True) + "\n")


def _file_stem(episode_id: str) -> str:
    return episode_id.replace("/", "_")


def video_name(episode_id: str) -> str:
    return _file_stem(episode_id) + ".mp4"


def trace_name(episode_id: str) -> str:
    return _file_stem(episode_id) + ".jsonl"


def write_trace(path: Path, rows: list[dict]) -> None:
    """One JSON object per line, atomically."""
    files.write_text(path, "".join(json.dumps(r) + "\n" for r in rows))


def make_frame_fn():
    """frame_fn(slot, observation, plan) for :func:`episodes.run_episodes`: one video frame
    (the plan drawn into the image with the world's own camera model)."""

    def frame(slot, obs, plan):
        state = slot.state
        x, y, yaw = state.ego_pose
        plan_world = None
        positions = None
        if plan is not None and plan.finite:
            positions = np.asarray(plan.positions, np.float64)
            c, s = np.cos(yaw), np.sin(yaw)
            plan_world = np.stack([x + c * positions[:, 0] - s * positions[:, 1],
                                   y + s * positions[:, 0] + c * positions[:, 1]], -1)
        top = top_view_lib.render_top_view(state, np.asarray(slot.path), plan_world)
        text = (f"{slot.spec.episode_id}  t {state.time:5.1f} s  v {float(state.ego.v):4.1f} m/s",)
        # Privileged policies may sense the world state instead of the camera.
        camera = obs["camera"] if "camera" in obs else world_lib.observe(state)["camera"]
        return video_lib.episode_frame(
            camera, top,
            intention=None if plan is None else plan.intention,
            plan_positions=positions,
            potential_map=None if plan is None else plan.potential_map,
            text=text, camera_model=state.static.config.sensors.camera,
        )

    return frame


def run_settings(
    suite: str,
    towns: str,
    policy_name: str,
    clock: episodes_lib.ClockConfig,
    *,
    tasks,
    episodes_per_task: int,
    seed: int,
    dataset: str,
    route_length: float | None,
    **policy_settings,
) -> dict:
    """The JSON description of a run that ``run.json`` keeps (a resumed run must match it);
    ``policy_settings``: e.g. the checkpoint's workdir, step and precision. It holds the
    controller's ``stop_time_s`` (how a stopping car is held) and, with latency and the async
    tracker, ``rest_speed_m_s`` (how plans made at rest are read, which no other run depends
    on), and with a subset of tasks ``episode_seeds``, so that a run does not resume under
    another of these rules."""
    settings = {
        "suite": suite, "towns": towns, "tasks": list(tasks) if tasks else None,
        "policy": policy_name, "episodes_per_task": episodes_per_task, "seed": seed,
        "latency_ms": clock.latency_ms, "latency_jitter_ms": clock.latency_jitter_ms,
        "tracker": clock.tracker, "preview_s": clock.controller.preview, "dataset": dataset,
        "route_length": route_length, "stop_time_s": clock.controller.stop_time,
        **policy_settings,
    }
    if clock.latency_ms > 0 and clock.tracker == "async":
        settings["rest_speed_m_s"] = clock.controller.rest_speed
    if tasks:
        # A subset of tasks draws the whole suite's episodes (sim.suites.episode_specs); runs
        # of a subset from before that drew others and must not be resumed.
        settings["episode_seeds"] = "suite"
    return settings


def summary_of(records: list[dict], settings: dict) -> dict:
    """The run's summary: per-task scores (``scores.summarize``) and the overall means."""

    def mean(key: str, scale: float = 1.0) -> float:
        return scale * float(np.mean([r[key] for r in records])) if records else 0.0

    return {
        "suite": settings["suite"],
        "towns": settings["towns"],
        "policy": settings["policy"],
        "tracker": settings["tracker"],
        "latency_ms": settings["latency_ms"],
        "episodes": len(records),
        "tasks": scores.summarize(records),
        "overall": {
            "success_rate": mean("success", 100.0),
            "driving_score": mean("driving_score"),
            "route_completion": mean("route_completion"),
            "infraction_score": mean("infraction_score"),
        },
        "penalties": dict(scores.PENALTIES),
    }


def run_benchmark(
    out_dir: str | Path,
    specs: list,
    policy,
    settings: dict,
    *,
    town_config,
    clock: episodes_lib.ClockConfig,
    batch_size: int,
    videos: int = 1,
    max_failed_videos: int = 3,
    progress: bool = True,
    traces: bool = False,
    gnss: gnss_lib.GnssConfig | None = None,
) -> dict:
    """Runs (or resumes) a benchmark in ``out_dir``; returns the summary.

    Args:
      specs: the episodes (``suites.episode_specs``).
      policy: a policy of ``cict_jax.closed_loop.policies``.
      settings: JSON-able description of the run (suite, towns, policy, checkpoint, tracker,
        latency_ms, seed, episodes); a resumed run must have the same.
      videos: videos of the first ``videos`` episodes, plus up to ``max_failed_videos`` failed
        ones.
      traces: write ``out/traces/<episode>.jsonl`` for every episode this call drives
        (episodes finished by an earlier call are not driven again, so get none).
      gnss: the worlds' GPS / IMU yaw noise (``sim.gnss.GnssConfig``; default the sensors'
        own); a run with other noise should say so in ``settings``.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    # Two runs appending to one episodes.jsonl would interleave and repeat episodes.
    with locks.exclusive(out, "benchmark output directory"):
        return _run_benchmark_locked(out, specs, policy, settings, town_config=town_config,
                                     clock=clock, batch_size=batch_size, videos=videos,
                                     max_failed_videos=max_failed_videos, progress=progress,
                                     traces=traces, gnss=gnss)


def _run_benchmark_locked(out: Path, specs, policy, settings, *, town_config, clock, batch_size,
                          videos, max_failed_videos, progress, traces, gnss) -> dict:
    check_settings(out, settings)
    jsonl = out / "episodes.jsonl"
    wanted = {s.episode_id for s in specs}
    done = {r["episode_id"]: r for r in read_episodes(jsonl) if r["episode_id"] in wanted}
    todo = [s for s in specs if s.episode_id not in done]
    video_dir = out / "videos"
    # The first ``videos`` episodes are filmed as they run; failed ones, known only at the end,
    # are driven again with the camera on (deterministic: the same episode).
    first = {s.episode_id for s in specs[:videos]}
    film_now = frozenset(s.episode_id for s in todo if s.episode_id in first
                         and not (video_dir / video_name(s.episode_id)).exists())
    frame_fn = make_frame_fn()

    def write_video(slot) -> None:
        if slot.frames:
            video_dir.mkdir(exist_ok=True)
            video_lib.write_video(slot.frames, video_dir / video_name(slot.spec.episode_id),
                                  fps=clock.plan_hz)
        slot.frames = None

    start = time.perf_counter()
    bar = tqdm(total=len(specs), initial=len(done), desc="episodes", unit="ep",
               disable=not progress)

    def finished(record, slot):
        write_video(slot)
        if slot.trace is not None:
            (out / "traces").mkdir(parents=True, exist_ok=True)
            write_trace(out / "traces" / trace_name(record["episode_id"]), slot.trace)
            slot.trace = None
        append_line(jsonl, record)
        done[record["episode_id"]] = record
        bar.update(1)
        bar.set_postfix(success=f"{100 * np.mean([r['success'] for r in done.values()]):.0f}%")

    simulated = 0.0
    if todo:
        recs = episodes_lib.run_episodes(todo, policy, town_config=town_config, clock=clock,
                                         batch_size=batch_size, on_done=finished,
                                         record_frames=film_now, frame_fn=frame_fn,
                                         trace=traces, gnss=gnss)
        simulated = float(sum(r["time_s"] for r in recs))
    bar.close()
    drive_wall = time.perf_counter() - start
    records = [done[s.episode_id] for s in specs]
    summary = summary_of(records, settings)
    files.write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    files.write_text(out / "summary.md", report_lib.summary_markdown(summary))

    failed = [r["episode_id"] for r in records if not r["success"]][:max_failed_videos]
    chosen = [s.episode_id for s in specs[:videos]] + failed
    need = [s for s in specs if s.episode_id in set(chosen)
            and not (video_dir / video_name(s.episode_id)).exists()]
    video_start = time.perf_counter()
    if need:
        episodes_lib.run_episodes(
            need, policy, town_config=town_config, clock=clock, batch_size=batch_size,
            record_frames=frozenset(s.episode_id for s in need), frame_fn=frame_fn,
            on_done=lambda rec, slot: write_video(slot), gnss=gnss,
        )
    video_paths = [(eid, video_dir / video_name(eid)) for eid in dict.fromkeys(chosen)
                   if (video_dir / video_name(eid)).exists()]
    report_lib.write_report(out, summary, records, video_paths)
    this_call = {
        "drive_wall_s": drive_wall,
        "video_wall_s": time.perf_counter() - video_start,
        "episodes_run": len(todo),
        "simulated_s": simulated,
    }
    files.write_text(out / "timing.json",
                     json.dumps(_add_timing(out / "timing.json", this_call), indent=2) + "\n")
    return summary


def _add_timing(path: Path, this_call: dict) -> dict:
    """The run's wall-clock figures summed over every call that drove it (a resumed run
    keeps the time of the calls before the kill), with this call's own as ``last_call``.
    A missing or unreadable earlier file starts the sums afresh."""
    keys = ("drive_wall_s", "video_wall_s", "episodes_run", "simulated_s")
    total = dict.fromkeys(keys, 0)
    calls = 0
    try:
        before = json.loads(path.read_text())
        if all(isinstance(before.get(k), (int, float)) for k in keys):
            total = {k: before[k] for k in keys}
            calls = int(before.get("calls", 1))
    except (OSError, ValueError):
        pass
    total = {k: total[k] + this_call[k] for k in keys}
    drive, sim = total["drive_wall_s"], total["simulated_s"]
    return {**total, "calls": calls + 1,
            "real_time_factor": sim / drive if drive > 0 and total["episodes_run"] else None,
            "last_call": this_call}
