"""Experiments as declared settings.

Each experiment declares its settings as one frozen dataclass (a subclass
of [`Settings`][sphnn.experiments.settings.Settings]): the field defaults are the **quick** profile,
[`Settings.full`][sphnn.experiments.settings.Settings.full] the paper-sized one. ``sphnn reproduce
NAME --set k=v`` replaces fields through
[`Settings.override`][sphnn.experiments.settings.Settings.override], which refuses unknown keys by
name and converts or refuses values by the field's type::

    @dataclass(frozen=True)
    class MassSpring(Settings):
        steps: int = 1500
        lr: float = 3e-3

        @classmethod
        def full(cls):
            return cls(steps=10000, lr=2e-3)

    MassSpring.quick().override({"steps": 30})   # MassSpring(steps=30, lr=0.003)
    MassSpring.quick().override({"stpes": 30})   # ValueError: unknown setting 'stpes' ...
"""

from __future__ import annotations

import abc
import dataclasses
import typing
from dataclasses import dataclass


@dataclass(frozen=True)
class Settings(abc.ABC):
    """Abstract base of the experiments' settings (see the module docstring):
    each experiment's final subclass declares the fields and its ``full()``."""

    @classmethod
    def quick(cls):
        """The quick profile (minutes on two cores): the field defaults."""
        return cls()

    @classmethod
    @abc.abstractmethod
    def full(cls):
        """The paper-sized profile (an experiment whose two profiles agree returns
        ``cls()``)."""

    @classmethod
    def profile(cls, name: str):
        """``quick()`` or ``full()`` by name."""
        if name not in ("quick", "full"):
            raise ValueError(f"profile must be 'quick' or 'full', got {name!r}")
        return cls.quick() if name == "quick" else cls.full()

    @classmethod
    def of(cls, ctx):
        """The settings an experiment runs with: ``ctx.settings`` (what
        [`sphnn.experiments.reproduce`][sphnn.experiments.reproduce] declared), or for a bare
        context its profile with its overrides (keys of other experiments skipped)."""
        if isinstance(getattr(ctx, "settings", None), cls):
            return ctx.settings
        return cls.profile(ctx.profile).override(ctx.overrides, strict=False)

    @classmethod
    def names(cls) -> list[str]:
        """The field names (what ``--set`` may override)."""
        return [f.name for f in dataclasses.fields(cls)]

    def override(self, overrides: dict | None, *, strict: bool = True):
        """A copy with ``overrides`` applied: each key must be a field (``strict``;
        otherwise keys of other experiments are skipped) and each value is
        converted to the field's type (an integer-valued float to ``int``, an
        integer to ``float``, ``true``/``false`` to ``bool``, a scalar or a
        list to a tuple) or refused naming the setting and the expected type."""
        overrides = dict(overrides or {})
        names = self.names()
        unknown = sorted(k for k in overrides if k not in names)
        if unknown and strict:
            raise ValueError(f"unknown setting(s) {unknown} for {type(self).__name__}; "
                             f"expected some of {names}")
        hints = typing.get_type_hints(type(self))
        changes = {k: _convert(k, v, hints[k], getattr(self, k))
                   for k, v in overrides.items() if k in names}
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in dataclasses.asdict(self).items()}


def _convert(name: str, value, kind, default):
    """``value`` as the type ``kind`` of the setting ``name``, or a named error."""
    origin = typing.get_origin(kind)
    if origin is tuple:
        (item, *_) = typing.get_args(kind) or (object,)
        values = value if isinstance(value, list | tuple) else [value]
        return tuple(_convert(name, v, item, None) for v in values)
    if isinstance(value, str) and kind is bool and value.lower() in ("true", "false"):
        return value.lower() == "true"
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"--set {name} expects true or false (default {default!r}), "
                             f"got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
            raise ValueError(f"--set {name} expects an integer (default {default!r}), "
                             f"got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"--set {name} expects a number (default {default!r}), "
                             f"got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"--set {name} expects a name (default {default!r}), got {value!r}")
        return value
    return value


__all__ = ["Settings"]
