"""Save and load network weights as safetensors (the format the project ships).

A weights file holds the model tensors and, in its metadata, the ``ModelConfig`` as JSON
(``"config"``) plus free-form provenance (``"provenance"``: data, steps, wall time). Loading
rebuilds the network from the stored config and checks every tensor name and shape, so a
mismatched file fails with a message naming the file and the mismatch.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open
from safetensors.torch import save as safetensors_bytes

from zerograsp_env.cache import atomic_write_bytes
from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .model import ModelConfig, ZeroGraspNet

__all__ = ["DEFAULT_WEIGHTS", "ExportConfig", "build_parser", "export_checkpoint", "load_model", "load_weights",
           "main", "read_weights", "save_weights", "transfer_weights"]

_DTYPES = {"float32": torch.float32, "float16": torch.float16}

#: The weights the policy loads by default.
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "zerograsp.safetensors"


def save_weights(model: ZeroGraspNet, path: str | Path, provenance: dict | None = None,
                 dtype: torch.dtype | None = None) -> Path:
    """Write ``model``'s tensors and config to ``path`` atomically (parent folders created).

    ``dtype`` (e.g. ``torch.float16``) stores the floating-point tensors in that type (half
    the file for float16); loading casts them back to the network's dtype. Integer tensors
    (counters) keep theirs."""
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    if dtype is not None:
        tensors = {k: v.to(dtype) if v.is_floating_point() else v for k, v in tensors.items()}
    meta = {"config": json.dumps(dataclasses.asdict(model.config)), "provenance": json.dumps(provenance or {})}
    return atomic_write_bytes(path, safetensors_bytes(tensors, metadata=meta))


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """The tensors and the metadata (``"config"``, ``"provenance"``: JSON strings) of a weights
    file; :class:`ZeroGraspError` naming the file when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise ZeroGraspError(f"weights file {str(path)!r} does not exist; train with `zerograsp-train` first")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ZeroGraspError(f"weights file {str(path)!r} is not a readable safetensors file: {exc}") from exc
    return tensors, meta


def load_model(path: str | Path | None = None, config: ModelConfig | None = None, device: str = "cpu") -> ZeroGraspNet:
    """Build the network from a weights file (default :data:`DEFAULT_WEIGHTS`).

    Args:
        path: Weights file.
        config: Expected configuration; default the one stored in the file.
        device: Torch device.

    Raises:
        ZeroGraspError: Missing or unreadable file, no stored config, or tensors that do not
            match the network (missing, unexpected or differently shaped, named in the message).
    """
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    tensors, meta = read_weights(path)
    if config is None:
        if "config" not in meta:
            raise ZeroGraspError(f"weights file {str(path)!r} has no 'config' metadata; pass the config explicitly")
        config = ModelConfig(**json.loads(meta["config"]))
    model = ZeroGraspNet(config)
    load_weights(model, path, tensors=tensors)
    return model.to(device).eval()


def load_weights(model: ZeroGraspNet, path: str | Path, tensors: dict | None = None) -> ZeroGraspNet:
    """Load the tensors of ``path`` into ``model``, checking names and shapes strictly."""
    path = Path(path)
    if tensors is None:
        tensors, _ = read_weights(path)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = sorted(k for k in set(expected) & set(tensors) if tuple(expected[k].shape) != tuple(tensors[k].shape))
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} tensors (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} tensors (e.g. {unexpected[:3]})")
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} shape mismatches (e.g. {k}: file {tuple(tensors[k].shape)} vs model {tuple(expected[k].shape)})")
        raise ZeroGraspError(f"weights file {str(path)!r} does not match the network: " + "; ".join(parts))
    model.load_state_dict(tensors, strict=True)
    return model


def transfer_weights(model: ZeroGraspNet, path: str | Path) -> dict:
    """Initialise ``model`` from a weights file of another configuration, level by level.

    Every tensor of ``model`` whose :meth:`ZeroGraspNet.level_key` (its name with the octree
    level in place of the list index) and shape match a tensor of the file is copied; the others
    keep their fresh initialisation. With ``zerograsp`` from ``zerograsp-large`` this copies
    levels 3 to 6 of the encoder and decoder, the transformer, the CVAE and the occlusion
    encoder, and leaves the new level-2 layers fresh.

    Returns:
        ``{"copied": n, "fresh": [names]}`` (names in ``model``'s state dict).

    Raises:
        ZeroGraspError: As :func:`load_model` (the file is loaded as its own stored config).
    """
    source = load_model(path)
    by_level = {source.level_key(k): v for k, v in source.state_dict().items()}
    state = model.state_dict()
    copied, fresh = {}, []
    for name, value in state.items():
        src = by_level.get(model.level_key(name))
        if src is not None and tuple(src.shape) == tuple(value.shape):
            copied[name] = src
        else:
            fresh.append(name)
    model.load_state_dict({**state, **copied}, strict=True)
    return {"copied": len(copied), "fresh": fresh}


def export_checkpoint(checkpoint: str | Path, out: str | Path, dtype: str = "float32") -> Path:
    """Write the weights of a training checkpoint (``policy.train``'s ``checkpoint.pt``) to a
    safetensors file, with the step, wall time and data folder as provenance; ``dtype``
    ``"float16"`` halves the file (the ablation weights ship so)."""
    if dtype not in _DTYPES:
        raise ZeroGraspError(f"dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise ZeroGraspError(f"checkpoint {str(checkpoint)!r} does not exist")
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    model = ZeroGraspNet(ModelConfig(**state["config"]))
    model.load_state_dict(state["model"])
    return save_weights(model, out, {
        "checkpoint": str(checkpoint), "steps": int(state["step"]), "wall_time_s": round(float(state["elapsed_s"]), 1),
        "data": state.get("data"), "config_name": state.get("config_name"), "train_config": state.get("train_config"),
        "stored_dtype": dtype, **(state.get("lineage") or {}),
    }, dtype=_DTYPES[dtype])


@dataclasses.dataclass(frozen=True)
class ExportConfig:
    """Export the weights of a training checkpoint to safetensors.

    Attributes:
        checkpoint: Training checkpoint (required): RUN/checkpoint.pt of zerograsp-train.
        out: Weights file to write (required), e.g. policy/weights/zerograsp.safetensors.
        dtype: Stored type of the floating-point tensors: float32, or float16 (half the file;
            the network still runs in float32).
    """

    checkpoint: str | None = None
    out: str | None = None
    dtype: str = "float32"

    def __post_init__(self) -> None:
        if not self.checkpoint or not self.out:
            raise ZeroGraspError("--checkpoint FILE and --out FILE are required")


def build_parser():
    """The ``zerograsp-export-weights`` parser: every :class:`ExportConfig` field."""
    return config_parser(ExportConfig, prog="zerograsp-export-weights", choices={"dtype": sorted(_DTYPES)})


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-export-weights --checkpoint RUN/checkpoint.pt --out FILE.safetensors``."""
    cfg = config_from_args(ExportConfig, build_parser().parse_args(argv))
    path = export_checkpoint(cfg.checkpoint, cfg.out, cfg.dtype)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
