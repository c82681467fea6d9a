"""Checkpoints resume to the same result; bad files give clear errors; NaNs never reach the optimiser."""
from __future__ import annotations

import pytest
import torch

from deepfepe.train.checkpoint import config_hash, finite_step, step_generators
from deepfepe.errors import CheckpointError
from deepfepe.checkpoint_files import TrainState, load_checkpoint, save_checkpoint


def _model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))


def _train(model, opt, start: int, stop: int, seed: int = 3) -> None:
    for step in range(start, stop):
        _, g = step_generators(seed, step)
        x = torch.randn(16, 4, generator=g)
        y = x.sum(1, keepdim=True)
        finite_step(((model(x) - y) ** 2).mean(), model, opt)


def test_resume_equals_uninterrupted(tmp_path):
    a = _model()
    opt_a = torch.optim.Adam(a.parameters(), lr=1e-2)
    _train(a, opt_a, 0, 40)

    b = _model()
    opt_b = torch.optim.Adam(b.parameters(), lr=1e-2)
    _train(b, opt_b, 0, 17)
    save_checkpoint(tmp_path / "last.pt", b, opt_b, TrainState(step=17), "h")
    c = _model()  # a fresh process: new model and optimiser, state from the file
    opt_c = torch.optim.Adam(c.parameters(), lr=1e-2)
    st = load_checkpoint(tmp_path / "last.pt", c, opt_c, "h")
    assert st.step == 17
    _train(c, opt_c, st.step, 40)
    for pa, pc in zip(a.parameters(), c.parameters()):
        assert torch.equal(pa, pc)


def test_step_generators_depend_only_on_seed_and_step():
    _, g1 = step_generators(1, 5)
    _, g2 = step_generators(1, 5)
    _, g3 = step_generators(1, 6)
    r1, r2, r3 = (torch.rand(3, generator=g) for g in (g1, g2, g3))
    assert torch.equal(r1, r2) and not torch.equal(r1, r3)


def test_truncated_or_foreign_checkpoint_is_named(tmp_path):
    m = _model()
    save_checkpoint(tmp_path / "c.pt", m, None, TrainState(step=3), "h1")
    data = (tmp_path / "c.pt").read_bytes()
    (tmp_path / "t.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"t\.pt is unreadable"):
        load_checkpoint(tmp_path / "t.pt", _model())
    with pytest.raises(CheckpointError, match="other parameters"):
        load_checkpoint(tmp_path / "c.pt", _model(), cfg_hash="h2")
    assert not list(tmp_path.glob(".*tmp*"))


def test_nan_loss_or_gradient_skips_the_step():
    m = _model()
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    before = [p.detach().clone() for p in m.parameters()]
    ok, _ = finite_step(torch.tensor(float("nan"), requires_grad=True), m, opt)
    assert not ok
    x = torch.randn(2, 4)
    loss = (m(x) * torch.tensor(float("inf"))).sum() * 0 + m(x).sum() * torch.tensor(float("nan"))
    ok, _ = finite_step(loss, m, opt)
    assert not ok
    for p, q in zip(m.parameters(), before):
        assert torch.equal(p, q)
    ok, norm = finite_step(m(x).sum(), m, opt)
    assert ok and norm > 0
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash({"b": [1, 2], "a": 1})


def _saved_run(tmp_path, cfg: dict, step: int, cfg_hash: str) -> tuple[list[torch.Tensor], dict]:
    """A run of ``_model`` trained for ``step`` steps, saved as last.pt; its weights and Adam state."""
    m = _model()
    opt = torch.optim.Adam(m.parameters(), lr=cfg["lr"])
    _train(m, opt, 0, step)
    save_checkpoint(tmp_path / "last.pt", m, opt, TrainState(step=step, best_step=step, best_metric=0.5), cfg_hash)
    return [p.detach().clone() for p in m.parameters()], opt.state_dict()


def test_start_or_resume_continues_an_unfinished_last_pt_where_it_stopped(tmp_path, capsys):
    """An unfinished last.pt of this configuration is resumed at its step, with its weights and
    optimiser state (not a fresh start, which a deterministic rerun could not tell apart by the
    final weights); a finished one, another configuration's or none starts at step 0 from the
    seeded initialisation."""
    from deepfepe.train.checkpoint import start_or_resume

    cfg = {"seed": 0, "lr": 1e-2, "iterations": 20}
    h = config_hash(cfg)
    saved, saved_opt = _saved_run(tmp_path, cfg, 7, h)
    model, opt, state = start_or_resume(_model, cfg, tmp_path / "last.pt", h)
    assert state.step == 7 and state.best_step == 7 and state.best_metric == 0.5
    assert "resuming at step 7 of 20" in capsys.readouterr().err
    for p, q in zip(model.parameters(), saved):
        assert torch.equal(p, q)
    assert [s["step"] for s in opt.state_dict()["state"].values()] == [s["step"] for s in saved_opt["state"].values()]
    for a, b in zip(opt.state_dict()["state"].values(), saved_opt["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
    # The saved weights are not the initialisation (so the check above tells the two apart) ...
    init = [p.detach().clone() for p in _model().parameters()]
    assert not any(torch.equal(p, q) for p, q in zip(init, saved))

    # ... which is where every other case starts.
    def assert_fresh(last, cfg_hash: str) -> None:
        m, o, st = start_or_resume(_model, cfg, last, cfg_hash)
        assert st == TrainState() and not o.state_dict()["state"]
        for p, q in zip(m.parameters(), init):
            assert torch.equal(p, q)

    assert_fresh(tmp_path / "missing.pt", h)
    assert_fresh(tmp_path / "last.pt", config_hash({**cfg, "lr": 2e-2}))
    assert "other parameters; delete it to start over; starting over" in capsys.readouterr().err
    _saved_run(tmp_path, cfg, 20, h)
    assert_fresh(tmp_path / "last.pt", h)
    assert "finished run (step 20); starting over" in capsys.readouterr().err
