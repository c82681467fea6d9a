"""SuperPoint network: VGG-style encoder at stride 8, detector head and descriptor head.

Shapes use B batch, H, W image size (divisible by 8), Hc = H / 8, Wc = W / 8, D descriptor size.
Images are float32 (B, 1, H, W) grey in [0, 1].
"""
from __future__ import annotations

import copy
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

from deepfepe.checkpoint_files import device, load_checkpoint
from deepfepe.precision import compute_dtype

CELL = 8  # stride of the coarse grid; one cell covers CELL x CELL pixels
N_CELL = CELL * CELL  # 64 position channels, plus one "no keypoint" dustbin = 65 logits

# Reference widths (width = 1.0): encoder conv pairs, then the hidden width of both heads.
ENCODER_WIDTHS = (64, 64, 128, 128)
HEAD_WIDTH = 256


def scaled(channels: int, width: float) -> int:
    """Hidden width ``channels * width`` rounded to the nearest integer, at least 8."""
    return max(8, int(round(channels * width)))


def conv_bn(c_in: int, c_out: int, kernel: int, relu: bool = True) -> nn.Sequential:
    """Conv (no bias, 'same' padding) -> BatchNorm [-> ReLU]."""
    layers: list[nn.Module] = [
        nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
    ]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SuperPoint(nn.Module):
    """SuperPoint-style interest point detector and descriptor.

    Encoder: four blocks of two 3x3 conv-BN-ReLU layers (64,64 | 64,64 | 128,128 | 128,128 at
    width 1), a 2x2 max-pool between blocks (stride 8 overall). Detector head: 3x3 conv to 256,
    1x1 conv to 65 logits (64 cell positions + dustbin). Descriptor head: 3x3 conv to 256, 1x1 conv
    to ``descriptor_dim``, then L2 normalisation over channels.

    The detector's final 1x1 conv is a plain convolution with a bias (no BatchNorm); the
    descriptor's is followed by BatchNorm as in the reference (the L2 normalisation removes its
    scale anyway). The reference also puts BatchNorm on the detector's logits; that pins every
    logit channel to zero mean and unit variance, so the dustbin can only win through the
    BatchNorm shift, which Adam moves by about ``lr`` per step: after the default profile's 600
    MagicPoint steps the heatmap was still a flat 1/65 everywhere (loss 2.8 against 0.2 without
    it). The original SuperPoint has no BatchNorm there either.

    Args:
        width: multiplier of every hidden width (encoder and head hidden layers), each rounded to
            the nearest integer and at least 8. The 65 logits and ``descriptor_dim`` are not scaled.
        descriptor_dim: D, the descriptor size.
        channels_last: run weights and activations channels-last (the outputs are channels-first
            either way; the same values up to float rounding). False only for benchmarks.
        precision: ``fe.precision`` (:mod:`deepfepe.precision`): the encoder and both heads' 3x3
            layers run in bfloat16 under ``torch.autocast`` where it resolves to bfloat16 on the
            input's device. The heads' last 1x1 convolutions, and so the logits and descriptors,
            stay float32: the keypoints' sub-pixel positions come from differences of those logits.
    """

    def __init__(self, width: float = 1.0, descriptor_dim: int = 256, channels_last: bool = True,
                 precision: str = "float32"):
        super().__init__()
        if width <= 0:
            raise ValueError(f"width must be positive, got {width}")
        self.width = float(width)
        self.descriptor_dim = int(descriptor_dim)
        c1, c2, c3, c4 = (scaled(c, width) for c in ENCODER_WIDTHS)
        ch = scaled(HEAD_WIDTH, width)
        pool = nn.MaxPool2d(2, 2)
        self.encoder = nn.Sequential(
            conv_bn(1, c1, 3), conv_bn(c1, c1, 3), pool,
            conv_bn(c1, c2, 3), conv_bn(c2, c2, 3), pool,
            conv_bn(c2, c3, 3), conv_bn(c3, c3, 3), pool,
            conv_bn(c3, c4, 3), conv_bn(c4, c4, 3),
        )
        self.detector = nn.Sequential(conv_bn(c4, ch, 3), nn.Conv2d(ch, N_CELL + 1, 1))
        self.descriptor = nn.Sequential(conv_bn(c4, ch, 3), conv_bn(ch, self.descriptor_dim, 1, relu=False))
        # Channels-last weights and activations: oneDNN's CPU convolutions are fastest in that layout,
        # and torch's channels-first CPU max-pool is about 10x slower than its channels-last one
        # (a training step of MagicPoint or SuperPoint costs 25-30 % less; benchmarks/bench_features.py).
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        # The layout of forward's desc_coarse: channels-first, except in an InferenceSuperPoint.
        self.desc_format = torch.contiguous_format
        compute_dtype(precision, torch.device("cpu"))  # a bad name fails here, not at the first forward
        self.precision = precision
        self.to(memory_format=self.memory_format)

    def _autocast(self, x: torch.Tensor) -> torch.autocast:
        dtype = compute_dtype(self.precision, x.device)
        return torch.autocast(x.device.type, dtype=dtype, enabled=dtype != torch.float32)

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 1:
            raise ValueError(f"expected a (B, 1, H, W) image batch, got shape {tuple(x.shape)}")
        if x.shape[2] % CELL or x.shape[3] % CELL:
            raise ValueError(f"H and W must be divisible by {CELL}, got {tuple(x.shape[2:])}")
        return self.encoder(x.contiguous(memory_format=self.memory_format))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """x (B, 1, H, W) grey in [0, 1] -> dict(logits (B, 65, Hc, Wc), desc_coarse (B, D, Hc, Wc))."""
        with self._autocast(x):
            feat = self._features(x)
            det_hidden, desc_hidden = self.detector[0](feat), self.descriptor[0](feat)
        logits = self.detector[1](det_hidden.to(x.dtype))
        desc = F.normalize(self.descriptor[1](desc_hidden.to(x.dtype)), p=2, dim=1)
        return {"logits": logits.contiguous(), "desc_coarse": desc.contiguous(memory_format=self.desc_format)}

    def detector_logits(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, 1, H, W) -> the logits (B, 65, Hc, Wc) of :meth:`forward`, to the bit, without the
        descriptor head: for the stages that only detect (homography adaptation, MagicPoint's
        validation), where that head is about a quarter of an inference pass. In training mode the
        descriptor head's BatchNorm statistics are then not updated."""
        with self._autocast(x):
            hidden = self.detector[0](self._features(x))
        return self.detector[1](hidden.to(x.dtype)).contiguous()


