"""Arithmetic precision of the convolutional feature network (``fe.precision``).

``auto`` runs SuperPoint's convolutions in bfloat16 where the device multiplies bfloat16 natively
(a CPU with AVX512-BF16 or AMX, a CUDA GPU that supports it) and in float32 elsewhere: a CPU
without those instructions would emulate bfloat16 and run slower than float32. ``float32`` and
``bfloat16`` force one. Parameters, optimiser state, losses and every geometric computation stay
float32 either way (:class:`deepfepe.features.superpoint.SuperPoint` says which layers run in
the lower precision).
"""
from __future__ import annotations

import functools

import torch

PRECISIONS = ("auto", "float32", "bfloat16")


@functools.lru_cache(maxsize=None)
def native_bfloat16(device: torch.device) -> bool:
    """Whether ``device`` has bfloat16 multiply instructions (not an emulation through float32)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        cpu = torch.cpu
        checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)
    return False


def compute_dtype(precision: str, device: torch.device) -> torch.dtype:
    """The dtype ``precision`` (one of :data:`PRECISIONS`) means on ``device``."""
    if precision not in PRECISIONS:
        raise ValueError(f"fe.precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return torch.bfloat16 if native_bfloat16(device) else torch.float32
    return torch.bfloat16 if precision == "bfloat16" else torch.float32


def dtype_name(dtype: torch.dtype) -> str:
    """``torch.bfloat16`` -> ``"bfloat16"`` (for logs and run records)."""
    return str(dtype).removeprefix("torch.")
