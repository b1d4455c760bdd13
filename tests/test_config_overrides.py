"""``--set key=value`` for every bool, int, float and tuple field of both trainers' configs,
enumerated with ``dataclasses.fields`` (a new field is covered without editing this file): a
valid value is applied with the field's type, an invalid one is an error naming the key, and
the command writes nothing to the workdir then.

The fields go through ``config.replace(preset, parse_overrides([...]), "--set")``, the call
both ``cict train`` and ``cict train-trajectory`` make; a handful also through the CLI."""

import dataclasses
import json
import math
import typing

import pytest

from cict_jax import cli
from cict_jax import config as config_lib
from cict_jax.train import loop

TRAINERS = {
    "train": (config_lib.preset, "tiny"),
    "train-trajectory": (config_lib.trajectory_preset, "tiny"),
}


def leaf_fields(cls, prefix=""):
    """(dotted key, type) of every non-dataclass field of ``cls``, recursively."""
    for field in dataclasses.fields(cls):
        hint = config_lib.field_types(cls)[field.name]
        if dataclasses.is_dataclass(hint):
            yield from leaf_fields(hint, f"{prefix}{field.name}.")
        else:
            yield f"{prefix}{field.name}", hint


def get(config, dotted):
    for part in dotted.split("."):
        config = getattr(config, part)
    return config


def _kind(hint):
    if hint in (bool, int, float):
        return hint.__name__
    if typing.get_origin(hint) is tuple:
        return "tuple"
    return None


FIELDS = [
    (trainer, key, hint)
    for trainer, (make, name) in TRAINERS.items()
    for key, hint in leaf_fields(type(make(name)))
    if _kind(hint)
]


def apply(trainer, key, text):
    make, name = TRAINERS[trainer]
    return config_lib.replace(make(name), config_lib.parse_overrides([f"{key}={text}"]), "--set")


def _scalar_texts(value, kind):
    """Candidate texts of another value of a field, most informative first."""
    if kind == "bool":
        return [str(not value).lower(), "off" if value else "yes"]
    if kind == "int":
        return [str(c) for c in (value + 1, 2 * value, value + 128, value - 1, 1) if c != value]
    return [repr(c) for c in (value * 0.5, value * 2.0, value + 1.0, 0.25) if c != value]


def candidates(value, hint):
    """Texts for another value of the field, then (for bools, and for tuples whose items are
    constrained together, e.g. a rotation) its own value written out."""
    kind = _kind(hint)
    if kind == "bool":  # a flag that one trainer fixes (its other value is refused) keeps its own
        return [(t, True) for t in _scalar_texts(value, kind)] + [(str(value).lower(), False)]
    if kind != "tuple":
        return [(t, True) for t in _scalar_texts(value, kind)]
    (item,) = typing.get_args(hint)[:1]
    if item is int:
        changed = [v + 1 for v in value]
    else:
        changed = [v * 1.0625 if v else 0.0 for v in value]
    out = [("[" + ", ".join(map(str, changed)) + "]", True), (",".join(map(str, changed)), True)]
    out += [("[" + ", ".join(map(str, value)) + "]", False), (",".join(map(str, value)), False)]
    return out


@pytest.mark.parametrize("trainer, key, hint", FIELDS, ids=[f"{t}:{k}" for t, k, _ in FIELDS])
def test_a_valid_value_is_applied_with_the_fields_type(trainer, key, hint):
    make, name = TRAINERS[trainer]
    current = get(make(name), key)
    errors = []
    for text, changes in candidates(current, hint):
        try:
            config = apply(trainer, key, text)
        except config_lib.ConfigError as err:  # a constraint beyond the type (e.g. > 0)
            errors.append(str(err))
            continue
        value = get(config, key)
        expected_type = tuple if _kind(hint) == "tuple" else hint
        assert type(value) is expected_type
        if expected_type is tuple:
            (item,) = typing.get_args(hint)[:1]
            assert all(type(v) is item for v in value)
            parsed = json.loads(text) if text.startswith("[") else text.split(",")
            assert value == tuple(item(v) for v in parsed)
        elif hint is bool:
            assert value is (text in ("true", "yes"))
        else:
            assert value == hint(text) and math.isfinite(value)
        assert (value != current) == changes
        # Nothing else moved.
        others = {k: get(config, k) for k, _ in leaf_fields(type(config)) if k != key}
        assert others == {k: get(make(name), k) for k in others}
        # The saved form (config.json) reads back to the same value and type.
        back = config_lib.from_dict(type(config), json.loads(json.dumps(
            config_lib.to_dict(config))))
        assert get(back, key) == value and type(get(back, key)) is type(value)
        return
    pytest.fail(f"no accepted value for {key}: {errors}")


