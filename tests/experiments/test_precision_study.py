"""experiments.precision_study: the statistics over seeds against hand-worked values, the
float32-range verdict, and one end-to-end run of both precisions on synthetic_driving/tiny."""

import json

import numpy as np
import pytest

from experiments import precision_study


def run(precision, seed, ade, iou=0.8, wall=10.0):
    metrics = {name: 1.0 for name in precision_study.COLUMNS}
    metrics.update(ADE=ade, IoU=iou)
    return {"precision": precision, "seed": seed, "metrics": metrics, "train_wall_s": wall}


RUNS = [run("float32", 0, 0.60), run("float32", 1, 0.64), run("float32", 2, 0.62),
        run("bfloat16", 0, 0.61, iou=0.9), run("bfloat16", 1, 0.63, iou=0.9)]


def test_summary_is_mean_sample_std_and_range_over_seeds():
    summary = precision_study.summarize(RUNS)
    ade = summary["float32"]["ADE"]
    assert ade["mean"] == pytest.approx(0.62)
    assert ade["std"] == pytest.approx(0.02)  # sqrt(((-0.02)^2 + 0.02^2) / 2)
    assert (ade["min"], ade["max"], ade["n"]) == (0.60, 0.64, 3)
    assert summary["bfloat16"]["ADE"]["std"] == pytest.approx(np.std([0.61, 0.63], ddof=1))


def test_verdict_checks_each_mean_against_the_float32_range():
    verdict = precision_study.within_reference(precision_study.summarize(RUNS))
    assert verdict["bfloat16"]["ADE"] is True   # 0.62 in [0.60, 0.64]
    assert verdict["bfloat16"]["IoU"] is False  # 0.9 outside [0.8, 0.8]
    table = precision_study.markdown(precision_study.summarize(RUNS), verdict, RUNS)
    assert "| float32 | 3 | 0.620 ± 0.020 |" in table
    assert "outside: IoU." in table


def test_unknown_precision_and_no_seeds_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown precision 'float16'"):
        precision_study.run_study(tmp_path, precisions=["float16"])
    with pytest.raises(ValueError, match="--seeds: expected an integer >= 1"):
        precision_study.run_study(tmp_path, seeds=0)


@pytest.mark.slow  # two trainings of G, D and the trajectory model: ~2 minutes on 2 cores
def test_both_precisions_train_and_evaluate_on_tiny(tmp_path, synthetic_tiny_dir):
    out = tmp_path / "study"
    extra = {"checkpoint_every": 2, "intention.loss.unpaired_route": False}
    result = precision_study.run_study(out, seeds=1, preset_name="tiny", steps=2, extra=extra,
                                       data_dir=synthetic_tiny_dir, eval_limit=8,
                                       progress=False)
    saved = json.loads((out / "results.json").read_text())
    assert [(r["precision"], r["seed"], r["step"]) for r in saved["runs"]] == [
        ("float32", 0, 2), ("bfloat16", 0, 2)]
    for entry in saved["runs"]:
        assert entry["overrides"]["trajectory.compute_dtype"] == entry["precision"]
        assert entry["dataset"] == "synthetic_driving/tiny" and entry["dataset_version"]
        assert np.isfinite(entry["metrics"]["ADE"]) and 0 <= entry["metrics"]["IoU"] <= 1
    # the two precisions train different numbers from the same seed
    ades = [r["metrics"]["ADE"] for r in result["runs"]]
    assert ades[0] != ades[1]
    assert "bfloat16 mean within the float32 range" in (out / "table.md").read_text()
    assert saved["machine"]["cores"] >= 1
