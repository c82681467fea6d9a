"""What the commands share: parameter loading, the MLflow run of a job and
the checks and flags several commands use."""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from typing import Any, Iterator, Mapping, Sequence

from deepfepe.errors import UserError


# DEEPFEPE_STRICT_PARAMS=1 (the tests' pipeline runs): a stage that reads a parameter it does not
# declare fails; otherwise it warns. See deepfepe.param_reads.
STRICT_PARAMS_ENV = "DEEPFEPE_STRICT_PARAMS"


def load_params(args: argparse.Namespace) -> dict[str, Any]:
    """The validated parameters of ``--configfile`` (deepfepe.config), recording what is read
    (:class:`deepfepe.param_reads.RecordingDict`)."""
    from deepfepe import config
    from deepfepe.param_reads import RecordingDict

    return RecordingDict(config.load_params(args.configfile))


@contextlib.contextmanager
def stage_run(p: dict[str, Any], stage: str, tag_variant: str, tag_domain: str, spool: bool = True, **wildcards: str) -> Iterator[Any]:
    """The MLflow run of this job, with the stage's parameters (deepfepe.stages); the job's
    wildcards beyond variant and domain (sequence, split, features) become tags too. ``spool``:
    see :func:`deepfepe.tracking.stage_run` (False for the summary, which moves model aliases).

    When the block succeeds, the parameters the job read are checked against those it declares
    (:func:`check_declared_reads`)."""
    from deepfepe import tracking

    extra = {k: v for k, v in wildcards.items() if k not in ("variant", "domain")}
    declared, values = job_parameters(p, stage, wildcards)
    with tracking.stage_run(p, stage, tag_variant, tag_domain, values, extra_tags=extra, spool=spool) as run:
        yield run
        check_declared_reads(p, stage, declared)


def job_parameters(p: Mapping[str, Any], stage: str, wildcards: Mapping[str, str]) -> tuple[list[str], dict[str, Any]]:
    """The keys a job of ``stage`` declares (deepfepe.stages) and their values (what MLflow logs)."""
    from deepfepe.stages import stage_values

    values = stage_values(p, stage, wildcards)
    return list(values), values


def check_declared_reads(p: Mapping[str, Any], stage: str, declared: Sequence[str]) -> None:
    """Warn (or, with DEEPFEPE_STRICT_PARAMS=1, fail) when the job read parameters that stage
    ``stage`` does not declare in deepfepe/stages.py: edits of them would rerun nothing."""
    from deepfepe.param_reads import undeclared

    missing = undeclared(getattr(p, "reads", ()), declared)
    if not missing:
        return
    msg = (f"stage {stage} read parameters it does not declare in deepfepe/stages.py: {', '.join(missing)} "
           "(Snakemake and dvc repro would not rerun it when they change)")
    if os.environ.get(STRICT_PARAMS_ENV) == "1":
        raise UserError(msg)
    print(f"warning: {msg}", file=sys.stderr)


def unrecorded(p: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters as plain data, for validating arguments against them (which sequences,
    variants or splits exist) without counting as an input of the job."""
    from deepfepe.param_reads import plain

    return plain(p)


def check_choice(value: str, choices: Sequence[str], what: str) -> None:
    """A UserError naming ``what`` and the choices when ``value`` is not one of them."""
    if value not in choices:
        raise UserError(f"unknown {what} {value!r}; defined in the parameters: {', '.join(choices)}")


def seed_tag(args: argparse.Namespace) -> dict[str, str]:
    """The run seed as an MLflow tag, when the job belongs to one (``--seed``)."""
    return {"seed": str(args.seed)} if getattr(args, "seed", None) is not None else {}


def tag_variant(p: dict[str, Any], args: argparse.Namespace, default: str) -> str:
    """The MLflow variant tag: --variant when given (an end-to-end variant's own cache), else ``default``."""
    if getattr(args, "variant", None):
        check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
        return args.variant
    return default


def variant_cache_args(sp: argparse.ArgumentParser) -> None:
    """--variant, --domain and --cache: what the evaluate and diagnose stages score."""
    for flag in ("--variant", "--domain", "--cache"):
        sp.add_argument(flag, required=True)


def reuse_args(sp: argparse.ArgumentParser, *results: str) -> None:
    """The optional evaluation to copy: its result files, and the cache and model it scored."""
    for flag in results:
        sp.add_argument(flag, help="a result of the same stage for another variant (copied when the inputs are identical)")
    sp.add_argument("--reuse-cache", help="the cache that result was computed on")
    sp.add_argument("--reuse-model", help="the DeepF checkpoint that result was computed with")


def reuse_requested(args: argparse.Namespace, *results: str) -> bool:
    """Whether every --reuse-* flag is given (UserError when only some are)."""
    given = [getattr(args, f) is not None for f in (*results, "reuse_cache", "reuse_model")]
    if any(given) and not all(given):
        flags = ", ".join("--" + f.replace("_", "-") for f in (*results, "reuse_cache", "reuse_model"))
        raise UserError(f"{flags} go together: give all of them or none")
    if all(given) and not args.model:
        raise UserError("--reuse-* compares DeepF checkpoints: --model is required with them")
    return all(given)