class InferenceSuperPoint(nn.Module):
    """A frozen, faster copy of a SuperPoint for extraction (same outputs up to float rounding).

    Every ``Conv2d - BatchNorm2d`` pair is folded into one convolution with the BatchNorm's running
    statistics (``torch.nn.utils.fusion.fuse_conv_bn_eval``: eval-mode BatchNorm is an affine map);
    weights and activations stay channels-last, as in :class:`SuperPoint`.
    ``benchmarks/bench_features.py`` measures both.
    """

    def __init__(self, model: SuperPoint) -> None:
        super().__init__()
        net = copy.deepcopy(model).eval()
        for mod in net.modules():
            if isinstance(mod, nn.Sequential):
                for i in range(len(mod) - 1):
                    if isinstance(mod[i], nn.Conv2d) and isinstance(mod[i + 1], nn.BatchNorm2d):
                        mod[i] = fuse_conv_bn_eval(mod[i], mod[i + 1])
                        mod[i + 1] = nn.Identity()
        net.memory_format = torch.channels_last
        # desc_coarse is only sampled at keypoints (grid_sample), which gives the same bits on the
        # channels-last map, faster, and saves the copy to channels-first (about 3 ms a 2x frame).
        net.desc_format = torch.channels_last
        self.net = net.to(memory_format=torch.channels_last).requires_grad_(False)

    def train(self, mode: bool = True) -> "InferenceSuperPoint":
        if mode:
            raise RuntimeError("InferenceSuperPoint is for extraction only: BatchNorm is folded into the convolutions")
        return super().train(False)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """As :meth:`SuperPoint.forward`; ``logits`` are contiguous (channels-first), ``desc_coarse``
        (B, D, Hc, Wc) is channels-last in memory."""
        return self.net(x)

    def detector_logits(self, x: torch.Tensor) -> torch.Tensor:
        """As :meth:`SuperPoint.detector_logits`."""
        return self.net.detector_logits(x)


def heatmap_from_logits(logits: torch.Tensor) -> torch.Tensor:
    """Keypoint probability map at full resolution.

    Softmax over the 65 channels of each cell, the dustbin (channel 64) dropped, then
    depth-to-space: channel c = dy * 8 + dx of cell (i, j) goes to pixel row 8 i + dy, column 8 j + dx.

    Args:
        logits: (B, 65, Hc, Wc).

    Returns:
        (B, 1, 8 Hc, 8 Wc) heatmap; within each cell, heatmap sum + dustbin probability = 1.
    """
    if logits.ndim != 4 or logits.shape[1] != N_CELL + 1:
        raise ValueError(f"expected (B, {N_CELL + 1}, Hc, Wc) logits, got shape {tuple(logits.shape)}")
    prob = torch.softmax(logits, dim=1)[:, :N_CELL]
    # pixel_shuffle maps channel dy * r + dx (one output channel) to (r i + dy, r j + dx).
    return F.pixel_shuffle(prob, CELL)


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (BatchNorm running statistics are buffers and not counted)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def flops_per_image(model: nn.Module, height: int, width: int) -> int:
    """Estimated FLOPs of one forward pass on a (1, 1, height, width) image.

    Counts only convolutions: 2 x multiply-adds = 2 * C_out * H_out * W_out * (C_in / groups) * kh * kw
    per conv (bias, BatchNorm, ReLU, pooling and normalisation are ignored). Output sizes are
    recorded with forward hooks on one zero image, so any conv stack is handled.
    """
    total = 0

    def hook(module: nn.Conv2d, _inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal total
        kh, kw = module.kernel_size
        per_output = (module.in_channels // module.groups) * kh * kw
        total += 2 * out.shape[1] * out.shape[2] * out.shape[3] * per_output

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    was_training = model.training
    try:
        model.eval()
        param = next(model.parameters(), None)
        device = param.device if param is not None else torch.device("cpu")
        dtype = param.dtype if param is not None else torch.float32
        with torch.no_grad():
            model(torch.zeros(1, 1, height, width, device=device, dtype=dtype))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    return int(total)


def load_superpoint(path: str | Path, width: float, precision: str = "float32") -> SuperPoint:
    """A SuperPoint/MagicPoint checkpoint on the training device, in eval mode."""
    m = SuperPoint(width=width, precision=precision)
    load_checkpoint(path, m)
    return m.to(device()).eval()
