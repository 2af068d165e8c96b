"""Configs in groups: a command's config is a dataclass whose fields are small dataclasses, one per
part of the run (LeRobot's nested configuration dataclasses are the model), while its flags and
the settings its outputs record stay flat, one name per setting.

A group is a field whose ``default_factory`` is a dataclass; any other field is a setting of the
config itself. A setting's flat name is its field's name, or the field's ``metadata["setting"]``
where the group's own word reads better in code (``cfg.estimator.name`` is the setting
``estimator``, the flag ``--estimator``). Flat names are unique within a config."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields, is_dataclass

SETTING = "setting"  # the metadata key of a field's flat name


@dataclass(frozen=True)
class Setting:
    """One setting of a config: its flat name, the group that holds it (None: the config itself)
    and the group's field."""

    name: str
    group: str | None
    field: dataclasses.Field


def _group_class(f: dataclasses.Field):
    factory = f.default_factory
    return factory if factory is not MISSING and isinstance(factory, type) and is_dataclass(factory) else None


def settings_of(cls) -> list[Setting]:
    """Every setting of config class ``cls``, group by group in field order; TypeError when two
    share a flat name."""
    out = []
    for f in fields(cls):
        group = _group_class(f)
        if group is None:
            out.append(Setting(f.metadata.get(SETTING, f.name), None, f))
        else:
            out += [Setting(g.metadata.get(SETTING, g.name), f.name, g) for g in fields(group)]
    names = [s.name for s in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise TypeError(f"{cls.__name__}: the setting {twice[0]!r} is in two groups")
    return out


def settings(cfg) -> dict:
    """``cfg``'s settings by flat name (what its outputs record)."""
    return {s.name: getattr(cfg if s.group is None else getattr(cfg, s.group), s.field.name)
            for s in settings_of(type(cfg))}


def from_settings(cls, values: Mapping):
    """A ``cls`` of settings given by flat name (flags, a recorded settings dict); the others keep
    their defaults. TypeError for a name ``cls`` has not."""
    known = {s.name: s for s in settings_of(cls)}
    unknown = [name for name in values if name not in known]
    if unknown:
        raise TypeError(f"{cls.__name__} has no setting {unknown[0]!r}")
    top, groups = {}, {}
    for name, value in values.items():
        s = known[name]
        (top if s.group is None else groups.setdefault(s.group, {}))[s.field.name] = value
    for f in fields(cls):
        group = _group_class(f)
        if group is not None:
            top[f.name] = group(**groups.get(f.name, {}))
    return cls(**top)
