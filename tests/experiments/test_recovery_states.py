"""experiments.recovery_states: the recorded states are the build's examples, and the table
counts hand-worked trace states right."""

import json

import numpy as np
import pytest

from data_pipelines import build
from experiments import recovery_states


def test_example_states_are_the_built_examples(synthetic_tiny_dir):
    states = recovery_states.example_states("tiny")
    train = build.data_source("synthetic_driving/tiny", "train", synthetic_tiny_dir)
    v0 = np.sort([float(train[i]["v0"]) for i in range(len(train))])
    # One state per example, at the example's speed (the recorded drive is the built one).
    np.testing.assert_allclose(np.sort(states["speed"]), v0, atol=1e-5)
    # The clean expert stays near its lane centre, roughly aligned with the lane.
    assert np.abs(states["offset"]).max() < 0.5
    assert np.abs(states["heading_error_deg"]).max() < 10.0


def _row(t, offset, heading, speed, plan=True):
    row = {"t": t, "lane_offset_m": offset, "heading_error_deg": heading, "speed": speed}
    if plan:
        row["plan_lane_offset_m"] = [offset, offset, offset]
    return row


def test_trace_states_and_their_summary_hand_worked(tmp_path):
    traces = tmp_path / "run" / "traces"
    traces.mkdir(parents=True)
    rows = [
        _row(0.0, 0.3, 6.0, 8.0),    # 0.3 + 24 sin 6 = 2.81 m: drifting out, 0-0.5 m bin
        _row(0.05, 1.2, 6.0, 8.0, plan=False),  # no plan at this step: not a state
        _row(0.1, 1.2, 6.0, 8.0),    # drifting out, 1-2 m
        _row(0.2, -2.5, -5.0, 6.0),  # drifting out on the right, beyond 2 m
        _row(0.3, 1.5, -5.0, 8.0),   # heading back: not drifting
        _row(0.4, 0.2, 0.5, 8.0),    # on the centre line
    ]
    (traces / "a.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows[:3]))
    (traces / "b.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows[3:]))
    states = recovery_states.trace_states(tmp_path / "run")
    np.testing.assert_allclose(states["offset"], [0.3, 1.2, -2.5, 1.5, 0.2])
    summary = recovery_states.summarize(states)
    assert summary["states"] == 5 and summary["drifting_outwards"] == 3
    assert summary["share_offset_over_1m"] == pytest.approx(3 / 5)
    assert summary["drifting_outwards_by_offset"] == {
        "0-0.5 m": 1, "0.5-1 m": 0, "1-2 m": 1, "2-inf m": 1,
    }
    table = recovery_states.markdown({"planning steps": summary})
    assert "| planning steps | 5 | 60.0 % | 3 (60.0 %) | 1 | 0 | 1 | 1 |" in table


def test_main_writes_the_table(tmp_path, capsys):
    traces = tmp_path / "run" / "traces"
    traces.mkdir(parents=True)
    (traces / "a.jsonl").write_text(json.dumps(_row(0.0, 1.2, 6.0, 8.0)) + "\n")
    assert recovery_states.main(["--configs", "", "--traces", str(tmp_path / "run"),
                                 "--out", str(tmp_path / "out")]) == 0
    saved = json.loads((tmp_path / "out" / "recovery_states.json").read_text())
    assert list(saved.values())[0]["drifting_outwards"] == 1
    assert (tmp_path / "out" / "recovery_states.md").read_text() in capsys.readouterr().out


def test_bad_arguments_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown synthetic_driving config 'nope'"):
        recovery_states.example_states("nope")
    with pytest.raises(ValueError, match="--towns"):
        recovery_states.example_states("tiny", 0)
    with pytest.raises(FileNotFoundError, match="cict drive --traces"):
        recovery_states.trace_states(tmp_path)
