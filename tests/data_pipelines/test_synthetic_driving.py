"""synthetic_driving with action noise: a noisy config builds, frames whose label window holds a
perturbed command are not examples (checked against the drive recorded again), the frames
after a perturbation are, with the right recovery time, and the dropped frames are counted.
(The clean configs are tested in tests/test_synthetic_driving.py.)"""

import dataclasses

import numpy as np
import pytest

from cict_jax import labels
from cict_jax.sim import drive as drive_lib
from cict_jax.sim import world as world_lib
from data_pipelines import build
from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

# The `drive` config shrunk to one tiny town, a clean drive and a perturbed one of 99 frames
# (60 candidate examples), one episode every 4-5 s so that examples remain before and after it.
DRIVE = {c.name: c for c in sd.Builder.BUILDER_CONFIGS}["drive"]
NOISE = dataclasses.replace(DRIVE.noise, gap=(4.0, 5.0), duration=(0.5, 0.8))
NOISY = dataclasses.replace(
    DRIVE,
    name="noisy_test",
    town=sd.TINY_TOWN,
    towns=(("train", 1),),
    drives_per_town=2,
    examples_per_drive=60,
    densities=(("empty", 1.0),),
    workers=0,
    noise=NOISE,
    perturbed_fraction=0.5,
    warmup_frames=30,  # the noise starts once the ego is under way
)
WARMUP = NOISY.warmup_frames


@pytest.fixture(scope="module")
def noisy_build(tmp_path_factory):
    monkeypatch = pytest.MonkeyPatch()
    builder = sd.Builder(
        config=NOISY, data_dir=str(tmp_path_factory.mktemp("noisy")), file_format="array_record"
    )
    printed = []
    monkeypatch.setattr("builtins.print", lambda *a, **k: printed.append(" ".join(map(str, a))))
    try:
        builder.download_and_prepare()
    finally:
        monkeypatch.undo()
    source = builder.as_data_source()["train"]
    examples = [source[i] for i in range(len(source))]
    return examples, printed


def _record(drive_index):
    """The drive recorded again, independently of the builder's example selection."""
    town_seed = sd.split_town_seeds("train", 1)[0]
    town = sd._town(town_seed, NOISY.town)
    noise = NOISE if drive_index == 1 else None
    return drive_lib.record_drive(
        town,
        sd.drive_seed(town_seed, drive_index),
        NOISY.examples_per_drive + NOISY.num_frames - 1 + sd.HORIZON_FRAMES,
        world_lib.WorldConfig(density="empty"),
        warmup_frames=WARMUP,
        noise=noise,
    )


def test_noisy_config_keeps_exactly_the_frames_whose_label_is_clean(noisy_build):
    examples, printed = noisy_build
    k, h = NOISY.num_frames, sd.HORIZON_FRAMES
    dropped_total = 0
    for d in range(2):
        log = _record(d)
        assert log.perturbed.any() == (d == 1)
        expected = [i for i in range(k - 1, len(log) - h) if not log.perturbed[i : i + h + 1].any()]
        dropped_total += len(range(k - 1, len(log) - h)) - len(expected)
        mine = sorted(
            (ex for ex in examples if ex["drive"].decode().endswith(f"drive{d}")),
            key=lambda ex: int(ex["frame"]),
        )
        assert [int(ex["frame"]) for ex in mine] == expected
        for ex in mine:
            assert bool(ex["perturbed_drive"]) == (d == 1)
            i = int(ex["frame"])
            # The label is the future actually driven (no perturbed command in it).
            lab = labels.trajectory_labels(
                log.times,
                log.poses[:, :2],
                log.poses[:, 2],
                i,
                velocities=log.velocities,
                accelerations=log.accelerations,
            )
            np.testing.assert_allclose(ex["trajectory"]["positions"], lab["positions"], atol=1e-4)
            # Seconds since the last perturbed command ended, -1 before any.
            before = np.flatnonzero(log.perturbed[:i])
            if len(before) == 0:
                assert ex["recovering"] == -1.0
            else:
                end = log.times[before[-1] + 1]
                assert ex["recovering"] == pytest.approx(log.times[i] - end, abs=1e-4)
        if d == 0:
            assert len(mine) == NOISY.examples_per_drive
        else:
            # Examples remain before the first episode and right after one (recovery).
            recovering = np.array([ex["recovering"] for ex in mine])
            assert (recovering == -1).any() and (recovering >= 0).any()
            assert recovering[recovering >= 0].min() < 0.5
    assert dropped_total > 0
    report = [line for line in printed if line.startswith("synthetic_driving train:")]
    assert len(report) == 1
    assert f"dropped_perturbed {dropped_total}," in report[0]
    assert "perturbed_drives 1," in report[0]


def test_noisy_drive_regenerates_identically(noisy_build, monkeypatch):
    examples, _ = noisy_build
    stored = {int(ex["frame"]): ex for ex in examples if ex["drive"].decode().endswith("drive1")}
    task = sd.DriveTask("train", sd.split_town_seeds("train", 1)[0], 1, NOISY)
    fresh = dict(sd.drive_examples(task))
    assert sorted(int(key.rsplit("/", 1)[1]) for key in fresh) == sorted(stored)
    for key, ex in fresh.items():
        old = stored[int(key.rsplit("/", 1)[1])]
        np.testing.assert_array_equal(ex["lidar"], old["lidar"])
        assert ex["recovering"] == pytest.approx(old["recovering"])


