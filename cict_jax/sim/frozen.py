"""A cheap ``dataclasses.replace`` for the frozen state records the world makes every step."""

from __future__ import annotations

import dataclasses
import functools
from typing import TypeVar

T = TypeVar("T")


@functools.cache
def _layout(cls: type) -> tuple[frozenset, tuple]:
    """(names that may be replaced, ((name, default factory) of every init=False field))."""
    if not dataclasses.is_dataclass(cls) or hasattr(cls, "__post_init__"):
        raise TypeError(f"frozen.replace: expected a dataclass without __post_init__, got {cls}")
    fresh = []
    for f in dataclasses.fields(cls):
        if not f.init:
            if f.default_factory is dataclasses.MISSING:
                raise TypeError(f"frozen.replace: {cls.__name__}.{f.name} needs a default_factory")
            fresh.append((f.name, f.default_factory))
    names = frozenset(f.name for f in dataclasses.fields(cls) if f.init)
    return names, tuple(fresh)


def replace(obj: T, **changes) -> T:
    """``dataclasses.replace(obj, **changes)`` without running ``__init__``: the other fields
    are shared with ``obj`` and every ``init=False`` field gets a fresh default (its cache of
    derived values). For dataclasses without ``__post_init__`` (nothing to validate), about
    ten times faster than ``dataclasses.replace``.

    Raises:
      TypeError: a name in ``changes`` that is not an init field of ``obj``'s class.
    """
    names, fresh = _layout(type(obj))
    if not names.issuperset(changes):
        raise TypeError(
            f"frozen.replace: {type(obj).__name__} has no init fields "
            f"{sorted(set(changes) - names)}"
        )
    new = object.__new__(type(obj))
    attrs = new.__dict__
    attrs.update(obj.__dict__)
    attrs.update(changes)
    for name, factory in fresh:
        attrs[name] = factory()
    return new
