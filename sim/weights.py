"""Loading untrusted safetensors weights into a model, every tensor checked first.

One function for every checkpoint of the project (hand segmenter, affordance network, IEN):
a file that is not readable safetensors, holds other tensor names, shapes or dtypes than
the model built from its config, or carries NaN / Inf, is refused with an error naming the
file and the tensor. Nothing is unpickled (safetensors only).
"""

from __future__ import annotations

from pathlib import Path


def load_checked_weights(model, weights_path: str | Path, error: type[Exception] = ValueError,
                         config_path: str | Path | None = None) -> None:
    """Load ``weights_path`` into ``model`` (a ``torch.nn.Module``) after validating it."""
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    weights_path = Path(weights_path)
    against = f"the config in {config_path}" if config_path is not None else "the model's config"
    try:
        state = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise error(f"{weights_path} is not a readable safetensors file: {exc}") from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise error(f"{weights_path} does not match {against}: "
                    f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
                    f"unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}")
    for name, tensor in state.items():
        want = expected[name]
        if tensor.shape != want.shape or tensor.dtype != want.dtype:
            raise error(f"{weights_path}: tensor {name} has shape {tuple(tensor.shape)} {tensor.dtype}, "
                        f"{against} expects {tuple(want.shape)} {want.dtype}")
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise error(f"{weights_path}: tensor {name} contains NaN or Inf")
    model.load_state_dict(state)
