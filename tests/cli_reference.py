"""The flags and the recorded settings of the CLIs whose configs are dataclasses of groups
(``scenarios.pickup``, ``scenarios.live``, ``scenarios.sweep``, ``intent.train``), kept in
``tests/data/cli_reference.json`` so that regrouping a config changes neither a flag nor a setting
an output records (``tests/test_cli_reference.py``). Made from the code before issue 28's config
groups; regenerate it only on purpose (a flag or a setting is meant to change)::

    python -m tests.cli_reference --write
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from unittest import mock

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "tests" / "data" / "cli_reference.json"
# the CLIs and the least argv each parser accepts (their required flags)
CLIS = {
    "scenarios.pickup": [],
    "scenarios.live": ["--source", "rec.npz"],
    "scenarios.sweep": ["--out", "sw"],
    "intent.train": ["--modality", "depth", "--scene", "ao", "--data", "d", "--out", "o"],
}
# argv whose settings are recorded: (CLI, argv); each is parsed and its config's settings kept
SETTINGS_ARGV = [
    ("scenarios.pickup", ["--compare", "--seed", "100", "--trials", "1", "--json", "out/p.json"]),
    ("scenarios.pickup", ["--hedge", "--estimator", "motion", "--adapt", "--latency-ms", "300", "--jitter-ms",
                          "0", "--th-target", "0.8", "--commit-frames", "1", "--recordings", "recs",
                          "--video", "v.mp4", "--plot", "p.png", "--rerun", "r.rrd", "--serial-planning",
                          "--ien-horizon-frames", "0", "--max-episode-s", "12"]),
    ("scenarios.live", ["--source", "rec.npz", "--mode", "hedge", "--estimator", "nearest", "--json", "l.json"]),
    ("intent.train", ["--modality", "rgb-hand", "--scene", "o", "--data", "d", "--out", "o", "--lr", "0.01",
                      "--resume", "--zoom", "0.2", "--init-from", "ck", "--threads", "2"]),
]


class _Parsed(Exception):
    """Raised in place of parsing: carries the parser the CLI built."""

    def __init__(self, parser):
        super().__init__()
        self.parser = parser


def parser_of(cli: str, argv: list[str]) -> argparse.ArgumentParser:
    """The argument parser ``cli``'s ``parse_args`` builds (caught at its first parse)."""
    module = importlib.import_module(cli)

    def capture(self, *args, **kwargs):
        raise _Parsed(self)

    with mock.patch.object(argparse.ArgumentParser, "parse_known_args", capture):
        try:
            module.parse_args(argv)
        except _Parsed as parsed:
            return parsed.parser
    raise AssertionError(f"{cli}.parse_args parsed nothing")


def _plain(value, repo: Path):
    """A JSON value of a default or setting, the repository's paths relative to it."""
    if isinstance(value, (list, tuple)):
        return [_plain(v, repo) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v, repo) for k, v in value.items()}
    if isinstance(value, (Path, str)):
        root = str(Path(repo).resolve()) + "/"
        return str(value)[len(root):] if str(value).startswith(root) else str(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def flags_of(parser: argparse.ArgumentParser, repo: Path) -> dict:
    """Every flag of ``parser``: where it goes, its default, type, choices and kind (help texts left out)."""
    out = {}
    for action in parser._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        out[" ".join(action.option_strings)] = {
            "dest": action.dest, "default": _plain(action.default, repo),
            "type": getattr(action.type, "__name__", None), "choices": _plain(action.choices, repo),
            "required": action.required, "action": type(action).__name__, "nargs": action.nargs}
    return out


def settings_of(cli: str, argv: list[str], repo: Path, settings=None) -> dict:
    """The settings that ``cli`` records for ``argv`` (``settings``: config -> its flat settings
    dict; by default ``sim.config_groups.settings``)."""
    if settings is None:
        from sim.config_groups import settings
    cfg = importlib.import_module(cli).parse_args(argv)
    if isinstance(cfg, tuple):  # scenarios.live: (PickupConfig, LiveOptions)
        cfg = cfg[0]
    return _plain(settings(cfg), repo)


def sweep_settings(repo: Path, settings=None) -> dict:
    """The pickup settings a sweep's cell runs with (``SweepConfig.pickup_config``)."""
    if settings is None:
        from sim.config_groups import settings
    from scenarios.sweep import parse_args

    sweep = parse_args(["--out", "sw", "--modes", "reactive", "hedge", "--estimator", "motion", "--adapt", "--latency-ms", "300"])
    return _plain(settings(sweep.pickup_config(sweep.cells()[0])), repo)


def reference_of(repo: Path, settings=None) -> dict:
    return {"flags": {cli: flags_of(parser_of(cli, argv), repo) for cli, argv in CLIS.items()},
            "settings": [{"cli": cli, "argv": argv, "settings": settings_of(cli, argv, repo, settings)}
                         for cli, argv in SETTINGS_ARGV],
            "sweep_cell_settings": sweep_settings(repo, settings)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.cli_reference", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help=f"write {REFERENCE.relative_to(REPO)}")
    args = ap.parse_args(argv)
    new = reference_of(REPO)
    if args.write:
        REFERENCE.parent.mkdir(parents=True, exist_ok=True)
        REFERENCE.write_text(json.dumps(new, indent=1) + "\n")
        print(f"wrote {REFERENCE}")
        return 0
    same = json.loads(REFERENCE.read_text()) == json.loads(json.dumps(new))
    print("the CLIs' flags and settings are unchanged" if same else "the CLIs' flags or settings changed")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
