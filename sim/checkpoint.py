"""Reading a checkpoint folder: a JSON config beside a safetensors file.

One reader for every model folder of the project (the IEN, the affordance network, the hand
segmenter) and for an operator's adaptation state: :class:`CheckpointFolder`. Whatever is wrong
is a :class:`CheckpointError` (a ``ValueError``) with one message form, ``<what> <folder>: <what
is wrong>``; a folder or file that is not there is its subclass :class:`CheckpointNotFound`
(also a ``FileNotFoundError``: a shipped model that is not installed). Weights are checked
tensor by tensor before loading (:func:`sim.weights.load_checked_weights`); nothing is
unpickled. A leaf module: ``sim`` and ``intent`` both read their folders with it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


class CheckpointError(ValueError):
    """A checkpoint folder that is missing, incomplete, corrupted or not of the kind expected."""


class CheckpointNotFound(CheckpointError, FileNotFoundError):
    """The folder, or one of its files, is not there."""


class _WeightsError(Exception):
    """(load_checked_weights' error, re-raised in this module's message form)"""


@dataclass(frozen=True)
class CheckpointFolder:
    """``path`` read as ``what`` (e.g. "IEN checkpoint"): ``config_name`` + ``weights_name``.
    ``hint`` follows the message of a missing folder or file (how to make one)."""

    what: str
    path: Path
    config_name: str = CONFIG_NAME
    weights_name: str = WEIGHTS_NAME
    hint: str = ""

    @property
    def config_path(self) -> Path:
        return Path(self.path) / self.config_name

    @property
    def weights_path(self) -> Path:
        return Path(self.path) / self.weights_name

    def fail(self, problem: str, missing: bool = False) -> CheckpointError:
        """The error to raise: ``<what> <folder>: <problem>``."""
        message = f"{self.what} {self.path}: {problem}{self.hint if missing else ''}"
        return CheckpointNotFound(message) if missing else CheckpointError(message)

    def check_files(self, names: tuple[str, ...] | None = None) -> None:
        """The folder holds ``names`` (default: the config and the weights)."""
        d = Path(self.path)
        if not d.is_dir():
            raise self.fail("the folder does not exist" if not d.exists() else "not a folder", missing=True)
        for name in names or (self.config_name, self.weights_name):
            if not (d / name).is_file():
                raise self.fail(f"missing {name}", missing=True)

    def read_config(self, type_key: str | None = None, type_value: str | None = None, kind: str = "") -> dict:
        """The config as a dict; with ``type_key``, refused unless ``config[type_key] == type_value``
        (``kind`` names what it would then be, e.g. "an IEN config")."""
        self.check_files((self.config_name,))
        try:
            data = json.loads(self.config_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise self.fail(f"{self.config_name} is not valid JSON ({exc})") from None
        except OSError as exc:
            raise self.fail(f"cannot read {self.config_name} ({exc.strerror or exc})") from None
        if not isinstance(data, dict):
            raise self.fail(f"{self.config_name} is not a JSON object")
        if type_key is not None and data.get(type_key) != type_value:
            raise self.fail(f"{self.config_name} is not {kind or type_value} ({type_key} != {type_value})")
        return data

    def load_weights(self, model) -> None:
        """The weights into ``model`` (a ``torch.nn.Module`` built from the config), each tensor
        checked against it first."""
        from sim.weights import load_checked_weights

        self.check_files((self.weights_name,))
        try:
            load_checked_weights(model, self.weights_path, _WeightsError, self.config_name)
        except _WeightsError as exc:
            raise self.fail(str(exc).replace(str(self.weights_path), self.weights_name)) from None

    def read_tensors(self) -> dict:
        """The safetensors file's tensors by name, unchecked (a caller that checks them itself)."""
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        self.check_files((self.weights_name,))
        try:
            return load_file(str(self.weights_path))
        except (SafetensorError, OSError, ValueError) as exc:
            raise self.fail(f"{self.weights_name} is not a readable safetensors file ({exc})") from None