def invalid_texts(hint):
    kind = _kind(hint)
    if kind == "bool":
        return ["maybe", "2", ""]
    if kind == "int":
        return ["abc", "2.5", "1e3", ""]
    if kind == "float":
        return ["abc", "nan", "inf", ""]
    (item,) = typing.get_args(hint)[:1]
    return ["[1, \"x\"]", "a,b", "[1, 2"] if item is int else ["1,abc", "[1, null]", "[nan]"]


@pytest.mark.parametrize("trainer, key, hint", FIELDS, ids=[f"{t}:{k}" for t, k, _ in FIELDS])
def test_an_invalid_value_is_an_error_naming_the_key(trainer, key, hint):
    for text in invalid_texts(hint):
        with pytest.raises(config_lib.ConfigError) as err:
            apply(trainer, key, text)
        assert f"--set {key}" in str(err.value), (text, str(err.value))


def test_every_kind_of_field_is_covered():
    kinds = {(t, _kind(h)) for t, _, h in FIELDS}
    assert kinds == {(t, k) for t in TRAINERS for k in ("bool", "int", "float", "tuple")}
    assert len(FIELDS) > 60


# The CLI: overrides reach the trainer as typed values; invalid ones write nothing.
HANDFUL = {
    "train": [("intention.loss.unpaired_route", "False", False),
              ("trajectory.max_speed", "12.5", 12.5), ("seed", "7", 7),
              ("trajectory.head_hidden", "16,16,16", (16, 16, 16))],
    "train-trajectory": [("model.use_v0", "no", False), ("loss.lambda_velocity", "0", 0.0),
                         ("max_to_keep", "2", 2), ("model.conv_features", "[4, 4, 8, 8]",
                                                   (4, 4, 8, 8))],
}


@pytest.mark.parametrize("trainer", sorted(HANDFUL))
def test_the_cli_applies_typed_overrides(trainer, tmp_path, monkeypatch):
    seen = {}

    def capture(config, workdir, **kwargs):
        seen["config"] = config
        return {}

    monkeypatch.setattr(loop, "train_and_evaluate", capture)
    sets = [a for key, text, _ in HANDFUL[trainer] for a in ("--set", f"{key}={text}")]
    assert cli.main([trainer, "--preset", "tiny", "--workdir", str(tmp_path / "w"),
                     "--no-progress", *sets]) == 0
    for key, _, expected in HANDFUL[trainer]:
        value = get(seen["config"], key)
        assert value == expected and type(value) is type(expected)


@pytest.mark.parametrize("trainer", sorted(HANDFUL))
@pytest.mark.parametrize("override", ["intention.loss.unpaired_route=maybe", "seed=abc",
                                      "max_to_keep=0", "batch_size=-1", "num_steps=1.5"])
def test_the_cli_rejects_invalid_overrides_before_writing(trainer, override, tmp_path, capsys):
    if trainer == "train-trajectory" and override.startswith("intention"):
        override = "model.use_v0=maybe"
    workdir = tmp_path / "w"
    assert cli.main([trainer, "--preset", "tiny", "--workdir", str(workdir), "--data-dir",
                     str(tmp_path / "data"), "--set", override]) == 2
    key = override.partition("=")[0]
    assert key.rpartition(".")[2] in capsys.readouterr().err
    assert not workdir.exists() and not (tmp_path / "data").exists()
