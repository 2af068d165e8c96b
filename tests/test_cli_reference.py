"""Configs in groups, flags and settings as they were: each CLI's flags (where each goes, its
default, type and choices) and the settings it records for a few argv against the reference in
tests/data/cli_reference.json (tests/cli_reference.py: how it is made)."""

import json

import pytest

from tests import cli_reference as ref


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(ref.REFERENCE.read_text())


@pytest.mark.parametrize("cli", list(ref.CLIS))
def test_flags_are_unchanged(cli, reference):
    flags = json.loads(json.dumps(ref.flags_of(ref.parser_of(cli, ref.CLIS[cli]), ref.REPO)))
    assert flags == reference["flags"][cli]


@pytest.mark.parametrize("index", range(len(ref.SETTINGS_ARGV)))
def test_recorded_settings_are_unchanged(index, reference):
    cli, argv = ref.SETTINGS_ARGV[index]
    want = reference["settings"][index]
    assert (want["cli"], want["argv"]) == (cli, argv)
    assert ref.settings_of(cli, argv, ref.REPO) == want["settings"]


def test_a_sweep_cells_settings_are_unchanged(reference):
    assert ref.sweep_settings(ref.REPO) == reference["sweep_cell_settings"]


def test_a_changed_flag_is_caught(reference):
    flags = ref.flags_of(ref.parser_of("scenarios.pickup", []), ref.REPO)
    flags["--th-target"]["default"] = 0.7
    assert flags != reference["flags"]["scenarios.pickup"]


@pytest.mark.parametrize("path", ["scenarios.config:PickupConfig", "intent.train_config:TrainConfig",
                                  "control.config:ExecutorConfig", "sim.user:UserStyle",
                                  "intent.ien:IENConfig"])
def test_each_group_is_small(path):
    """Configs in groups: no group (nor the config itself) over 15 fields."""
    import dataclasses
    import importlib

    from sim.config_groups import settings_of

    module, name = path.split(":")
    cls = getattr(importlib.import_module(module), name)
    sizes = {None: len(dataclasses.fields(cls))}
    for s in settings_of(cls):
        if s.group is not None:
            sizes[s.group] = sizes.get(s.group, 0) + 1
    assert max(sizes.values()) <= 15, sizes
    assert len(sizes) > 2  # (in groups, not flat)
