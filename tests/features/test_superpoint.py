"""Tests for deepfepe.features.superpoint: heatmap layout, network outputs, width scaling, FLOPs."""
from __future__ import annotations

import pytest
import torch

from deepfepe.features.superpoint import (
    SuperPoint,
    count_parameters,
    flops_per_image,
    heatmap_from_logits,
    scaled,
)


def expected_parameters(width: float, d: int) -> int:
    """Closed-form parameter count of SuperPoint(width, d): conv weights (no bias) + BN affine, except
    the detector's last conv, which has a bias and no BatchNorm."""
    c1, c2, c3, c4 = (scaled(c, width) for c in (64, 64, 128, 128))
    ch = scaled(256, width)
    convs = [(1, c1, 3), (c1, c1, 3), (c1, c2, 3), (c2, c2, 3), (c2, c3, 3), (c3, c3, 3), (c3, c4, 3), (c4, c4, 3),
             (c4, ch, 3), (c4, ch, 3), (ch, d, 1)]
    return sum(ci * co * k * k + 2 * co for ci, co, k in convs) + ch * 65 + 65


def expected_flops(width: float, d: int, h: int, w: int) -> int:
    c1, c2, c3, c4 = (scaled(c, width) for c in (64, 64, 128, 128))
    ch = scaled(256, width)
    convs = [(1, c1, 3, 1), (c1, c1, 3, 1), (c1, c2, 3, 2), (c2, c2, 3, 2), (c2, c3, 3, 4), (c3, c3, 3, 4),
             (c3, c4, 3, 8), (c4, c4, 3, 8), (c4, ch, 3, 8), (ch, 65, 1, 8), (c4, ch, 3, 8), (ch, d, 1, 8)]
    return sum(2 * co * (h // s) * (w // s) * ci * k * k for ci, co, k, s in convs)


@pytest.mark.parametrize("cell", [(0, 0), (1, 2), (2, 3)])
@pytest.mark.parametrize("c", [0, 7, 8, 27, 63])
def test_heatmap_one_hot_cell_lands_at_pixel(cell: tuple[int, int], c: int) -> None:
    i, j = cell
    logits = torch.zeros(1, 65, 3, 4)
    logits[:, 64] = 50.0  # dustbin everywhere: no keypoint
    logits[0, 64, i, j] = -50.0
    logits[0, c, i, j] = 50.0  # cell (i, j) votes for position c = dy * 8 + dx
    heat = heatmap_from_logits(logits)
    assert heat.shape == (1, 1, 24, 32)
    r, col = 8 * i + c // 8, 8 * j + c % 8
    assert heat[0, 0, r, col].item() == pytest.approx(1.0, abs=1e-6)
    rest = heat.clone()
    rest[0, 0, r, col] = 0.0
    assert rest.max().item() < 1e-20


def test_heatmap_plus_dustbin_sums_to_one_per_cell() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 65, 3, 5, generator=g) * 3.0
    heat = heatmap_from_logits(logits)  # (2, 1, 24, 40)
    cell_sum = heat.reshape(2, 3, 8, 5, 8).sum(dim=(2, 4))  # (2, 3, 5)
    dustbin = torch.softmax(logits, dim=1)[:, 64]
    torch.testing.assert_close(cell_sum + dustbin, torch.ones(2, 3, 5), atol=1e-6, rtol=0)
    # Channel c of cell (i, j) is the pixel (8 i + c // 8, 8 j + c % 8).
    prob = torch.softmax(logits, dim=1)
    for c in (0, 5, 19, 63):
        torch.testing.assert_close(heat[:, 0, c // 8::8, c % 8::8], prob[:, c])


def test_forward_outputs_and_unit_descriptors() -> None:
    torch.manual_seed(0)
    model = SuperPoint(width=0.25, descriptor_dim=32).eval()
    x = torch.rand(2, 1, 32, 48)
    with torch.no_grad():
        out = model(x)
    assert out["logits"].shape == (2, 65, 4, 6)
    assert out["desc_coarse"].shape == (2, 32, 4, 6)
    norms = out["desc_coarse"].norm(dim=1)
    torch.testing.assert_close(norms, torch.ones_like(norms), atol=1e-5, rtol=0)
    with pytest.raises(ValueError):
        model(torch.rand(1, 1, 30, 48))


@pytest.mark.parametrize("width,d", [(1.0, 256), (0.5, 256), (0.25, 128), (0.05, 64)])
def test_parameter_count_closed_form(width: float, d: int) -> None:
    assert count_parameters(SuperPoint(width=width, descriptor_dim=d)) == expected_parameters(width, d)


def test_width_scales_parameters_quadratically() -> None:
    full = count_parameters(SuperPoint(width=1.0))
    half = count_parameters(SuperPoint(width=0.5))
    double = count_parameters(SuperPoint(width=2.0))
    assert full == 1_302_401  # reference widths: ~1.3 M parameters
    # Most weights are (hidden x hidden) convs: ~width^2; the 1->64, 256->65 and 256->256 layers
    # scale linearly, which keeps the ratios a little below 4.
    assert 3.5 < full / half < 4.0
    assert 3.5 < double / full < 4.0
    assert scaled(64, 0.01) == 8  # never below 8 channels


def test_flops_per_image_matches_closed_form() -> None:
    model = SuperPoint(width=0.5, descriptor_dim=128)
    assert flops_per_image(model, 64, 96) == expected_flops(0.5, 128, 64, 96)
    assert model.training  # mode restored
    full = flops_per_image(SuperPoint(), 128, 416)
    assert full == expected_flops(1.0, 256, 128, 416)


def test_inference_copy_folds_batchnorm_without_changing_outputs():
    """BatchNorm folded into the convolutions and channels-last: the same logits and descriptors as
    the eval-mode network with non-trivial statistics, on an input size not seen before; the copy
    refuses training and leaves the original untouched."""
    from deepfepe.features.superpoint import InferenceSuperPoint

    torch.manual_seed(0)
    net = SuperPoint(width=0.25)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    fast = InferenceSuperPoint(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    x = torch.rand(2, 1, 48, 72)
    with torch.no_grad():
        ref, got = net(x), fast(x)
    assert got["logits"].is_contiguous() and ref["desc_coarse"].is_contiguous()
    assert got["desc_coarse"].is_contiguous(memory_format=torch.channels_last)  # only sampled: no copy
    for k in ("logits", "desc_coarse"):
        torch.testing.assert_close(got[k], ref[k], atol=1e-5, rtol=1e-4)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    # A BatchNorm left in train mode would normalise by batch statistics: clearly different outputs.
    with torch.no_grad():
        assert (net.train()(x)["logits"] - ref["logits"]).abs().max() > 1e-2
    with pytest.raises(RuntimeError, match="extraction only"):
        fast.train()


def test_channels_last_training_matches_channels_first():
    """The channels-last layout (the default, for speed) is the same function with the same
    gradients as channels-first: outputs, loss and every parameter gradient agree after loading
    the same weights, in training mode (batch statistics), and the outputs are channels-first.

    Gradients are compared in float64. In float32 the BatchNorm-in-training gradients of the early
    layers are sums that nearly cancel (a BatchNorm input gradient sums to zero over each channel),
    so two kernels that add in different orders disagree by a few per cent of their scale; which
    layout lands closer to float64 depends on the CPU and on whether oneDNN is enabled."""
    torch.manual_seed(0)
    cf = SuperPoint(width=0.25, channels_last=False)
    cl = SuperPoint(width=0.25)
    cl.load_state_dict(cf.state_dict())
    assert cl.encoder[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    assert cf.encoder[0][0].weight.is_contiguous()
    x = torch.rand(3, 1, 40, 64)

    def run(net: SuperPoint, x: torch.Tensor):
        net.train()
        net.zero_grad(set_to_none=True)
        out = net(x)
        loss = out["logits"].log_softmax(1)[:, 5].mean() + (out["desc_coarse"] * torch.linspace(-1, 1, 256, dtype=x.dtype)[:, None, None]).sum()
        loss.backward()
        return out, loss, {n: p.grad.clone() for n, p in net.named_parameters()}

    (o1, l1, _), (o2, l2, _) = run(cf, x), run(cl, x)
    for k in ("logits", "desc_coarse"):
        assert o2[k].is_contiguous()
        torch.testing.assert_close(o2[k], o1[k], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(l2, l1, atol=1e-5, rtol=1e-5)
    (_, l1, g1), (_, l2, g2) = run(cf.double(), x.double()), run(cl.double(), x.double())
    assert cl.encoder[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(l2, l1, atol=1e-12, rtol=1e-12)
    for n in g1:
        assert float((g2[n] - g1[n]).abs().max()) <= 1e-7 * float(g1[n].abs().max()), n


def test_the_inference_layouts_and_the_detector_alone_give_the_same_bits():
    """What the speed-ups rest on: descriptors sampled from the channels-last map an
    InferenceSuperPoint returns equal, to the bit, those sampled from its channels-first copy
    (bilinear, border padding, several images, keypoints on and beyond the border cells); and
    ``detector_logits`` equals ``forward``'s logits to the bit, in both networks and both modes."""
    from deepfepe.features.keypoints import sample_descriptors
    from deepfepe.features.superpoint import InferenceSuperPoint

    torch.manual_seed(1)
    net = SuperPoint(width=0.25)
    fast = InferenceSuperPoint(net.eval())
    x = torch.rand(3, 1, 64, 208)
    g = torch.Generator().manual_seed(2)
    kps = [torch.rand(n, 2, generator=g) * torch.tensor([216.0, 72.0]) - 4.0 for n in (50, 0, 120)]
    with torch.no_grad():
        out = fast(x)
        cl, cf = out["desc_coarse"], out["desc_coarse"].contiguous()
        assert cl.is_contiguous(memory_format=torch.channels_last) and not cl.is_contiguous()
        for a, b in zip(sample_descriptors(cl, kps), sample_descriptors(cf, kps)):
            assert torch.equal(a, b)
        assert torch.equal(fast.detector_logits(x), out["logits"])
        for mode in (False, True):
            net.train(mode)
            assert torch.equal(net.detector_logits(x), net(x)["logits"])
