"""fe.precision: SuperPoint's convolutions in bfloat16, its outputs and parameters in float32."""
from __future__ import annotations

import pytest
import torch

from deepfepe.features.superpoint import InferenceSuperPoint, SuperPoint
from deepfepe.precision import compute_dtype, native_bfloat16

CPU = torch.device("cpu")


def _pair(seed: int = 0) -> tuple[SuperPoint, SuperPoint]:
    torch.manual_seed(seed)
    ref = SuperPoint(width=0.25, descriptor_dim=32)
    low = SuperPoint(width=0.25, descriptor_dim=32, precision="bfloat16")
    low.load_state_dict(ref.state_dict())
    return ref, low


def test_compute_dtype_names() -> None:
    assert compute_dtype("float32", CPU) is torch.float32
    assert compute_dtype("bfloat16", CPU) is torch.bfloat16
    assert compute_dtype("auto", CPU) is (torch.bfloat16 if native_bfloat16(CPU) else torch.float32)
    with pytest.raises(ValueError, match="fe.precision must be one of"):
        compute_dtype("half", CPU)
    with pytest.raises(ValueError, match="fe.precision"):
        SuperPoint(width=0.25, precision="fp16")


def test_bfloat16_outputs_are_float32_and_close_to_float32() -> None:
    ref, low = _pair()
    ref.eval(), low.eval()
    x = torch.rand(2, 1, 64, 96)
    with torch.no_grad():
        a, b = ref(x), low(x)
    for k in ("logits", "desc_coarse"):
        assert b[k].dtype == torch.float32 and b[k].shape == a[k].shape
    diff = (a["logits"] - b["logits"]).abs()
    # bfloat16 keeps 8 significant bits: the encoder's rounding reaches the logits, well below
    # their spread, and does not vanish (the lower precision really ran).
    assert 0 < float(diff.max()) < 0.05 * float(a["logits"].std()) + 0.05
    cos = (a["desc_coarse"] * b["desc_coarse"]).sum(1)
    assert float(cos.min()) > 0.99
    # The detector-only path gives the forward pass's logits to the bit in bfloat16 too.
    with torch.no_grad():
        assert torch.equal(low.detector_logits(x), b["logits"])


def test_bfloat16_training_keeps_float32_parameters_and_gradients() -> None:
    ref, low = _pair(1)
    g = torch.Generator().manual_seed(1)
    batches = [(torch.rand(2, 1, 64, 96, generator=g), torch.randint(0, 65, (2, 8, 12), generator=g),
                torch.randn(2, 32, 8, 12, generator=g)) for _ in range(2)]

    def gradient(net: SuperPoint, batch) -> torch.Tensor:
        x, cells, target = batch
        net.train()
        net.zero_grad()
        out = net(x)
        loss = torch.nn.functional.cross_entropy(out["logits"], cells) + (out["desc_coarse"] * target).sum(1).mean()
        loss.backward()
        assert all(p.dtype == torch.float32 and p.grad.dtype == torch.float32 for p in net.parameters())
        return torch.cat([p.grad.flatten() for p in net.parameters()])

    cos = torch.nn.functional.cosine_similarity
    g_ref, g_low, g_other = gradient(ref, batches[0]), gradient(low, batches[0]), gradient(ref, batches[1])
    # bfloat16's rounding of a random network's activations turns its gradient by about 20 deg
    # (cosine 0.94), far less than another batch of the same kind turns it: noise well under SGD's own.
    assert float(cos(g_ref, g_low, dim=0)) > 0.9
    assert float(cos(g_ref, g_other, dim=0)) < 0.5


def test_inference_copy_keeps_the_precision() -> None:
    _, low = _pair(2)
    for m in low.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    low.eval()
    fast = InferenceSuperPoint(low)
    assert fast.net.precision == "bfloat16"
    x = torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        a, b = low(x)["logits"], fast(x)["logits"]
    # Folded BatchNorm rounds differently in bfloat16, but stays within its rounding of the same network.
    assert float((a - b).abs().max()) < 0.05 * float(a.std()) + 0.05
