"""Checkpoint files of every network: atomic writes, safe loads (tensors and plain data only) and
the device they load onto. Training (:mod:`deepfepe.train.checkpoint`) and the model loaders
(:func:`deepfepe.features.superpoint.load_superpoint`, :func:`deepfepe.pose.deepf.load_deepf`) share them."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import torch

from deepfepe.errors import CheckpointError


def device() -> torch.device:
    """``cuda`` when available, else the CPU (the paper profile runs on a GPU unchanged)."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@dataclass
class TrainState:
    """Counters saved with a checkpoint."""

    step: int = 0
    best_metric: float = float("-inf")
    best_step: int = -1
    skipped_steps: int = 0
    history: list[dict[str, float]] = field(default_factory=list)


def save_checkpoint(path: str | Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None, state: TrainState, cfg_hash: str) -> None:
    """Write model/optimiser state dicts and counters atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    payload = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "state": state.__dict__,
        "config_hash": cfg_hash,
    }
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None = None, cfg_hash: str | None = None) -> TrainState:
    """Load a checkpoint written by :func:`save_checkpoint` (``weights_only=True``: tensors and plain data only).

    Raises:
        CheckpointError: naming the file, when it is unreadable or was written for other parameters.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found; run the stage that writes it (snakemake makes it when asked for it)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        model.load_state_dict(payload["model"])
    except Exception as exc:  # torch raises many types for truncated / foreign files
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(exc).__name__}: {exc}); delete it and rerun the stage") from None
    if cfg_hash is not None and payload.get("config_hash") != cfg_hash:
        raise CheckpointError(f"checkpoint {path} was written for other parameters; delete it to start over")
    if optimizer is not None and payload.get("optimizer") is not None:
        optimizer.load_state_dict(payload["optimizer"])
    return TrainState(**payload["state"])
