"""Rebuilding a trained avatar from a checkpoint (imavatar/methods.py builds untrained ones).

The checkpoint is self-contained: the morphable head spec, the network
configuration and the tracer settings travel with the weights, so eval, mesh
export and the viewer need nothing but the file.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import ImavatarError
from ..fields.presets import FieldsConfig
from ..methods import build_avatar
from ..models import ImplicitAvatar
from ..morphable.spec import HeadSpec
from ..render.coarse_mesh import CoarseMesh
from ..render.config import TracerConfig
from .checkpoint import load_checkpoint


@dataclass
class TrainedAvatar:
    """A trained avatar and what a user of it needs beside the weights."""

    avatar: ImplicitAvatar  # or a baseline with the same interface
    method: str
    tracer: TracerConfig
    step: int
    train_expression: np.ndarray  # [F, 50] the training frames' parameters (viewer histograms)
    train_pose: np.ndarray  # [F, 15]
    coarse_mesh: object | None  # the fast path's last mesh, if saved
    path: Path
    config: dict  # the TrainConfig it was trained with (resolution, ...)
    intrinsics: np.ndarray | None  # [4] the training camera


def avatar_from_state(state: dict, path: str | Path = "checkpoint", device="cpu") -> TrainedAvatar:
    path = Path(path)
    for key in ("head", "fields", "model", "tracer"):
        if key not in state:
            raise ImavatarError(f"{path}: not an avatar checkpoint (missing '{key}')")
    spec = HeadSpec.from_arrays(state["head"], source=str(path))
    avatar = build_avatar(spec, "cpu", method=state.get("method", "imavatar"),
                          fields=FieldsConfig.from_dict(state["fields"], source=str(path)))
    try:
        avatar.load_state_dict(state["model"])
    except RuntimeError as err:
        first = str(err).splitlines()[0]
        raise ImavatarError(f"{path}: weights do not fit the stored model configuration ({first})") from None
    avatar.to(device).eval()
    tracer = TracerConfig.from_dict(state["tracer"], source=str(path))
    avatar.bounding_radius = tracer.bounding_radius  # meshes are extracted where it was traced
    dist = state.get("train_params") or {}
    return TrainedAvatar(
        avatar=avatar,
        method=state.get("method", "imavatar"),
        tracer=tracer,
        step=int(state.get("step", 0)),
        train_expression=np.asarray(dist.get("expression", np.zeros((0, 50))), np.float32),
        train_pose=np.asarray(dist.get("pose", np.zeros((0, 15))), np.float32),
        coarse_mesh=CoarseMesh.from_state((state.get("fast_path") or {}).get("mesh")),
        path=path,
        config=dict(state.get("config", {})),
        intrinsics=np.asarray(state["intrinsics"], np.float32) if "intrinsics" in state else None,
    )


def load_trained_avatar(path: str | Path, device="cpu", trust: bool = False) -> TrainedAvatar:
    """Load `imavatar train`'s ckpt.pt; clear errors for missing, corrupt or foreign files.

    trust: also open checkpoints that need the full unpickler (see train/checkpoint.py)."""
    return avatar_from_state(load_checkpoint(path, map_location="cpu", trust=trust), path, device)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ImavatarError(f"--device {name}: CUDA is not available on this machine")
    if name != "cpu" and not name.startswith("cuda"):
        raise ImavatarError(f"--device must be auto, cpu or cuda[:N], got '{name}'")
    return torch.device(name)
