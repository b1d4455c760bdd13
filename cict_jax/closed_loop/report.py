"""The report of a closed-loop benchmark run: a markdown summary table and one self-contained
HTML page (summary table, plots and episode videos embedded as base64 data URIs) that opens in
a browser from disk, with no server and no other file.

Inputs are the JSON-ready dicts the benchmark writes:

* ``summary``: ``{"suite", "towns", "policy", "latency_ms", "episodes", "tasks": {task:
  {"episodes", "success_rate" (%), "driving_score", "route_completion" (%),
  "infraction_score", "collisions": {"vehicle", "pedestrian", "static"}, "failures": {cause:
  count}}}, "penalties": {"pedestrian", "vehicle", "static"}}``;
* ``episodes``: one dict per episode (``episode_id``, ``task``, ``success``, ``failure``,
  ``route_completion``, ``infraction_score``, ``driving_score``, ``time_s``, ``distance_m``,
  ...);
* ``videos``: ``(episode_id, path)`` pairs of MP4 or GIF files.

The table follows NoCrash: one row per task, the success rate first, then the CARLA
leaderboard's Driving Score (per episode: route completion x infraction score, averaged),
Route Completion (% of the route driven) and Infraction Score (per episode: the product of
``penalty ** count`` over the infraction kinds, averaged), collisions and failures by cause.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cict_jax.io import files

# Row order of the known suites' tasks (NoCrash, then the CARLA benchmark); other tasks follow
# in the order the summary lists them.
TASK_ORDER = (
    "empty",
    "regular",
    "dense",
    "straight",
    "one_turn",
    "navigation",
    "navigation_dynamic",
)
COLLISION_KINDS = ("vehicle", "pedestrian", "static")
TASK_KEYS = (
    "episodes",
    "success_rate",
    "driving_score",
    "route_completion",
    "infraction_score",
    "collisions",
    "failures",
)
COLUMNS = (
    "Task",
    "Episodes",
    "Success rate (%)",
    "Driving Score",
    "Route Completion (%)",
    "Infraction Score",
    "Collisions (vehicle / pedestrian / static)",
    "Failures",
)
VIDEO_LEGEND = (
    "Each frame: the camera with the intention I (magenta) and the plan (red); the potential "
    "map with the plan; the heading-up top view with the ego (cyan), the route (blue), the "
    "driven path (orange), the plan (red), traffic cars and pedestrians (discs)."
)
VIDEO_MIME = {".mp4": "video/mp4", ".gif": "image/gif"}


# --------------------------------------------------------------------------------------------
# The summary table
# --------------------------------------------------------------------------------------------


def _require(mapping: Any, key: str, where: str) -> Any:
    if not isinstance(mapping, Mapping):
        raise ValueError(f"{where}: expected a dict, got {type(mapping).__name__}")
    if key not in mapping:
        raise ValueError(f"{where}: missing key {key!r} (has {sorted(mapping)})")
    return mapping[key]


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    return float(value)


def ordered_tasks(summary: Mapping[str, Any]) -> list[str]:
    """The task names of ``summary["tasks"]`` in table order (``TASK_ORDER`` first)."""
    tasks = _require(summary, "tasks", "summary")
    if not isinstance(tasks, Mapping) or not tasks:
        raise ValueError(f"summary['tasks']: expected a non-empty dict of tasks, got {tasks!r}")
    known = [t for t in TASK_ORDER if t in tasks]
    return known + [t for t in tasks if t not in TASK_ORDER]


def _counts_text(counted: Sequence[tuple[str, int]]) -> str:
    """``"a 3, b 1"``: the nonzero counts, most frequent first."""
    return ", ".join(
        f"{name} {n}" for name, n in sorted(counted, key=lambda cn: (-cn[1], cn[0])) if n
    )


def summary_rows(summary: Mapping[str, Any]) -> list[list[str]]:
    """The summary table as text cells, one row per task, columns as ``COLUMNS``.

    Raises:
      ValueError: naming the task and key when a field is missing or not a number.
    """
    rows = []
    for name in ordered_tasks(summary):
        task = summary["tasks"][name]
        where = f"summary['tasks'][{name!r}]"
        for key in TASK_KEYS:
            _require(task, key, where)
        collisions = task["collisions"]
        counts = [
            int(_number(_require(collisions, k, f"{where}['collisions']"),
                        f"{where}['collisions'][{k!r}]"))
            for k in COLLISION_KINDS
        ]
        failures = task["failures"]
        if not isinstance(failures, Mapping):
            raise ValueError(f"{where}['failures']: expected a dict cause -> count, got "
                             f"{failures!r}")
        counted = [
            (str(cause), int(_number(n, f"{where}['failures'][{cause!r}]")))
            for cause, n in failures.items()
        ]
        failure_text = _counts_text(counted)
        types = task.get("collision_types")
        if types:
            if not isinstance(types, Mapping):
                raise ValueError(f"{where}['collision_types']: expected a dict type -> count, "
                                 f"got {types!r}")
            type_text = _counts_text(
                [(str(t), int(_number(n, f"{where}['collision_types'][{t!r}]")))
                 for t, n in types.items()]
            )
            if type_text:
                failure_text += f" (collisions: {type_text})"
        rows.append(
            [
                str(name),
                str(int(_number(task["episodes"], f"{where}['episodes']"))),
                f"{_number(task['success_rate'], f'{where}[success_rate]'):.1f}",
                f"{_number(task['driving_score'], f'{where}[driving_score]'):.1f}",
                f"{_number(task['route_completion'], f'{where}[route_completion]'):.1f}",
                f"{_number(task['infraction_score'], f'{where}[infraction_score]'):.3f}",
                " / ".join(str(c) for c in counts),
                failure_text or "-",
            ]
        )
    return rows


def _title(summary: Mapping[str, Any]) -> str:
    suite = _require(summary, "suite", "summary")
    towns = _require(summary, "towns", "summary")
    policy = _require(summary, "policy", "summary")
    latency = _number(_require(summary, "latency_ms", "summary"), "summary['latency_ms']")
    episodes = int(_number(_require(summary, "episodes", "summary"), "summary['episodes']"))
    return (
        f"{suite} benchmark, {towns} towns, policy {policy}, planning latency {latency:g} ms, "
        f"{episodes} episodes"
    )


def _penalty_text(summary: Mapping[str, Any]) -> str:
    penalties = summary.get("penalties") or {}
    if not penalties:
        return ""
    parts = ", ".join(
        f"{k} {_number(v, f'summary[penalties][{k!r}]'):g}" for k, v in penalties.items()
    )
    return (
        "Driving Score = route completion x infraction score per episode, averaged; "
        f"infraction score = product of penalty^count with penalties {parts}."
    )


def _markdown_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """The summary as markdown (for ``summary.md``): a title line, the NoCrash-layout table
    (one row per task) and the penalty factors.

    Args:
      summary: the benchmark summary dict (see the module docstring).
    Returns:
      Markdown text ending in a newline.
    """
    rows = summary_rows(summary)
    lines = [f"# {_markdown_cell(_title(summary))}", ""]
    lines.append("| " + " | ".join(COLUMNS) + " |")
    lines.append("|" + "|".join([":---"] + ["---:"] * (len(COLUMNS) - 2) + [":---"]) + "|")
    for row in rows:
        lines.append("| " + " | ".join(_markdown_cell(c) for c in row) + " |")
    penalty = _penalty_text(summary)
    if penalty:
        lines += ["", penalty]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------


def _png_data_uri(fig) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def success_rate_plot(summary: Mapping[str, Any]) -> str:
    """A bar chart of the success rate per task, as a PNG data URI."""
    from matplotlib.figure import Figure

    names = ordered_tasks(summary)
    rates = [
        _number(_require(summary["tasks"][n], "success_rate", f"summary['tasks'][{n!r}]"),
                f"summary['tasks'][{n!r}]['success_rate']")
        for n in names
    ]
    fig = Figure(figsize=(max(3.5, 1.1 * len(names) + 1.5), 3.0))
    ax = fig.add_subplot()
    bars = ax.bar(names, rates, color="#3a7bd5")
    for bar, rate in zip(bars, rates, strict=True):
        ax.text(bar.get_x() + bar.get_width() / 2, rate + 1.5, f"{rate:.0f}", ha="center",
                fontsize=9)
    ax.set_ylim(0, 110)
    ax.set_ylabel("success rate (%)")
    ax.set_title("Success rate per task")
    fig.tight_layout()
    return _png_data_uri(fig)


def route_completion_plot(episodes: Sequence[Mapping[str, Any]]) -> str:
    """A histogram of the episodes' route completion (%), stacked by task, as a PNG data URI."""
    from matplotlib.figure import Figure

    by_task: dict[str, list[float]] = {}
    for i, ep in enumerate(episodes):
        where = f"episodes[{i}]"
        task = str(_require(ep, "task", where))
        rc = _number(_require(ep, "route_completion", where), f"{where}['route_completion']")
        by_task.setdefault(task, []).append(min(max(rc, 0.0), 100.0))
    order = [t for t in TASK_ORDER if t in by_task] + [t for t in by_task if t not in TASK_ORDER]
    fig = Figure(figsize=(4.5, 3.0))
    ax = fig.add_subplot()
    if by_task:
        ax.hist([by_task[t] for t in order], bins=10, range=(0, 100), stacked=True, label=order)
        ax.legend(fontsize=8)
    ax.set_xlim(0, 100)
    ax.set_xlabel("route completion (%)")
    ax.set_ylabel("episodes")
    ax.set_title("Route completion")
    fig.tight_layout()
    return _png_data_uri(fig)


