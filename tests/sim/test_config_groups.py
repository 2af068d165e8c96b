"""sim.config_groups: a config of groups read and made by flat setting names."""

from dataclasses import dataclass, field

import pytest

from sim.config_groups import SETTING, from_settings, settings, settings_of


@dataclass
class Channel:
    latency_ms: float = 150.0
    name: str = field(default="wifi", metadata={SETTING: "channel_name"})


@dataclass
class Run:
    seed: int = 0
    channel: Channel = field(default_factory=Channel)


@dataclass
class Clash:
    latency_ms: float = 1.0
    channel: Channel = field(default_factory=Channel)


def test_settings_are_flat_and_named_by_metadata():
    cfg = Run(seed=3, channel=Channel(latency_ms=300.0))
    assert settings(cfg) == {"seed": 3, "latency_ms": 300.0, "channel_name": "wifi"}
    assert [(s.name, s.group) for s in settings_of(Run)] == [("seed", None), ("latency_ms", "channel"),
                                                             ("channel_name", "channel")]


def test_from_settings_round_trips_and_keeps_defaults():
    cfg = from_settings(Run, {"latency_ms": 0.0, "channel_name": "5g"})
    assert cfg == Run(channel=Channel(latency_ms=0.0, name="5g"))
    assert from_settings(Run, settings(cfg)) == cfg
    assert from_settings(Run, {}) == Run()
    assert from_settings(Run, {}).channel is not Run().channel  # each config its own group objects


def test_an_unknown_or_doubled_setting_is_refused():
    with pytest.raises(TypeError, match="Run has no setting 'name'"):
        from_settings(Run, {"name": "x"})  # the field's name is not its setting's
    with pytest.raises(TypeError, match="'latency_ms' is in two groups"):
        settings_of(Clash)
