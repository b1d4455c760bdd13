"""The benchmark report: the markdown table, the HTML page parsed by html.parser, and the page
rendered by a real browser (headless Chromium, skipped where it is absent)."""

import base64
import copy
import html.parser
import os
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from cict_jax.closed_loop import report, video


def _task(episodes, success_rate, ds, rc, inf, collisions, failures):
    return {
        "episodes": episodes,
        "success_rate": success_rate,
        "driving_score": ds,
        "route_completion": rc,
        "infraction_score": inf,
        "collisions": dict(zip(("vehicle", "pedestrian", "static"), collisions, strict=True)),
        "failures": failures,
    }


# Listed out of table order on purpose: the table must put empty, regular, dense.
SUMMARY = {
    "suite": "nocrash",
    "towns": "train",
    "policy": "cict",
    "latency_ms": 100.0,
    "episodes": 6,
    "tasks": {
        "dense": _task(2, 50.0, 40.0, 70.25, 0.6, (1, 0, 0), {"collision_vehicle": 1}),
        "empty": _task(2, 100.0, 100.0, 100.0, 1.0, (0, 0, 0), {}),
        "regular": _task(2, 50.0, 75.5, 87.75, 0.825, (0, 0, 1),
                         {"timeout": 1, "collision_static": 0}),
    },
    "penalties": {"pedestrian": 0.5, "vehicle": 0.6, "static": 0.65},
}
EXPECTED_ROWS = [
    ["empty", "2", "100.0", "100.0", "100.0", "1.000", "0 / 0 / 0", "-"],
    ["regular", "2", "50.0", "75.5", "87.8", "0.825", "0 / 0 / 1", "timeout 1"],
    ["dense", "2", "50.0", "40.0", "70.2", "0.600", "1 / 0 / 0", "collision_vehicle 1"],
]


def _episode(task, k, success, failure, rc, inf):
    return {
        "episode_id": f"nocrash/{task}/train/{k:03d}", "suite": "nocrash", "task": task,
        "towns": "train", "town_seed": 11, "seed": k, "policy": "cict", "latency_ms": 100.0,
        "success": success, "failure": failure, "route_completion": rc,
        "infraction_score": inf, "driving_score": rc * inf,
        "collisions": {"vehicle": 0, "pedestrian": 0, "static": 0}, "lane_departures": 0,
        "time_s": 41.2, "distance_m": 250.3, "route_length_m": 260.0, "max_abs_jerk": 3.1,
        "max_abs_lateral_accel": 1.9, "plans": 412, "nan_plans": 0, "stale_plans": 0,
        "wall_s": 12.3,
    }


EPISODES = [
    _episode("empty", 0, True, None, 100.0, 1.0),
    _episode("empty", 1, True, None, 100.0, 1.0),
    _episode("regular", 0, True, None, 100.0, 1.0),
    _episode("regular", 1, False, "timeout", 75.5, 0.65),
    _episode("dense", 0, True, None, 100.0, 1.0),
    _episode("dense", 1, False, "collision_vehicle", 40.5, 0.6),
]


class _Page(html.parser.HTMLParser):
    """Collects table cells by table id, media elements and all text."""

    def __init__(self):
        super().__init__()
        self.tables, self.media, self.tags, self.text = {}, [], [], []
        self._table = self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.tags.append(tag)
        if tag == "table":
            self._table = self.tables.setdefault(attrs.get("id"), [])
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag == "td" and self._row is not None:
            self._cell = []
        elif tag in ("video", "img"):
            self.media.append((tag, attrs))

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._row:
                self._table.append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def _parse(text):
    page = _Page()
    page.feed(text)
    page.close()
    return page


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """One MP4 (where ffmpeg is available) and one GIF of a few coloured frames."""
    folder = tmp_path_factory.mktemp("videos")
    frames = [np.full((48, 64, 3), (40 * i, 120, 200 - 30 * i), np.uint8) for i in range(5)]
    for f in frames:
        cv2.rectangle(f, (8, 8), (40, 30), (255, 255, 255), -1)
    out = [("nocrash/dense/train/001", video.write_video(frames, folder / "dense_001.mp4"))]
    out.append(("nocrash/regular/train/001", video.write_video(frames, folder / "reg_001.gif")))
    return out


def test_summary_markdown_rows_in_nocrash_order():
    text = report.summary_markdown(SUMMARY)
    lines = text.splitlines()
    assert lines[0] == ("# nocrash benchmark, train towns, policy cict, planning latency 100 ms, "
                        "6 episodes")
    table = [line for line in lines if line.startswith("| ") and "---" not in line]
    assert table[0] == "| " + " | ".join(report.COLUMNS) + " |"
    assert table[1:] == ["| " + " | ".join(r) + " |" for r in EXPECTED_ROWS]
    assert "pedestrian 0.5, vehicle 0.6, static 0.65" in text
    assert text.endswith("\n")


def test_report_html_parses_with_table_rows_and_one_media_element_per_video(tmp_path, videos):
    path = report.write_report(tmp_path / "run", SUMMARY, EPISODES, videos)
    assert path == tmp_path / "run" / "report.html"
    assert os.listdir(path.parent) == ["report.html"]  # no temp file left
    page = _parse(path.read_text(encoding="utf-8"))
    assert page.tables["summary"] == EXPECTED_ROWS
    assert [r[0] for r in page.tables["episodes"]] == [e["episode_id"] for e in EPISODES]
    assert page.tables["episodes"][3][2:4] == ["no", "timeout"]
    # Two plots, then one <video> per MP4 and one <img> per GIF, each carrying the file itself.
    plots = [a for t, a in page.media if t == "img" and a["src"].startswith("data:image/png")]
    assert len(plots) == 2
    for episode_id, file in videos:
        mime = "video/mp4" if file.suffix == ".mp4" else "image/gif"
        tag = "video" if file.suffix == ".mp4" else "img"
        found = [a for t, a in page.media if t == tag and a["src"].startswith(f"data:{mime};")]
        assert len(found) == 1, episode_id
        assert base64.b64decode(found[0]["src"].split(",", 1)[1]) == file.read_bytes()
        if tag == "video":
            assert "controls" in found[0]