# --------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, sans-serif; margin: 24px; color: #1b1b1b; background: #fafafa; }
h1 { font-size: 1.35em; } h2 { font-size: 1.1em; margin-top: 28px; }
table { border-collapse: collapse; font-size: 0.9em; background: white; }
th, td { border: 1px solid #ccc; padding: 4px 8px; }
th { background: #eceff4; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.fail td { background: #fff1f0; }
.plots img { margin-right: 16px; border: 1px solid #ddd; background: white; }
figure { display: inline-block; margin: 0 16px 16px 0; }
figure video, figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; }
p.note { font-size: 0.85em; color: #555; max-width: 60em; }
"""

_EPISODE_COLUMNS = (
    ("episode_id", "Episode", "{}"),
    ("task", "Task", "{}"),
    ("success", "Success", "{}"),
    ("failure", "Failure", "{}"),
    ("collision_type", "Collision", "{}"),
    ("route_completion", "Route Completion (%)", "{:.1f}"),
    ("infraction_score", "Infraction Score", "{:.3f}"),
    ("driving_score", "Driving Score", "{:.1f}"),
    ("time_s", "Time (s)", "{:.1f}"),
    ("distance_m", "Distance (m)", "{:.1f}"),
)


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _table(columns: Sequence[str], rows: Sequence[Sequence[str]], table_id: str, *,
           numeric: frozenset[int] = frozenset(), row_ids: Sequence[str] = (),
           row_classes: Sequence[str] = ()) -> list[str]:
    out = [f'<table id="{_esc(table_id)}">', "<thead><tr>"]
    out += [f"<th>{_esc(c)}</th>" for c in columns]
    out.append("</tr></thead><tbody>")
    for i, row in enumerate(rows):
        attrs = ""
        if i < len(row_ids):
            attrs += f' data-row="{_esc(row_ids[i])}"'
        if i < len(row_classes) and row_classes[i]:
            attrs += f' class="{_esc(row_classes[i])}"'
        cells = []
        for j, cell in enumerate(row):
            cls = ' class="num"' if j in numeric else ""
            cells.append(f"<td{cls}>{_esc(cell)}</td>")
        out.append(f"<tr{attrs}>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return out


def _episode_cells(ep: Mapping[str, Any], i: int) -> list[str]:
    cells = []
    for key, _, fmt in _EPISODE_COLUMNS:
        if key == "collision_type":  # records written before collision_detail have none
            detail = ep.get("collision_detail")
            value = detail.get("type") if isinstance(detail, Mapping) else None
        else:
            value = _require(ep, key, f"episodes[{i}]")
        if value is None:
            cells.append("-")
        elif isinstance(value, bool):
            cells.append("yes" if value else "no")
        elif fmt == "{}":
            cells.append(str(value))
        else:
            number = _number(value, f"episodes[{i}][{key!r}]")
            cells.append(fmt.format(number) if math.isfinite(number) else str(number))
    return cells


def _video_html(episode_id: str, path: Path, caption: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in VIDEO_MIME:
        raise ValueError(f"videos: {str(path)!r} of episode {episode_id!r} must be .mp4 or .gif")
    if not path.is_file():
        raise FileNotFoundError(f"videos: no file {str(path)!r} for episode {episode_id!r}")
    uri = f"data:{VIDEO_MIME[suffix]};base64," + base64.b64encode(path.read_bytes()).decode()
    label = _esc(f"video of episode {episode_id}")
    if suffix == ".mp4":
        media = (f'<video controls muted loop playsinline preload="metadata" '
                 f'aria-label="{label}" src="{uri}"></video>')
    else:
        media = f'<img alt="{label}" src="{uri}">'
    return (f'<figure id="video-{_esc(episode_id)}">{media}'
            f"<figcaption>{_esc(caption)}</figcaption></figure>")


def report_html(
    summary: Mapping[str, Any],
    episodes: Sequence[Mapping[str, Any]],
    videos: Sequence[tuple[str, str | os.PathLike]],
) -> str:
    """The report page as one HTML string (see :func:`write_report`)."""
    title = _title(summary)
    rows = summary_rows(summary)
    by_id = {}
    for i, ep in enumerate(episodes):
        by_id[str(_require(ep, "episode_id", f"episodes[{i}]"))] = ep
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_esc(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_esc(title)}</h1>",
        "<h2>Summary</h2>",
    ]
    parts += _table(COLUMNS, rows, "summary", numeric=frozenset(range(1, 7)),
                    row_ids=[r[0] for r in rows])
    penalty = _penalty_text(summary)
    if penalty:
        parts.append(f'<p class="note">{_esc(penalty)}</p>')
    parts += [
        "<h2>Plots</h2>",
        '<div class="plots">',
        f'<img alt="success rate per task" src="{success_rate_plot(summary)}">',
        f'<img alt="route completion histogram" src="{route_completion_plot(episodes)}">',
        "</div>",
    ]
    if videos:
        parts.append("<h2>Videos</h2>")
        parts.append(f'<p class="note">{_esc(VIDEO_LEGEND)}</p><div>')
        for episode_id, path in videos:
            ep = by_id.get(str(episode_id))
            if ep is None:
                caption = str(episode_id)
            elif ep.get("success"):
                caption = f"{episode_id}: success"
            else:
                caption = f"{episode_id}: {ep.get('failure') or 'failed'}"
            parts.append(_video_html(str(episode_id), Path(path), caption))
        parts.append("</div>")
    if episodes:
        parts.append("<h2>Episodes</h2>")
        ep_rows = [_episode_cells(ep, i) for i, ep in enumerate(episodes)]
        parts += _table(
            [c[1] for c in _EPISODE_COLUMNS],
            ep_rows,
            "episodes",
            numeric=frozenset(j for j, c in enumerate(_EPISODE_COLUMNS) if c[2] != "{}"),
            row_ids=[r[0] for r in ep_rows],
            row_classes=["" if ep.get("success") else "fail" for ep in episodes],
        )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(
    out_dir: str | os.PathLike,
    summary: Mapping[str, Any],
    episodes: Sequence[Mapping[str, Any]],
    videos: Sequence[tuple[str, str | os.PathLike]],
) -> Path:
    """Writes ``out_dir/report.html``: the summary table, the plots (success rate per task,
    route completion histogram) and the videos, all embedded, so the one file opens in a
    browser with no server. Written to a temp file, then renamed.

    Args:
      out_dir: the run's output folder (created if needed).
      summary: the benchmark summary dict (see the module docstring).
      episodes: the per-episode dicts (may be empty).
      videos: (episode_id, path) pairs of ``.mp4`` or ``.gif`` files (may be empty).
    Returns:
      The path of ``report.html``.
    """
    page = report_html(summary, episodes, videos)
    return files.write_text(Path(out_dir) / "report.html", page)


__all__ = [
    "COLUMNS",
    "TASK_ORDER",
    "ordered_tasks",
    "report_html",
    "route_completion_plot",
    "success_rate_plot",
    "summary_markdown",
    "summary_rows",
    "write_report",
]
