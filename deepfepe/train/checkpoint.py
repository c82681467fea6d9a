"""Training discipline shared by every training stage: devices, per-step seeding, atomic
checkpoints that resume to the same result, and a guard that keeps NaNs out of the optimiser.

Per-step seeding: every random draw of step k comes from generators seeded with (seed, k), so a
job resumed from the checkpoint of step k continues with exactly the draws an uninterrupted run
would have made; the checkpoint then only needs the model, the optimiser and the counters.
"""
from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from deepfepe.checkpoint_files import TrainState, load_checkpoint, save_checkpoint
from deepfepe.errors import CheckpointError  # noqa: F401  (raised here; defined apart for the CLI)
from deepfepe.io import copy_file


def step_generators(seed: int, step: int, dev: torch.device | None = None) -> tuple[np.random.Generator, torch.Generator]:
    """Independent numpy and torch generators for one training step, from (seed, step) only."""
    ss = np.random.SeedSequence([int(seed), int(step)])
    np_rng = np.random.default_rng(ss)
    g = torch.Generator(device="cpu")
    g.manual_seed(int(ss.generate_state(1, dtype=np.uint64)[0] % (2**63 - 1)))
    return np_rng, g


# The best weights while a run is in progress (best.pt, the job's output, is written at the end).
RUNNING_BEST = "running_best.pt"


def config_hash(cfg: Mapping[str, Any]) -> str:
    """Stable hash of the parameters a training run depends on (guards resuming across edits)."""
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def start_or_resume(build, cfg: Mapping[str, Any], last: str | Path, cfg_hash: str,
                    init: str | Path | None = None,
                    param_groups=None) -> tuple[torch.nn.Module, torch.optim.Optimizer, TrainState]:
    """The model of ``build()`` (seeded with ``cfg['seed']``, weights from ``init`` if given) and its
    Adam optimiser (``cfg['lr']``) at step 0, or resumed from ``last`` when it holds an unfinished
    checkpoint of this configuration.

    ``param_groups(model)``, when given, returns Adam's parameter groups; a group's ``lr_factor``
    scales the step's learning rate for it (see :func:`deepfepe.train.deepf.training_loop`).

    Another configuration's or a broken checkpoint starts over, and so does a finished one
    (``step >= cfg['iterations']``): the workflow only reruns a finished job when something it
    depends on changed, and it has removed that job's outputs (``best.pt``) before the rerun.
    """

    def fresh() -> tuple[torch.nn.Module, torch.optim.Optimizer]:
        torch.manual_seed(int(cfg["seed"]))
        m = build()
        if init is not None:
            load_checkpoint(init, m)
        groups = param_groups(m) if param_groups is not None else m.parameters()
        return m, torch.optim.Adam(groups, lr=float(cfg["lr"]))

    model, opt = fresh()
    if Path(last).is_file():
        try:
            state = load_checkpoint(last, model, opt, cfg_hash)
            if state.step < int(cfg["iterations"]):
                print(f"{last}: resuming at step {state.step} of {int(cfg['iterations'])}", file=sys.stderr)
                return model, opt, state
            print(f"{last}: finished run (step {state.step}); starting over", file=sys.stderr)
        except CheckpointError as exc:
            print(f"{exc}; starting over", file=sys.stderr)
        model, opt = fresh()  # a failed or discarded load may have changed some weights
    return model, opt, TrainState()


def finite_step(loss: torch.Tensor, model: torch.nn.Module, optimizer: torch.optim.Optimizer, max_grad_norm: float | None = None) -> tuple[bool, float]:
    """Backward and step only when the loss and every gradient are finite.

    Returns:
        (stepped, grad_norm); a skipped step leaves parameters and optimiser state untouched.
    """
    optimizer.zero_grad(set_to_none=True)
    if not torch.isfinite(loss):
        return False, float("nan")
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])) if grads else torch.tensor(0.0)
    if not torch.isfinite(norm):
        optimizer.zero_grad(set_to_none=True)
        return False, float("nan")
    if max_grad_norm is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
    optimizer.step()
    return True, float(norm)


def learning_rate(cfg: Mapping[str, Any], step: int) -> float:
    """The learning rate of step ``step`` (0-based): ``lr``, or with ``lr_schedule.kind: cosine`` a cosine
    decay from ``lr`` at step 0 to ``final_fraction * lr`` at the last step. A function of the step
    alone, so a resumed run takes the same steps."""
    lr = float(cfg["lr"])
    sch = cfg.get("lr_schedule") or {"kind": "constant"}
    if sch["kind"] == "constant":
        return lr
    n = max(1, int(cfg["iterations"]) - 1)
    f = float(sch["final_fraction"])
    return lr * (f + (1.0 - f) * 0.5 * (1.0 + math.cos(math.pi * min(step, n) / n)))


def end_of_step(state: TrainState, cfg: Mapping[str, Any], model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                out_dir: Path, cfg_hash: str, validate, metric: str, log=None) -> None:
    """Validation, best-checkpoint and periodic-checkpoint bookkeeping after ``state.step`` advanced.

    Every ``val_every`` steps (and at the last): ``validate()`` -> metrics dict, logged with a
    ``val_`` prefix; the best weights so far go to ``running_best.pt`` when ``metrics[metric]``
    improves. Every ``checkpoint_every`` steps (and at the last): ``last.pt`` for resuming. At the
    last step ``running_best.pt`` is published as ``best.pt``.

    ``best.pt`` is the job's declared output, and Snakemake deletes the outputs of a failed job;
    the running copy under another name survives a killed job, so a resumed run still knows the
    best step before the checkpoint it resumed from.
    """
    last_step = state.step == int(cfg["iterations"])
    running = out_dir / RUNNING_BEST
    if state.step % int(cfg["val_every"]) == 0 or last_step:
        m = validate()
        state.history.append({"step": float(state.step), **m})
        if log:
            log({f"val_{k}": v for k, v in m.items()}, state.step)
        if m[metric] > state.best_metric:
            state.best_metric, state.best_step = m[metric], state.step
            save_checkpoint(running, model, None, state, cfg_hash)
    if state.step % int(cfg["checkpoint_every"]) == 0 or last_step:
        save_checkpoint(out_dir / "last.pt", model, optimizer, state, cfg_hash)
    if last_step:
        if not running.is_file():
            raise CheckpointError(f"{running} is missing: the best weights of this run are lost; delete {out_dir / 'last.pt'} to train again")
        copy_file(running, out_dir / "best.pt")


def validate_start(state: TrainState, model: torch.nn.Module, out_dir: Path, cfg_hash: str, validate, metric: str,
                   log=None) -> None:
    """Validate the starting weights (step 0) so that they compete for ``best.pt``.

    For fine-tuning: a run whose steps only make the validation score worse publishes its
    starting point rather than a degraded model. Does nothing on a resumed run (step > 0), whose
    step-0 entry is already in ``state.history``.
    """
    if state.step != 0 or any(e["step"] == 0.0 for e in state.history):
        return
    m = validate()
    state.history.append({"step": 0.0, **m})
    if log:
        log({f"val_{k}": v for k, v in m.items()}, 0)
    if m[metric] > state.best_metric:
        state.best_metric, state.best_step = m[metric], 0
        save_checkpoint(out_dir / RUNNING_BEST, model, None, state, cfg_hash)


def summary(state: TrainState) -> dict[str, Any]:
    """Best validation metrics, best step, steps and skipped (non-finite) steps of a finished run."""
    best = next((e for e in state.history if e["step"] == state.best_step), {})
    return {"best_step": state.best_step, "best": best, "skipped_steps": state.skipped_steps, "steps": state.step}