def test_text_is_html_escaped(tmp_path):
    summary = copy.deepcopy(SUMMARY)
    summary["policy"] = '<script>alert("x")</script> & co'
    page = _parse(report.report_html(summary, [], []))
    assert "script" not in page.tags
    assert any('<script>alert("x")</script> & co' in t for t in page.text)
    assert "\\|" in report.summary_markdown({**summary, "policy": "a|b"})


def test_bad_summary_and_videos_are_named(tmp_path, videos):
    summary = copy.deepcopy(SUMMARY)
    del summary["tasks"]["regular"]["driving_score"]
    with pytest.raises(ValueError, match=r"\['regular'\].*driving_score"):
        report.summary_markdown(summary)
    summary = copy.deepcopy(SUMMARY)
    summary["tasks"]["dense"]["collisions"]["vehicle"] = "one"
    with pytest.raises(ValueError, match=r"\['dense'\]\['collisions'\]\['vehicle'\]"):
        report.summary_markdown(summary)
    with pytest.raises(ValueError, match="tasks"):
        report.summary_markdown({**SUMMARY, "tasks": {}})
    with pytest.raises(FileNotFoundError, match="missing.mp4"):
        report.write_report(tmp_path, SUMMARY, EPISODES, [("e", tmp_path / "missing.mp4")])
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        report.write_report(tmp_path, SUMMARY, EPISODES, [("e", tmp_path / "clip.avi")])


def _chromium():
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _run_chromium(binary, profile, *args):
    command = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               "--mute-audio", "--no-first-run", f"--user-data-dir={profile}", *args]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


@pytest.mark.skipif(_chromium() is None, reason="Chromium not installed (apt-get install chromium)")
@pytest.mark.skipif(not video.ffmpeg_available(), reason="imageio-ffmpeg not available")
def test_report_renders_in_headless_chromium(tmp_path, videos):
    binary = _chromium()
    path = report.write_report(tmp_path / "run", SUMMARY, EPISODES, videos)
    url = path.resolve().as_uri()
    shot = tmp_path / "report_screenshot.png"
    _run_chromium(binary, tmp_path / "profile", "--window-size=1280,1400",
                  f"--screenshot={shot}", url)
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (1400, 1280)
    # Not blank: the page has text, tables, plots and a video, so many distinct colours.
    assert image.std() > 20 and len(np.unique(image.reshape(-1, 3), axis=0)) > 200
    artifacts = os.environ.get("CICT_TEST_ARTIFACTS")
    if artifacts:
        os.makedirs(artifacts, exist_ok=True)
        shutil.copy(shot, os.path.join(artifacts, shot.name))

    dom = _run_chromium(binary, tmp_path / "profile", "--virtual-time-budget=3000",
                        "--dump-dom", url)
    page = _parse(dom)
    assert page.tables["summary"] == EXPECTED_ROWS
    assert sum(t == "video" for t, _ in page.media) == 1


def _decode_png_uri(uri):
    assert uri.startswith("data:image/png;base64,")
    data = np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8)
    return cv2.imdecode(data, cv2.IMREAD_COLOR)


def test_plots_are_png_images_with_one_bar_per_task():
    bars = _decode_png_uri(report.success_rate_plot(SUMMARY))
    hist = _decode_png_uri(report.route_completion_plot(EPISODES))
    assert bars is not None and hist is not None
    # Figure sizes in inches x 100 dpi: max(3.5, 1.1 * 3 tasks + 1.5) x 3.0, and 4.5 x 3.0.
    assert bars.shape == (300, 480, 3) and hist.shape == (300, 450, 3)
    # The bars are drawn in one colour (#3a7bd5, BGR (213, 123, 58)); three of them, one per
    # task, show as three separate runs of that colour along a row near the axis.
    row = bars[bars.shape[0] - 60]
    is_bar = np.all(np.abs(row.astype(int) - [213, 123, 58]) < 8, axis=-1)
    assert np.count_nonzero(np.diff(is_bar.astype(int)) == 1) == 3


def test_collision_types_follow_the_failures_and_fill_the_episode_column(tmp_path):
    summary = copy.deepcopy(SUMMARY)
    summary["tasks"]["dense"]["collision_types"] = {"rear_end": 1, "head_on": 0}
    rows = report.summary_rows(summary)
    assert rows[2][-1] == "collision_vehicle 1 (collisions: rear_end 1)"
    assert rows[0][-1] == "-" and rows[1][-1] == "timeout 1"
    episodes = copy.deepcopy(EPISODES)
    episodes[5]["collision_detail"] = {"type": "rear_end", "ego_side": "front"}
    page = _parse(report.report_html(summary, episodes, []))
    collision_column = [r[4] for r in page.tables["episodes"]]
    assert collision_column == ["-"] * 5 + ["rear_end"]
    summary["tasks"]["dense"]["collision_types"] = ["rear_end"]
    with pytest.raises(ValueError, match=r"\['dense'\]\['collision_types'\]"):
        report.summary_rows(summary)
