"""Exception raised by :mod:`deepfepe.geometry` for degenerate or invalid input.

Every validation failure in this package raises :class:`GeometryError`, a
subclass of :class:`ValueError`, so callers may catch either. Errors that concern
specific elements of a batch carry their indices in ``batch_indices`` and name
them in the message (``"batch element(s) [2, 5]: ..."``), never a silent NaN.
"""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["GeometryError"]


class GeometryError(ValueError):
    """Degenerate or invalid input to a geometry function.

    Attributes:
        batch_indices: indices (along the flattened leading batch dimension) of
            the offending batch elements, or an empty tuple when the problem is
            not tied to particular elements (e.g. a wrong tensor shape).
    """

    def __init__(self, message: str, batch_indices: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.batch_indices: tuple[int, ...] = tuple(int(i) for i in batch_indices)


def _bad_indices(mask: torch.Tensor) -> list[int]:
    """Indices where a boolean mask over the (flattened) batch is True."""
    return torch.nonzero(mask.reshape(-1)).reshape(-1).tolist()


def _raise_if_any(mask: torch.Tensor, func: str, problem: str) -> None:
    """Raise :class:`GeometryError` naming the batch elements where ``mask`` holds.

    Args:
        mask: boolean tensor ``(B,)`` (or any shape, flattened), True = bad.
        func: name of the public function, used as message prefix.
        problem: description of the problem, completing
            ``"batch element(s) [i, ...]: <problem>"``.
    """
    if bool(mask.any()):
        idx = _bad_indices(mask)
        shown = idx if len(idx) <= 10 else idx[:10] + ["..."]
        raise GeometryError(f"{func}: batch element(s) {shown}: {problem}", idx)


def _check_finite(x: torch.Tensor, name: str, func: str, batch_dims: int = 1) -> None:
    """Raise if ``x`` holds NaN or +-inf, naming the batch elements concerned.

    Args:
        x: tensor whose first ``batch_dims`` dimensions are batch dimensions.
        name: argument name for the message.
        func: public function name for the message.
    """
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        if batch_dims == 0 or x.dim() == 0:
            raise GeometryError(f"{func}: {name} contains non-finite values (NaN or inf)")
        per_elem = bad.reshape(*x.shape[:batch_dims], -1).any(-1).reshape(-1)
        _raise_if_any(per_elem, func, f"{name} contains non-finite values (NaN or inf)")
