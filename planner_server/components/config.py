"""One configuration mechanism for every method: dataclasses with a strict ``from_dict``, ``to_dict``,
``validate``, ``tiny`` and ``with_overrides`` (dotted ``section.field`` overrides through
``shared.overrides``, the same ``--set`` grammar as every command).

A method's config is a ``Config`` dataclass. Its fields are plain values or sections (nested
``Config`` dataclasses); an override ``section.field=VALUE`` sets a section's field. A flat config
(one section's worth of fields, e.g. BC's) names its section in ``SECTION`` (``"bc"``), so its
overrides read ``bc.field=VALUE`` like everyone else's.
"""
from __future__ import annotations

import dataclasses
import typing
from typing import Any, ClassVar, Mapping, Optional, TypeVar

from shared.overrides import OverrideError, apply_overrides

C = TypeVar("C", bound="Config")


class ConfigError(ValueError):
    pass


def check(cond: bool, msg: str) -> None:
    """``ConfigError(msg)`` unless ``cond``."""
    if not cond:
        raise ConfigError(msg)


class Config:
    """Mixin for a method's config dataclass (see the module docstring)."""

    SECTION: ClassVar[Optional[str]] = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls: type[C], d: Mapping[str, Any]) -> C:
        """Strict: unknown keys are an error naming the known ones; sections are built recursively;
        list values of tuple fields become tuples. The result is validated."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"{cls.__name__}: expected a mapping, got {type(d).__name__}")
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(names))
        check(not unknown, f"unknown {cls.__name__} field(s) {unknown}; known: {', '.join(names)}")
        kw = {}
        for k, v in d.items():
            t = hints.get(k)
            if isinstance(t, type) and dataclasses.is_dataclass(t) and issubclass(t, Config):
                kw[k] = t.from_dict(v)
            elif (t is tuple or typing.get_origin(t) is tuple) and isinstance(v, list):
                kw[k] = tuple(v)
            else:
                kw[k] = v
        obj = cls(**kw)
        obj.validate()
        return obj

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self: C) -> C:
        """Check the values (subclasses add their rules); returns ``self``."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Config):
                v.validate()
        return self

    @classmethod
    def tiny(cls: type[C]) -> C:
        """The tiny configuration (tests: seconds on 2 cores)."""
        return cls()

    # ------------------------------------------------------------------ overrides
    def override_view(self) -> dict:
        """The nested dict ``section.field`` overrides address."""
        return {self.SECTION: self.to_dict()} if self.SECTION else self.to_dict()

    def with_overrides(self: C, overrides: Optional[Mapping[str, Any]], what: Optional[str] = None) -> C:
        """A copy with dotted ``overrides`` applied (unknown names and wrong types are errors)."""
        if not overrides:
            return self
        what = what or f"{self.SECTION or type(self).__name__} config"
        try:
            d = apply_overrides(self.override_view(), dict(overrides), what)
        except OverrideError as e:
            raise ConfigError(str(e)) from None
        return type(self).from_dict(d[self.SECTION] if self.SECTION else d)


def resolve(cls: type[C], args=None, world_preset: Optional[Mapping[str, Any]] = None) -> C:
    """A training run's config: ``cls()`` (``cls.tiny()`` with ``--tiny``), then the world's preset for
    the method, then ``--set SECTION.FIELD=VALUE`` (``args.overrides``)."""
    cfg = cls.tiny() if getattr(args, "tiny", False) else cls()
    over = dict(world_preset or {})
    over.update(getattr(args, "overrides", None) or {})
    cfg = cfg.with_overrides(over)
    cfg.validate()
    return cfg


def plan_overrides(cfg: C, overrides: Optional[Mapping[str, Any]], fields=None, section: str = "plan") -> C:
    """Test-time ``plan.FIELD`` settings (``sim-client eval --set plan.FIELD=V``, ``planner-server
    --set``) applied to ``cfg``'s ``section`` (``plan``, or a flat config's own section). ``fields``
    limits which of that section's fields count as test-time settings."""
    over = dict(overrides or {})
    if fields is not None:
        bad = sorted(set(over) - set(fields))
        check(not bad, f"unknown plan setting(s) {', '.join(bad)} for this method; known: {', '.join(fields)}")
    return cfg.with_overrides({f"{section}.{k}": v for k, v in over.items()}, what="plan settings")