def test_example_frames_hand_worked(monkeypatch):
    monkeypatch.setattr(sd, "HORIZON_FRAMES", 2)
    perturbed = np.zeros(14, bool)
    perturbed[6] = True
    is_example, needed = sd.example_frames(perturbed, 3)
    # Candidates 2 .. 11; frames 4, 5, 6 see frame 6 in their window i .. i + 2.
    np.testing.assert_array_equal(np.flatnonzero(is_example), [2, 3, 7, 8, 9, 10, 11])
    # Needed: the examples and the 2 frames before each (5 and 6 are history of 7); frame 4
    # precedes no example within 2 frames, and 12, 13 only serve as future.
    np.testing.assert_array_equal(np.flatnonzero(needed), [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11])


def test_drive_config_and_default_name():
    # The default is "small", declared where tfds reads it: a bare name builds "small".
    assert sd.Builder.DEFAULT_BUILDER_CONFIG_NAME == "small"
    names = [c.name for c in sd.Builder.BUILDER_CONFIGS]
    assert names == ["tiny", "small", "full", "drive", "drive_recovery", "drive_drift",
                     "drive_takeover", "drive_relabel", "tiny_relabel", "drive_clean"]
    assert build.get_builder("synthetic_driving").builder_config.name == "small"
    configs = {c.name: c for c in sd.Builder.BUILDER_CONFIGS}
    drive, small = configs["drive"], configs["small"]
    recovery = configs["drive_recovery"]
    assert recovery.towns == drive.towns and recovery.noise.lateral[1] > 1.0
    # drive_drift: the drives of drive_recovery, most of their episodes drifts instead.
    drift = configs["drive_drift"]
    assert drift.towns == recovery.towns and drift.perturbed_fraction == recovery.perturbed_fraction
    assert recovery.noise.drift == (0.0, 0.0) and drift.noise.drift[0] > 0
    assert dataclasses.replace(drift.noise, drift=(0.0, 0.0), drift_probability=0.5,
                               drift_release_offset=2.5) == recovery.noise
    assert small.noise is None and small.perturbed_fraction == 0.0
    assert dict(drive.towns)["train"] > dict(small.towns)["train"]
    assert drive.noise == drive_lib.ActionNoise()
    flags = [sd.is_perturbed_drive(drive, d) for d in range(drive.drives_per_town)]
    assert sum(flags) == round(drive.perturbed_fraction * drive.drives_per_town) > 0
    assert not all(flags)
    assert not any(sd.is_perturbed_drive(small, d) for d in range(small.drives_per_town))
    # drive_relabel: the drives of drive_recovery plus relabelled on-policy logs only.
    relabel, takeover = configs["drive_relabel"], configs["drive_takeover"]
    assert relabel.towns == recovery.towns and relabel.noise == recovery.noise
    assert relabel.takeover_logs and relabel.relabelled_logs and not takeover.relabelled_logs
    # tiny_relabel: tiny's towns (a tiny model's collections are its training towns).
    tiny_relabel, tiny = configs["tiny_relabel"], configs["tiny"]
    assert tiny_relabel.towns == tiny.towns and tiny_relabel.town == tiny.town
    assert tiny_relabel.relabelled_logs and tiny_relabel.perturbed_fraction == 0.0
    # drive_clean records the same drives without the noise (the baseline).
    clean = configs["drive_clean"]
    assert clean.noise is None and clean.perturbed_fraction == 0.0
    for field in ("town", "towns", "drives_per_town", "examples_per_drive", "densities",
                  "warmup_frames"):
        assert getattr(clean, field) == getattr(drive, field)
    # Closed-loop episodes start at rest: so do the drives recorded for them.
    assert drive.warmup_frames == 0 and small.warmup_frames == sd.WARMUP_FRAMES
    info_keys = set(build.get_builder("synthetic_driving/drive").info.features.keys())
    assert {"perturbed_drive", "recovering"} <= info_keys
    assert "recovering" not in build.get_builder("synthetic_driving/small").info.features


def test_bad_noise_settings_are_clear_errors():
    with pytest.raises(ValueError, match="perturbed_fraction"):
        sd.SyntheticDrivingConfig(name="x", noise=NOISE, perturbed_fraction=1.5)
    with pytest.raises(ValueError, match="needs noise"):
        sd.SyntheticDrivingConfig(name="x", perturbed_fraction=0.5)
    with pytest.raises(ValueError, match="warmup_frames"):
        sd.SyntheticDrivingConfig(name="x", warmup_frames=-1)


def test_a_drive_without_warm_up_starts_at_rest(tmp_path):
    config = dataclasses.replace(NOISY, name="rest_test", drives_per_town=1, examples_per_drive=12,
                                 noise=None, perturbed_fraction=0.0, warmup_frames=0)
    builder = sd.Builder(config=config, data_dir=str(tmp_path), file_format="array_record")
    builder.download_and_prepare()
    source = builder.as_data_source()["train"]
    examples = sorted((source[i] for i in range(len(source))), key=lambda e: int(e["frame"]))
    first = examples[0]
    # The first example has K - 1 frames of history: 0.9 s after the reset, still slow.
    assert int(first["frame"]) == NOISY.num_frames - 1
    assert first["timestamp"] == pytest.approx(0.1 * (NOISY.num_frames - 1), abs=1e-6)
    assert first["v0"] < 2.0
    assert [int(e["frame"]) for e in examples] == list(range(9, 21))
    assert np.all(np.diff([float(e["v0"]) for e in examples]) > 0)  # accelerating from rest


def test_noisy_examples_decode_for_training(noisy_build):
    from cict_jax.io import input_pipeline

    examples, _ = noisy_build
    host = input_pipeline.decode_cict_example(examples[0])
    assert host["maps"].shape == (NOISY.num_frames, 200, 400)
    assert host["camera"].shape == (128, 256, 3)
