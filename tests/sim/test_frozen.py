"""frozen.replace: dataclasses.replace's result without __init__."""

import dataclasses

import numpy as np
import pytest

from cict_jax.sim import frozen


@dataclasses.dataclass(frozen=True)
class _Record:
    a: np.ndarray
    b: int
    cache: dict = dataclasses.field(default_factory=dict, init=False, compare=False)


def test_replace_equals_dataclasses_replace_with_a_fresh_cache():
    old = _Record(np.arange(3), 4)
    old.cache["x"] = 1
    new = frozen.replace(old, b=5)
    ref = dataclasses.replace(old, b=5)
    assert new == ref and type(new) is _Record
    assert new.a is old.a and new.b == 5 and old.b == 4
    assert new.cache == {} and new.cache is not old.cache
    with pytest.raises(dataclasses.FrozenInstanceError):
        new.b = 6


def test_replace_rejects_unknown_fields_and_validating_classes():
    with pytest.raises(TypeError, match="no init fields.*cache"):
        frozen.replace(_Record(np.zeros(1), 1), cache={})

    @dataclasses.dataclass(frozen=True)
    class Checked:
        a: int

        def __post_init__(self):
            pass

    with pytest.raises(TypeError, match="__post_init__"):
        frozen.replace(Checked(1), a=2)
