"""`deepfepe <stage> ...`: one console command whose subcommands are the pipeline stages.

Stage commands are thin: parse arguments, load and validate parameters, call the library, write
outputs atomically. Snakemake rules call exactly these commands.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from deepfepe import package_version

CONFIG_HELP = ("parameter files merged in order (default: params.yaml); the same files Snakemake takes "
               "with --configfile, e.g. params.yaml workflow/params/ci.yaml")


class UserError(Exception):
    """An error the user can fix; printed as one line without a traceback."""


def _params(args: argparse.Namespace) -> dict[str, Any]:
    from deepfepe.config import load_params

    return load_params(args.configfile)


# Stage commands that never run a network: they skip importing torch (~2 s per job).
NO_TORCH = frozenset({"render", "tables", "summary", "mlflow-init", "runs", "dvc-yaml", "benchmarks-report"})


def _threads(n: int, command: str = "") -> None:
    """Hold torch and OpenCV to the job's thread budget (Snakemake's `threads`).

    Commands in NO_TORCH leave torch unimported; should they import it anyway, it starts with at
    most ``n`` threads from OMP_NUM_THREADS.
    """
    n = max(1, n)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)
    if command not in NO_TORCH or "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)
    import cv2

    cv2.setNumThreads(n)


def _run(p: dict[str, Any], stage: str, tag_variant: str, tag_domain: str, **wildcards: str):
    """The MLflow run of this job, with the stage's parameters (deepfepe.stages); the job's
    wildcards beyond variant and domain (sequence, split, features) become tags too."""
    from deepfepe.stages import stage_values
    from deepfepe.tracking import stage_run

    extra = {k: v for k, v in wildcards.items() if k not in ("variant", "domain")}
    return stage_run(p, stage, tag_variant, tag_domain, stage_values(p, stage, wildcards), extra_tags=extra)


def _check_choice(value: str, choices: Sequence[str], what: str) -> None:
    if value not in choices:
        raise UserError(f"unknown {what} {value!r}; defined in the parameters: {', '.join(choices)}")


def _seed_tag(args: argparse.Namespace) -> dict[str, str]:
    """The run seed as an MLflow tag, when the job belongs to one (``--seed``)."""
    return {"seed": str(args.seed)} if getattr(args, "seed", None) is not None else {}


def _tag_variant(p: dict[str, Any], args: argparse.Namespace, default: str) -> str:
    """The MLflow variant tag: --variant when given (an end-to-end variant's own cache), else ``default``."""
    if getattr(args, "variant", None):
        _check_choice(args.variant, list(p["variants"]), "variant")
        return args.variant
    return default


# --- stages ---------------------------------------------------------------------------------
def cmd_render(args: argparse.Namespace) -> None:
    from deepfepe.data.synth import render_sequence

    p = _params(args)
    _check_choice(args.domain, list(p["domains"]), "domain")
    dom = p["domains"][args.domain]
    all_seqs = [s for split in ("train", "val", "test") for s in dom["splits"][split]]
    _check_choice(args.sequence, all_seqs, f"sequence of domain {args.domain}")
    with _run(p, "render", "none", args.domain, domain=args.domain, seq=args.sequence) as run:
        import time

        t0 = time.perf_counter()
        out = render_sequence(p, args.domain, args.sequence, progress=not args.quiet)
        n = sum(1 for line in out.read_text().splitlines() if line.strip())
        run.log_metrics({"frames": n, "frames_per_second": n / (time.perf_counter() - t0)})
    print(f"wrote {out.parent.parent / 'sequences' / args.sequence} and {out}")


def cmd_cache(args: argparse.Namespace) -> None:
    from deepfepe.features.correspondences import FEATURES, build_cache, reuse_cache

    p = _params(args)
    _check_choice(args.features, list(FEATURES), "features")
    _check_choice(args.domain, list(p["domains"]), "domain")
    _check_choice(args.split, ["train", "val", "test"], "split")
    if args.features == "superpoint" and not args.model:
        raise UserError("--model is required for --features superpoint (the trained SuperPoint checkpoint)")
    if bool(args.reuse_cache) != bool(args.reuse_model) or (args.reuse_cache and args.features != "superpoint"):
        raise UserError("--reuse-cache and --reuse-model go together, with --features superpoint")
    tag = _tag_variant(p, args, args.features)
    with _run(p, "cache", tag, args.domain, features=args.features, domain=args.domain, split=args.split, **_seed_tag(args)) as run:
        reused = bool(args.reuse_cache) and reuse_cache(p, args.domain, args.split, args.model, args.reuse_cache, args.reuse_model, args.out)
        if reused:
            print(f"{args.model} has the weights of {args.reuse_model}: copied {args.reuse_cache}")
            out = Path(args.out)
        else:
            out = build_cache(p, args.features, args.domain, args.split, args.out, progress=not args.quiet, model=args.model)
        run.log_metrics({"reused_base_cache": float(reused)})
        from deepfepe.data.cache import CorrespondenceCache

        with CorrespondenceCache(out) as c:
            d = c.read(fields=("n_matches", "valid"))
        run.log_metrics({"pairs": len(d["n_matches"]), "matches_mean": float(d["n_matches"].mean()) if len(d["n_matches"]) else 0.0,
                         "valid_mean": float(d["valid"].sum(1).mean()) if len(d["n_matches"]) else 0.0})
    print(f"wrote {out}")


def cmd_evaluate(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.pose_eval import estimate_pairs, summarize
    from deepfepe.io import atomic_path, write_json

    p = _params(args)
    _check_choice(args.variant, list(p["variants"]), "variant")
    with _run(p, "evaluate", args.variant, args.domain, variant=args.variant, domain=args.domain, **_seed_tag(args)) as run:
        if p["variants"][args.variant]["pose"] == "deepf" and not args.model:
            raise UserError(f"variant {args.variant} estimates with DeepF: --model (its trained checkpoint) is required")
        df = estimate_pairs(p, args.variant, args.cache, progress=not args.quiet, model=args.model)
        metrics = summarize(df, p["evaluation"])
        metrics.update(variant=args.variant, domain=args.domain, cache=str(args.cache))
        with atomic_path(args.pairs) as tmp:
            df.to_csv(tmp, index=False, float_format="%.10g")
        write_json(args.metrics, metrics)
        run.log_metrics({k: v for k, v in metrics.items() if k in ("rotation", "translation", "headline", "n_pairs", "n_failed")})
        run.log_artifact(args.metrics)
        run.log_artifact(args.pairs)
    h = metrics["headline"]
    print(f"{args.variant} on {args.domain}: " + ", ".join(f"{k}={v:.3f}" for k, v in h.items()))


def _variant_cache_args(sp: argparse.ArgumentParser) -> None:
    """--variant, --domain and --cache: what the evaluate and diagnose stages score."""
    for flag in ("--variant", "--domain", "--cache"):
        sp.add_argument(flag, required=True)


def cmd_diagnose(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.diagnose import diagnose
    from deepfepe.io import write_json

    p = _params(args)
    _check_choice(args.variant, list(p["variants"]), "variant")
    if p["variants"][args.variant]["pose"] != "deepf":
        raise UserError(f"variant {args.variant} does not estimate with DeepF; the diagnostic is for the *-Df-* variants")
    with _run(p, "diagnose", args.variant, args.domain, variant=args.variant, domain=args.domain, **_seed_tag(args)) as run:
        result = diagnose(p, args.cache, args.model, progress=not args.quiet)
        result.update(variant=args.variant, domain=args.domain, cache=str(args.cache))
        write_json(args.out, result)
        run.log_metrics({r["weights"].split(" ")[0]: {k: v for k, v in r.items() if k != "weights"} for r in result["rows"]})
        run.log_artifact(args.out)
    for r in result["rows"]:
        print(f"{r['weights']:>18}: rot {r['rot_median']:.3f} / trans {r['trans_median']:.2f} deg, inlier mass {r['inlier_mass']:.3f}")


def cmd_vo(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.vo import evaluate_vo
    from deepfepe.io import write_json

    p = _params(args)
    _check_choice(args.variant, list(p["variants"]), "variant")
    out = Path(args.out)
    with _run(p, "vo", args.variant, p["evaluation"]["vo"]["domain"], variant=args.variant, **_seed_tag(args)) as run:
        result = evaluate_vo(p, args.pairs, out.parent)
        write_json(out, result)
        run.log_metrics({f"seq_{s}": {k: v for k, v in m.items()} for s, m in result.items()})
        run.log_artifact(out)
    for s, m in result.items():
        print(f"seq {s}: t_err {m['t_err_percent']:.3f} %, r_err {m['r_err_deg_per_100m']:.3f} deg/100m over {m['num_segments']} segments")


def cmd_correspondences(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.correspondence_quality import correspondence_quality
    from deepfepe.io import write_json

    p = _params(args)
    tag = _tag_variant(p, args, args.features)
    with _run(p, "correspondences", tag, args.domain, features=args.features, domain=args.domain, **_seed_tag(args)) as run:
        m = correspondence_quality(args.cache, p["evaluation"]["epipolar_thresholds_px"])
        write_json(args.out, m)
        run.log_metrics(m)
        run.log_artifact(args.out)
    print(f"{args.cache}: " + ", ".join(f"<{k}px {v:.3f}" for k, v in m["inlier_ratio"].items()) + f", matches mean {m['matches_mean']:.1f}")


def cmd_tables(args: argparse.Namespace) -> None:
    from deepfepe.io import write_json, write_text
    from deepfepe.report.tables import collect, headline_metrics, render_tables

    p = _params(args)
    with _run(p, "tables", "all", "all") as run:
        pose, vo, corr = collect(p)
        write_text(args.out, render_tables(p, pose, vo, corr))
        write_json(args.metrics, headline_metrics(p, pose, vo, corr))
        run.log_artifact(args.out)
        run.log_artifact(args.metrics)
    print(f"wrote {args.out} and {args.metrics}")
    if args.pdf:
        from deepfepe.report.latex import build_pdf

        print(build_pdf(args.out, args.pdf))  # optional: needs a LaTeX engine; never fails the stage


def cmd_summary(args: argparse.Namespace) -> None:
    from deepfepe.io import write_text
    from deepfepe.report.claims import bootstrap_all, bootstrap_table, claim_pairs, claim_verdicts, summary_markdown
    from deepfepe.report.diagnostics import load_diagnostics
    from deepfepe.report.tables import collect

    p = _params(args)
    with _run(p, "summary", "all", "all") as run:
        pose, _, _ = collect(p)
        pairs = claim_pairs(p)
        boot = bootstrap_all(p, pairs)
        write_text(args.out, summary_markdown(p, pose, boot, pairs, load_diagnostics(p)))
        write_text(args.bootstrap, bootstrap_table(p, boot, {d: len(next(iter(v.values()))[0]) for d, v in pairs.items()}))
        verdicts = claim_verdicts(p, pose, pairs)
        run.log_metrics({f"claim_{i}_holds": float(c["verdict"] == "holds") for i, c in enumerate(verdicts)})
        run.log_artifact(args.out)
        run.log_artifact(args.bootstrap)
        best = _alias_best_model(run, p)
    for c in verdicts:
        print(f"{c['verdict']:>13}: {c['claim']}")
    if best:
        print(f"models:/deepfepe@best is {best}")
    print(f"wrote {args.out} and {args.bootstrap}")


def _alias_best_model(run, p: dict[str, Any]) -> str | None:
    """Point the registry's ``best`` alias at the trained variant with the best test score on the
    source domain (first seed); returns "<variant> (version N)", or None when no variant is trained."""
    from deepfepe import paths
    from deepfepe.registry import best_variant, set_best

    seed = str(p["seeds"][0])
    files = {v: paths.path(p, "metrics", variant=v, domain=p["report"]["source_domain"], seed=seed)
             for v, d in p["variants"].items() if d["pose"] == "deepf"}
    metrics = {v: json.loads(f.read_text()) for v, f in files.items() if f.is_file()}
    v = best_variant(metrics, p["variants"])
    if v is None:
        return None
    from mlflow.exceptions import MlflowException

    try:
        version = set_best(run.client, str(p["profile"]), v, seed)
    except MlflowException as exc:  # a store whose training runs predate the registry
        print(f"no registered model of {v} seed {seed} to alias as best: {str(exc).splitlines()[0]}", file=sys.stderr)
        return None
    run.log_metrics({"best_model_version": float(version)})
    return f"{v} (version {version})"


def cmd_paper_figures(args: argparse.Namespace) -> None:
    from deepfepe.paths import PATTERNS
    from deepfepe.report.paper_figures import (TRAINING_CURVES, comparison_figure, training_curves_figure,
                                               vo_trajectories_figure, write_training_curve_tables)

    p = _params(args)
    with _run(p, "paper_figures", "all", p["report"]["source_domain"]) as run:
        picks = comparison_figure(p, args.comparison)
        vo_trajectories_figure(p, args.vo)
        drawn = training_curves_figure(p, args.curves)
        data = {c: Path(args.plots_dir) / Path(PATTERNS["plot_training"].format(curve=c)).name for c in TRAINING_CURVES}
        write_training_curve_tables(p, data)
        for f in (args.comparison, args.vo, args.curves):
            run.log_artifact(f, "figures")
        for f in data.values():
            run.log_artifact(f, "plots")
    print(f"wrote {args.comparison} (pairs {picks}), {args.vo}, {args.curves} (variants {', '.join(drawn)})")


def cmd_keypoint_distribution(args: argparse.Namespace) -> None:
    from deepfepe.report.paper_figures import keypoint_distribution_figure

    p = _params(args)
    _check_choice(args.variant, [v for v, d in p["variants"].items() if d["end_to_end"]], "end-to-end variant")
    with _run(p, "keypoint_distribution", args.variant, p["report"]["source_domain"], variant=args.variant) as run:
        counts = keypoint_distribution_figure(p, args.variant, args.out)
        run.log_metrics({"matches_per_pair": counts})
        run.log_artifact(args.out, "figures")
    print(f"wrote {args.out}: matches per pair {counts}")


def cmd_benchmarks_report(args: argparse.Namespace) -> None:
    from deepfepe.io import write_text
    from deepfepe.report.benchmarks import benchmarks_markdown

    from deepfepe.paths import data_dir

    p = _params(args)
    bench = Path(data_dir(p)) / "benchmarks"
    try:
        write_text(args.out, benchmarks_markdown(p, bench, Path(args.out).with_name("micro-benchmarks.md")))
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {args.out}")


def cmd_figures(args: argparse.Namespace) -> None:
    from deepfepe.paths import PATTERNS
    from deepfepe.report.figures import CDF_ERRORS, error_cdf_figure, example_pair_figure, load_pairs, write_cdf_tables

    p = _params(args)
    _check_choice(args.domain, list(p["evaluation"]["domains"]), "evaluation domain")
    with _run(p, "figures", "all", args.domain, domain=args.domain) as run:
        pairs = load_pairs(p, args.domain)
        error_cdf_figure(pairs, args.domain, args.cdf)
        data = {e: Path(args.plots_dir) / Path(PATTERNS["plot_cdf"].format(error=e, domain=args.domain)).name for e in CDF_ERRORS}
        write_cdf_tables(pairs, data)
        shown = example_pair_figure(p, args.domain, pairs, args.pair)
        run.log_artifact(args.cdf, "figures")
        run.log_artifact(args.pair, "figures")
        for f in data.values():
            run.log_artifact(f, "plots")
    print(f"wrote {args.cdf} and {args.pair} (pair {shown})")


def cmd_keypoint_figure(args: argparse.Namespace) -> None:
    from deepfepe.report.keypoints_figure import keypoints_figure

    p = _params(args)
    for f in (args.superpoint, args.magicpoint, args.shapes):
        if not Path(f).is_file():
            raise UserError(f"missing input {f}; run the pipeline stage that writes it first")
    with _run(p, "keypoint_figure", "superpoint", p["report"]["source_domain"]) as run:
        shown = keypoints_figure(p, args.superpoint, args.magicpoint, args.shapes, args.out)
        run.log_metrics({k: v for k, v in shown.items() if isinstance(v, (int, float))})
        run.log_artifact(args.out, "figures")
    print(f"wrote {args.out}: {shown}")


def cmd_mlflow_init(args: argparse.Namespace) -> None:
    from deepfepe.io import write_json
    from deepfepe.tracking import EXPERIMENT, init_store, store_description, tracking_uri

    exp_id = init_store()
    # Every stage depends on this file: no absolute path in it, so clones elsewhere hash the same.
    write_json(args.out, {"store": store_description(), "experiment": EXPERIMENT, "experiment_id": exp_id})
    print(f"MLflow store {tracking_uri()}, experiment {EXPERIMENT!r} ({exp_id})")


def cmd_runs(args: argparse.Namespace) -> None:
    from deepfepe.tracking import latest_runs, tracking_uri

    runs = latest_runs(args.stage)
    if args.json:
        print(json.dumps(runs, indent=2, default=str))
        return
    if not runs:
        print(f"no finished runs in {tracking_uri()}")
        return
    print(f"latest finished run per job in {tracking_uri()}")
    print(f"{'profile':8} {'stage':16} {'variant':12} {'domain':13} {'seq/split':9} run_id                            headline")
    for r in runs:
        m = r["metrics"]
        head = ", ".join(f"{k[len('headline.'):]}={m[k]:.3f}" for k in sorted(m) if k.startswith("headline.") and ("median" in k or "inlier" in k))
        print(f"{r['profile']:8} {r['stage']:16} {r['variant']:12} {r['domain']:13} {r['seq'] or r['split']:9} {r['run_id']}  {head}")


def cmd_dvc_yaml(args: argparse.Namespace) -> None:
    from deepfepe.dvc_yaml import build
    from deepfepe.io import write_text

    text = build(args.configfile)
    if args.check:
        current = Path(args.out).read_text() if Path(args.out).is_file() else ""
        if current != text:
            raise UserError(f"{args.out} is out of date with the Snakefile; regenerate it with `deepfepe dvc-yaml`")
        print(f"{args.out} is up to date")
        return
    write_text(args.out, text)
    print(f"wrote {args.out}")


def cmd_shapes(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_shapes

    p = _params(args)
    _check_choice(args.split, ["train", "val", "test"], "split")
    with _run(p, "shapes", "none", "shapes", split=args.split) as run:
        n = run_shapes(p, args.split, args.out)
        run.log_metrics({"images": n})
    print(f"wrote {n} shapes images to {args.out}")


def _register_pose_model(run, p: dict[str, Any], variant: str, seed: int, checkpoints: dict[str, Path]) -> None:
    """The trained DeepF (with its SuperPoint for Sp-* variants) as a version of the registered
    pose model, aliased ``<profile>-<variant>-seed<s>`` (deepfepe.registry)."""
    from deepfepe.registry import POSE_MODEL, log_and_register, pose_alias

    spec = {"kind": "pose", "variant": variant, "seed": str(seed), "profile": str(p["profile"])}
    version = log_and_register(run.client, run.run_id, POSE_MODEL, spec, p, checkpoints, [pose_alias(str(p["profile"]), variant, seed)])
    print(f"registered models:/{POSE_MODEL}/{version} (alias {pose_alias(str(p['profile']), variant, seed)})")


def _register_detector(run, p: dict[str, Any], network: str, checkpoint: Path) -> None:
    from deepfepe.registry import DETECTOR_MODELS, log_and_register

    spec = {"kind": "detector", "network": network, "profile": str(p["profile"])}
    version = log_and_register(run.client, run.run_id, DETECTOR_MODELS[network], spec, p, {"detector": checkpoint}, [str(p["profile"])])
    print(f"registered models:/{DETECTOR_MODELS[network]}/{version} (alias {p['profile']})")


def _record_training(run, out_dir: Path, summary: dict[str, Any], n_train: int, n_val: int, checkpoints: Sequence[str]) -> None:
    """A finished DeepF / end-to-end training: out_dir/metrics.json, the summary metrics and the artifacts in MLflow."""
    from deepfepe.io import write_json

    write_json(out_dir / "metrics.json", json.loads(json.dumps(summary, default=float)))
    run.log_metrics({"best": summary["best"], "skipped_steps": summary["skipped_steps"], "train_pairs": n_train, "val_pairs": n_val})
    for f in checkpoints:
        run.log_artifact(out_dir / f, "checkpoints")
    run.log_artifact(out_dir / "metrics.json")


def cmd_pe_train(args: argparse.Namespace) -> None:
    from deepfepe.train.deepf import read_pairs, train_deepf, trainer_config

    p = _params(args)
    _check_choice(args.variant, list(p["variants"]), "variant")
    v = p["variants"][args.variant]
    if v["pose"] != "deepf":
        raise UserError(f"variant {args.variant} uses pose {v['pose']!r}: only deepf variants are trained")
    if v["end_to_end"]:
        raise UserError(f"variant {args.variant} is end-to-end: it is trained from images by `deepfepe e2e-train`")
    if v["init"] != "none" and not args.init:
        raise UserError(f"variant {args.variant} starts from the checkpoint of {v['init']}: pass it with --init")
    for f in [args.train, args.val] + ([args.init] if args.init else []):
        if not Path(f).is_file():
            raise UserError(f"missing input {f}; run the pipeline stage that writes it first")
    with _run(p, "pe_train", args.variant, p["pe"]["domain"], variant=args.variant, seed=str(args.seed)) as run:
        train, val = read_pairs(args.train), read_pairs(args.val)
        log = run.step_logger()
        summary = train_deepf(trainer_config(p, args.variant, args.seed), train, val, p["evaluation"], args.init, args.out_dir, log,
                              progress=not args.quiet)
        log.flush()
        _record_training(run, Path(args.out_dir), summary, len(train), len(val), ("best.pt", "last.pt"))
        from deepfepe import paths

        ckpts = {"deepf": Path(args.out_dir) / "best.pt"}
        if v["features"] == "superpoint":
            ckpts["superpoint"] = paths.path(p, "superpoint")  # the frozen SuperPoint of the caches
        _register_pose_model(run, p, args.variant, args.seed, ckpts)
    print(f"DeepF {args.variant}: best step {summary['best_step']}: {summary['best']} ({summary['skipped_steps']} skipped steps)")


def cmd_e2e_train(args: argparse.Namespace) -> None:
    from deepfepe.train.end_to_end import read_image_pairs, train_end_to_end, trainer_config

    p = _params(args)
    _check_choice(args.variant, list(p["variants"]), "variant")
    if not p["variants"][args.variant]["end_to_end"]:
        raise UserError(f"variant {args.variant} is not end-to-end (variants.{args.variant}.end_to_end is false)")
    from deepfepe.train.end_to_end import check_gradient_path

    try:
        check_gradient_path(p["e2e"])
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for f in (args.superpoint, args.init):
        if not Path(f).is_file():
            raise UserError(f"missing input {f}; run the pipeline stage that writes it first")
    dom = p["pe"]["domain"]
    with _run(p, "e2e_train", args.variant, dom, variant=args.variant, seed=str(args.seed)) as run:
        try:
            train, val = read_image_pairs(p, dom, "train"), read_image_pairs(p, dom, "val")
        except ValueError as exc:
            raise UserError(str(exc)) from None
        log = run.step_logger()
        summary = train_end_to_end(trainer_config(p, args.variant, args.seed), train, val, p["evaluation"], args.superpoint, args.init,
                                   args.out_dir, log, progress=not args.quiet)
        log.flush()
        _record_training(run, Path(args.out_dir), summary, len(train), len(val), ("superpoint.pt", "deepf.pt", "last.pt"))
        _register_pose_model(run, p, args.variant, args.seed,
                             {"superpoint": Path(args.out_dir) / "superpoint.pt", "deepf": Path(args.out_dir) / "deepf.pt"})
    print(f"end-to-end {args.variant}: best step {summary['best_step']}: {summary['best']} ({summary['skipped_steps']} skipped steps)")


def cmd_magicpoint(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_magicpoint

    p = _params(args)
    with _run(p, "magicpoint", "magicpoint", "shapes") as run:
        log = run.step_logger()  # per-step metrics in batches: one SQLite transaction per 50 steps, not per step
        summary = run_magicpoint(p, args.train, args.val, args.out_dir, log, progress=not args.quiet)
        log.flush()
        run.log_metrics({"best": summary["best"], "skipped_steps": summary["skipped_steps"]})
        run.log_artifact(Path(args.out_dir) / "best.pt", "checkpoints")
        _register_detector(run, p, "magicpoint", Path(args.out_dir) / "best.pt")
        run.log_artifact(Path(args.out_dir) / "metrics.json")
    print(f"MagicPoint: best step {summary['best_step']}: {summary['best']}")


def cmd_ha_labels(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_ha_labels

    p = _params(args)
    _check_choice(args.domain, list(p["domains"]), "domain")
    with _run(p, "ha_labels", "magicpoint", args.domain, domain=args.domain, split=args.split) as run:
        n = run_ha_labels(p, args.domain, args.split, args.model, args.out, progress=not args.quiet)
        run.log_metrics({"frames": n})
    print(f"wrote pseudo-labels of {n} frames to {args.out}")


def cmd_superpoint(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_superpoint

    p = _params(args)
    with _run(p, "superpoint", "superpoint", p["fe"]["adaptation"]["domain"]) as run:
        log = run.step_logger()
        summary = run_superpoint(p, args.train, args.val, args.init, args.out_dir, log, progress=not args.quiet)
        log.flush()
        run.log_metrics({"best": summary["best"], "skipped_steps": summary["skipped_steps"]})
        run.log_artifact(Path(args.out_dir) / "best.pt", "checkpoints")
        _register_detector(run, p, "superpoint", Path(args.out_dir) / "best.pt")
        run.log_artifact(Path(args.out_dir) / "metrics.json")
    print(f"SuperPoint: best step {summary['best_step']}: {summary['best']}")


def _parse_intrinsics(text: str) -> "Any":
    import numpy as np

    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"--intrinsics: expected four numbers fx,fy,cx,cy, got {text!r}") from None
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise UserError(f"--intrinsics: expected fx,fy,cx,cy with fx, fy > 0, got {text!r}")
    fx, fy, cx, cy = vals
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


# The checkout this package runs from (an editable install): its params.yaml names the pipeline's
# data folders relative to it.
PROJECT_ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def _in_folder(folder: Path) -> Iterator[None]:
    """The current folder set to ``folder`` for the block (contextlib.chdir needs Python 3.11)."""
    before = Path.cwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(before)


def _project_folder(args: argparse.Namespace, path_args: Sequence[str]) -> Path:
    """Let a user tool run from any folder: the path arguments ``path_args`` and the parameter
    files become absolute (against the current folder), and the folder of the first parameter file
    is returned: the relative data paths in the parameters point there. Without ``--configfile``
    and without a params.yaml here, the parameters are the project's own (``PROJECT_ROOT``)."""
    for name in path_args:
        if getattr(args, name, None):
            setattr(args, name, str(Path(getattr(args, name)).resolve()))
    files = [Path(f) for f in args.configfile]
    if args.configfile == ["params.yaml"] and not files[0].is_file():
        if not (PROJECT_ROOT / "params.yaml").is_file():
            raise UserError(f"no params.yaml in {Path.cwd()} nor in the project folder {PROJECT_ROOT}; "
                            "pass --configfile with the pipeline's parameter files")
        files = [PROJECT_ROOT / "params.yaml"]
    files = [f.resolve() for f in files]
    args.configfile = [str(f) for f in files]
    return files[0].parent


DEFAULT_ESTIMATE_VARIANT = "Sp-Df-fp-end"


def cmd_estimate(args: argparse.Namespace) -> None:
    from deepfepe.data.kitti import KittiLayoutError, read_image
    from deepfepe.estimate import EstimateError, estimate_pair, plot_estimate

    project = _project_folder(args, ("image1", "image2", "plot", "checkpoint", "superpoint"))
    K = _parse_intrinsics(args.intrinsics)
    K2 = _parse_intrinsics(args.intrinsics2) if args.intrinsics2 else None
    with _in_folder(project):  # the checkpoints and training frames the parameters name
        if args.model:
            from deepfepe.registry import ModelError, model_files

            if args.checkpoint or args.superpoint:
                raise UserError("--model brings its own networks: leave out --checkpoint and --superpoint")
            try:
                spec, p, files = model_files(args.model)
            except ModelError as exc:
                raise UserError(str(exc)) from None
            if spec["kind"] != "pose":
                raise UserError(f"--model {args.model} is a {spec['kind']} model, not a pose model (models:/deepfepe@...)")
            if args.variant and args.variant != spec["variant"]:
                raise UserError(f"--model {args.model} is variant {spec['variant']}, not --variant {args.variant}")
            variant, superpoint, deepf = spec["variant"], files.get("superpoint"), files.get("deepf")
        else:
            p = _params(args)
            variant, superpoint, deepf = args.variant or DEFAULT_ESTIMATE_VARIANT, args.superpoint, args.checkpoint
            _check_choice(variant, list(p["variants"]), "variant")
        try:
            img1, img2 = read_image(Path(args.image1)), read_image(Path(args.image2))
            result = estimate_pair(p, variant, img1, img2, K, superpoint=superpoint, deepf=deepf, K2=K2)
        except (KittiLayoutError, EstimateError) as exc:
            raise UserError(str(exc)) from None
        if args.model:
            result["model"] = args.model
    if args.plot:
        plot_estimate(result, args.plot)
    print(json.dumps({k: v for k, v in result.items() if not k.startswith("_")}, indent=2))
    if not result["ok"]:
        print(f"estimation failed: {result['matches']} matches (need at least 8 consistent ones)", file=sys.stderr)
        sys.exit(3)


def cmd_trajectory(args: argparse.Namespace) -> None:
    from deepfepe.data.kitti_poses import KittiFormatError, read_kitti_poses, write_kitti_poses
    from deepfepe.estimate import EstimateError
    from deepfepe.evaluate.odometry import kitti_metric
    from deepfepe.io import atomic_path
    from deepfepe.trajectory import TrajectoryError, plot_trajectory, run_trajectory

    project = _project_folder(args, ("source", "out", "plot", "pairs", "gt", "checkpoint", "superpoint"))
    K = _parse_intrinsics(args.intrinsics)
    lengths = _parse_lengths(args.lengths) if args.lengths else None
    gt = None
    if args.gt:
        try:
            gt = read_kitti_poses(args.gt)
        except KittiFormatError as exc:
            raise UserError(str(exc)) from None
    with _in_folder(project):
        p = _params(args)
        _check_choice(args.variant, list(p["variants"]), "variant")
        try:
            res = run_trajectory(p, args.variant, args.source, K, superpoint=args.superpoint, deepf=args.checkpoint,
                                 step_m=args.step_m, progress=not args.quiet)
        except (TrajectoryError, EstimateError) as exc:
            raise UserError(str(exc)) from None
    vo = p["evaluation"]["vo"]
    metric = None
    if gt is not None:
        if len(gt) != res["n_frames"]:
            raise UserError(f"--gt {args.gt} has {len(gt)} poses, the sequence {res['n_frames']} frames")
        try:
            m = kitti_metric(gt, res["poses"], lengths=lengths or vo["lengths_m"], step=args.step or int(vo["step_frames"]), align=True)
        except ValueError as exc:
            raise UserError(f"KITTI metric: {exc} (shorter --lengths fit shorter sequences)") from None
        metric = {"t_err_percent": float(m["t_err_percent"]), "r_err_deg_per_100m": float(m["r_err_deg_per_100m"]),
                  "num_segments": int(m["num_segments"])}
    write_kitti_poses(args.out, res["poses"])
    pairs_path = args.pairs or str(Path(args.out).with_suffix(".pairs.csv"))
    with atomic_path(pairs_path, suffix=".csv") as tmp:
        res["pairs"].to_csv(tmp, index=False)
    if args.plot:
        plot_trajectory(res["poses"], args.plot, gt, title=f"{args.variant}: {res['n_frames']} frames")
    inl = res["pairs"]["inliers"]
    print(json.dumps({"variant": args.variant, "frames": res["n_frames"], "failed_pairs": res["n_failed"],
                      "failed_rule": "a failed pair counts as no rotation and one step straight ahead (as the vo stage)",
                      "step_m": args.step_m, "inliers": {"mean": float(inl.mean()), "min": int(inl.min())},
                      "resolution": res["resolution"], "poses": args.out, "pairs": pairs_path, "plot": args.plot,
                      "kitti_metric": metric}, indent=2))


def _parse_resize(text: str) -> tuple[int, int]:
    """``--resize`` "800x600" (width x height) -> (h, w)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 16 or int(m.group(2)) < 16:
        raise UserError(f"--resize: expected WIDTHxHEIGHT in pixels (each at least 16), e.g. 800x600; got {text!r}")
    return int(m.group(2)), int(m.group(1))


def cmd_convert_apolloscape(args: argparse.Namespace) -> None:
    from deepfepe.data.apolloscape import ApolloScapeError, convert
    from deepfepe.progress import progress_bar

    resize = _parse_resize(args.resize) if args.resize else None
    bar = progress_bar(None, "convert-apolloscape", enabled=not args.quiet)
    try:
        mapping = convert(args.src, args.dst, camera=args.camera, records=args.records, resize=resize,
                          progress=lambda n, rec: bar.update(1))
    except ApolloScapeError as exc:
        raise UserError(str(exc)) from None
    finally:
        bar.close()
    for seq, m in mapping.items():
        if m["missing_poses"]:
            print(f"sequence {seq} ({m['record']}): {len(m['missing_poses'])} image(s) without a pose left out, e.g. "
                  f"{', '.join(m['missing_poses'][:3])}", file=sys.stderr)
    print(json.dumps({"dst": args.dst, "sequences": {s: {k: m[k] for k in ("record", "frames", "size", "intrinsics")}
                                                     for s, m in mapping.items()},
                      "missing_poses": sum(len(m["missing_poses"]) for m in mapping.values())}, indent=2))


def _parse_lengths(text: str) -> list[float]:
    """``--lengths`` "100,200" -> [100.0, 200.0]: positive numbers of metres."""
    try:
        lengths = [float(x) for x in text.split(",")]
    except ValueError:
        raise UserError(f"--lengths must be comma-separated numbers of metres, e.g. 100,200,400; got {text!r}") from None
    if not all(math.isfinite(v) and v > 0 for v in lengths):
        raise UserError(f"--lengths must be positive (metres); got {text!r}")
    return lengths


def cmd_kitti_metric(args: argparse.Namespace) -> None:
    from deepfepe.data.kitti_poses import KittiFormatError
    from deepfepe.evaluate.odometry import kitti_metric_files

    lengths = _parse_lengths(args.lengths) if args.lengths else None
    kw = {"lengths": lengths} if lengths else {}
    try:
        m = kitti_metric_files(args.gt_poses, args.est_poses, step=args.step, align=not args.no_align, **kw)
    except (KittiFormatError, ValueError) as exc:
        raise UserError(str(exc)) from None
    m = {k: v for k, v in m.items() if k != "per_length"} | {"per_length": {f"{k:g}": v for k, v in m["per_length"].items()}}
    print(json.dumps(m, indent=2, default=float))


# --- parser ---------------------------------------------------------------------------------
# Commands a user runs by hand; every other one is a pipeline stage that Snakemake runs.
USER_TOOLS = ("estimate", "trajectory", "convert-apolloscape", "kitti-metric", "runs", "dvc-yaml")




def _grouped_help(summaries: dict[str, str]) -> str:
    """The top-level help's command list: pipeline stages first, then the user tools."""
    width = max(map(len, summaries)) + 2
    stages = [n for n in summaries if n not in USER_TOOLS]
    tools = [n for n in summaries if n in USER_TOOLS]
    lines = ["pipeline stages (Snakemake and `dvc repro` run these):"]
    lines += [f"  {n:<{width}}{summaries[n]}" for n in stages]
    lines += ["", "user tools:"]
    lines += [f"  {n:<{width}}{summaries[n]}" for n in tools]
    lines += ["", "`deepfepe <command> --help` says what a command reads and writes."]
    return "\n".join(lines)


def _checkpoint_flags(sp: argparse.ArgumentParser) -> None:
    """--checkpoint / --superpoint of the user tools that run a variant's networks."""
    sp.add_argument("--checkpoint", help="DeepF checkpoint (default: the pipeline's for the variant)")
    sp.add_argument("--superpoint", help="SuperPoint checkpoint (default: the pipeline's for the variant)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="deepfepe", description="DeepFEPE ablation pipeline: stage commands and user tools.",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="<command>")
    summaries: dict[str, str] = {}
    add_parser = sub.add_parser

    def add_command(name: str, help: str, **kw: Any) -> argparse.ArgumentParser:
        # No help= to argparse: its flat list would repeat the grouped one in the epilog.
        summaries[name] = help
        return add_parser(name, **kw)

    sub.add_parser = add_command  # type: ignore[method-assign]

    def stage(name: str, func: Callable, help_: str, description: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.add_argument("--configfile", nargs="+", default=["params.yaml"], metavar="FILE", help=CONFIG_HELP)
        sp.add_argument("--threads", type=int, default=int(os.environ.get("DEEPFEPE_THREADS", "1")), help="CPU threads (torch, OpenCV)")
        sp.add_argument("--quiet", action="store_true", help="no progress bar")
        sp.set_defaults(func=func)
        return sp

    sp = stage("render", cmd_render, "render one sequence of a domain in KITTI layout",
               "Reads: params (domains.<domain>.render, splits).\n"
               "Writes: <root>/sequences/<seq>/{image_2/*.png,calib.txt,times.txt} and <root>/poses/<seq>.txt\n"
               "(root = domains.<domain>.root); the pose file is written last, atomically.")
    sp.add_argument("--domain", required=True)
    sp.add_argument("--sequence", required=True)

    sp = stage("cache", cmd_cache, "match consecutive frames of a split into the HDF5 correspondence cache",
               "Reads: the KITTI-layout sequences of <domain>/<split> and params features.<features>.\n"
               "Writes: --out, one HDF5 file (schema in deepfepe/data/cache.py and the README).")
    sp.add_argument("--features", required=True)
    sp.add_argument("--domain", required=True)
    sp.add_argument("--split", required=True)
    sp.add_argument("--out", required=True)
    sp.add_argument("--model", default=None, help="SuperPoint checkpoint (features superpoint)")
    sp.add_argument("--variant", help="the end-to-end variant whose fine-tuned SuperPoint --model is (MLflow tag)")
    sp.add_argument("--seed", type=int, help="the run seed of that variant (MLflow tag)")
    sp.add_argument("--reuse-cache", default=None,
                    help="a cache built with --reuse-model: copied instead of extracting when --model has the same weights")
    sp.add_argument("--reuse-model", default=None, help="the SuperPoint checkpoint --reuse-cache was built with")

    sp = stage("shapes", cmd_shapes, "generate one split of the synthetic-shapes dataset",
               "Reads: params fe.shapes.\nWrites: --out (HDF5: images, keypoints, primitive labels).")
    sp.add_argument("--split", required=True)
    sp.add_argument("--out", required=True)

    sp = stage("magicpoint", cmd_magicpoint, "train MagicPoint (detector only) on synthetic shapes",
               "Reads: --train / --val shapes files, params fe.magicpoint, fe.homography, fe.photometric, fe.width.\n"
               "Writes: --out-dir/best.pt (best validation F1), last.pt (resume), metrics.json. Resumes from last.pt.")
    sp.add_argument("--train", required=True)
    sp.add_argument("--val", required=True)
    sp.add_argument("--out-dir", required=True)

    sp = stage("ha-labels", cmd_ha_labels, "homography-adaptation pseudo-labels for the frames of a split",
               "Reads: --model (MagicPoint), the domain's frames, params fe.adaptation, fe.homography.\n"
               "Writes: --out (HDF5: keypoints per frame).")
    sp.add_argument("--domain", required=True)
    sp.add_argument("--split", required=True)
    sp.add_argument("--model", required=True)
    sp.add_argument("--out", required=True)

    sp = stage("superpoint", cmd_superpoint, "train SuperPoint (detector + descriptor) on pseudo-labelled frame pairs",
               "Reads: --train / --val pseudo-label files (and their frames), --init (MagicPoint), params fe.superpoint.\n"
               "Writes: --out-dir/best.pt (best validation fe.superpoint.select_by), last.pt (resume), metrics.json.")
    sp.add_argument("--train", nargs="+", required=True)
    sp.add_argument("--val", nargs="*", default=[])
    sp.add_argument("--init", required=True)
    sp.add_argument("--out-dir", required=True)

    sp = stage("evaluate", cmd_evaluate, "estimate and score the pose of every pair of a cache for one variant",
               "Reads: --cache (test split of --domain), params variants.<variant>, estimators, evaluation.\n"
               "Writes: --pairs (CSV: per-pair estimates and errors) and --metrics (JSON: inlier ratios at\n"
               "evaluation.thresholds_deg, mean, median, headline numbers).")
    _variant_cache_args(sp)
    sp.add_argument("--pairs", required=True)
    sp.add_argument("--metrics", required=True)
    sp.add_argument("--model", help="the trained DeepF checkpoint (deepf variants)")
    sp.add_argument("--seed", type=int, help="the run seed (see `seeds` in params.yaml) the model belongs to (MLflow tag)")

    sp = stage("diagnose", cmd_diagnose, "does DeepF learn? the weighted 8-point under reference weights and the trained network",
               "Reads: --cache (test split of --domain) and --model (a trained DeepF), params evaluation.diagnose,\n"
               "estimators.ransac. Writes: --out (JSON: pose errors and weight mass on true inliers of uniform,\n"
               "oracle and RANSAC-inlier weights and of each of the network's passes).")
    _variant_cache_args(sp)
    sp.add_argument("--model", required=True, help="the trained DeepF checkpoint")
    sp.add_argument("--seed", type=int, help="the run seed the model belongs to (MLflow tag)")
    sp.add_argument("--out", required=True)

    sp = stage("pe-train", cmd_pe_train, "train DeepF (pose estimation) from the correspondence cache with the F- or pose-loss",
               "Reads: --train / --val caches (train and val splits of pe.domain for the variant's features), --init\n"
               "(the checkpoint of the variant named by variants.<variant>.init), params pe, variants.<variant>.\n"
               "Writes: --out-dir/best.pt (best validation score), last.pt (resume), metrics.json. Logged to MLflow.")
    sp.add_argument("--variant", required=True)
    sp.add_argument("--seed", type=int, default=0, help="run seed: training uses the stage seed + this (see `seeds`)")
    sp.add_argument("--train", required=True)
    sp.add_argument("--val", required=True)
    sp.add_argument("--init")
    sp.add_argument("--out-dir", required=True)

    sp = stage("e2e-train", cmd_e2e_train, "fine-tune SuperPoint and DeepF end to end from image pairs",
               "Reads: --superpoint (the superpoint stage), --init (the DeepF of variants.<variant>.init), the train\n"
               "and val frames of pe.domain, params e2e, fe.extract, pe.model, pe.f_loss, pe.pose_loss.\n"
               "Writes: --out-dir/superpoint.pt and deepf.pt (best validation score), best.pt / last.pt (both\n"
               "networks; last.pt resumes), metrics.json. Logged to MLflow.")
    sp.add_argument("--variant", required=True)
    sp.add_argument("--seed", type=int, default=0, help="run seed: training uses the stage seed + this (see `seeds`)")
    sp.add_argument("--superpoint", required=True)
    sp.add_argument("--init", required=True)
    sp.add_argument("--out-dir", required=True)

    sp = stage("vo", cmd_vo, "visual odometry of one variant on the test sequences (KITTI metric)",
               "Reads: --pairs (the evaluate stage's CSV on evaluation.vo.domain) and the ground-truth poses.\n"
               "Writes: --out (JSON per sequence: t_err %, r_err deg/100m) and <seq>.txt KITTI trajectories beside it.")
    sp.add_argument("--variant", required=True)
    sp.add_argument("--seed", type=int, help="the run seed of the evaluated variant (MLflow tag)")
    sp.add_argument("--pairs", required=True)
    sp.add_argument("--out", required=True)

    sp = stage("correspondences", cmd_correspondences, "epipolar quality of cached matches (Table VII)",
               "Reads: --cache. Writes: --out (JSON: fractions under evaluation.epipolar_thresholds_px, match counts).")
    sp.add_argument("--features", required=True, help="tag of the MLflow run")
    sp.add_argument("--domain", required=True, help="tag of the MLflow run")
    sp.add_argument("--variant", help="the end-to-end variant the cache belongs to (MLflow tag)")
    sp.add_argument("--seed", type=int, help="the run seed of that variant (MLflow tag)")
    sp.add_argument("--cache", required=True)
    sp.add_argument("--out", required=True)

    sp = stage("tables", cmd_tables, "write the paper's Tables II-VII from the metrics files",
               "Reads: data/<profile>/eval/**/{metrics,vo}.json and correspondence metrics of the listed variants.\n"
               "Writes: --out (LaTeX, default reports/tables.tex) and --metrics (reports/metrics.json).")
    sp.add_argument("--out", default="reports/tables.tex")
    sp.add_argument("--metrics", default="reports/metrics.json")
    sp.add_argument("--pdf", default="reports/tables.pdf", help="also compile this PDF when a LaTeX engine is installed ('' to skip)")

    sp = stage("summary", cmd_summary, "what the numbers say against the paper's claims, and the paired bootstrap",
               "Reads: every variant's metrics and per-pair files on report.source_domain and report.target_domain.\n"
               "Writes: --out (reports/summary.md: a verdict per claim with its numbers) and --bootstrap (LaTeX:\n"
               "Sp-Df-fp-end minus each other variant, 95 % paired-bootstrap intervals of the headline metrics).")
    sp.add_argument("--out", default="reports/summary.md")
    sp.add_argument("--bootstrap", default="reports/bootstrap.tex")

    sp = stage("paper-figures", cmd_paper_figures, "the paper's Fig. 3 comparison, VO trajectories and training curves",
               "Reads: per-pair files, caches and DeepF checkpoints of Si-Ran / Si-Df-fp / Sp-Df-fp-end, the VO\n"
               "trajectories, the MLflow training runs. Writes: the three PNGs, and the training curves as data\n"
               "(--plots-dir/training_{loss,validation}_{pe,e2e}.csv: step and one column per variant).")
    sp.add_argument("--comparison", required=True)
    sp.add_argument("--vo", required=True)
    sp.add_argument("--curves", required=True)
    sp.add_argument("--plots-dir", default="reports/plots", help="where the curves' CSV files go (default: %(default)s)")

    sp = stage("keypoint-distribution", cmd_keypoint_distribution, "the paper's Fig. 5: keypoints before / after end-to-end training",
               "Reads: the frozen-SuperPoint and --variant's test caches of report.source_domain. Writes: --out (PNG).")
    sp.add_argument("--variant", required=True)
    sp.add_argument("--out", required=True)

    sp = stage("benchmarks-report", cmd_benchmarks_report, "per-rule time and memory from Snakemake's benchmark files",
               "Reads: data/<profile>/benchmarks/**.tsv. Writes: --out (markdown; Snakemake writes it after every run).")
    sp.add_argument("--out", default="reports/benchmarks.md")

    sp = stage("figures", cmd_figures, "error CDFs and an example pair with epipolar lines, for one domain",
               "Reads: every variant's per-pair CSV on --domain and the domain's test images and poses.\n"
               "Writes: --cdf (PNG: rotation / translation error CDF per variant) and --pair (PNG: the test pair\n"
               "with the largest rotation, ground-truth and estimated epipolar lines), and the CDFs as data\n"
               "(--plots-dir/cdf_{rotation,translation}_<domain>.csv: threshold_deg and one column per variant).\n"
               "Logged to MLflow.")
    sp.add_argument("--domain", required=True)
    sp.add_argument("--cdf", required=True)
    sp.add_argument("--pair", required=True)
    sp.add_argument("--plots-dir", default="reports/plots", help="where the CDFs' CSV files go (default: %(default)s)")

    sp = stage("keypoint-figure", cmd_keypoint_figure, "detected keypoints: SIFT and SuperPoint on a test frame, MagicPoint on shapes",
               "Reads: --superpoint and --magicpoint checkpoints, --shapes (the shapes test split) and the middle\n"
               "frame of the source domain's first test sequence.\n"
               "Writes: --out (PNG, three panels). Logged to MLflow.")
    sp.add_argument("--superpoint", required=True)
    sp.add_argument("--magicpoint", required=True)
    sp.add_argument("--shapes", required=True)
    sp.add_argument("--out", required=True)

    sp = stage("mlflow-init", cmd_mlflow_init, "create the MLflow store and the 'deepfepe' experiment (once, before parallel jobs)",
               "Reads: MLFLOW_TRACKING_URI if set, else uses sqlite:///<repo>/mlflow.db.\n"
               "Writes: the store (if new) and --out (JSON: tracking URI and experiment id).")
    sp.add_argument("--out", required=True)

    sp = stage("runs", cmd_runs, "list the latest finished MLflow run per job (stage, variant, domain, sequence/split)",
               "Reads: the MLflow store (MLFLOW_TRACKING_URI or sqlite:///<repo>/mlflow.db).\nPrints: one line per run (or JSON).")
    sp.add_argument("--stage", default=None, help="only this stage (e.g. evaluate)")
    sp.add_argument("--json", action="store_true")

    sp = stage("dvc-yaml", cmd_dvc_yaml, "generate dvc.yaml from the Snakefile (one DVC stage per Snakemake job)",
               "Reads: the Snakefile's DAG (snakemake --detailed-summary) under --configfile, deepfepe/stages.py.\n"
               "Writes: --out (default dvc.yaml); with --check, only verifies it is up to date.")
    sp.add_argument("--out", default="dvc.yaml")
    sp.add_argument("--check", action="store_true")

    sp = stage("estimate", cmd_estimate, "relative pose of any image pair",
               "Reads: two images (any size, colour or grey, any format OpenCV decodes) and, for learned variants,\n"
               "the pipeline's checkpoints (or --checkpoint / --superpoint); learned variants resize both images to\n"
               "about the pixel count of their training frames, keeping the aspect ratio, and scale the intrinsics\n"
               "with them.\n"
               "Prints: JSON with R (3x3), t (unit 3-vector), rotation angle and vector (deg), keypoint/match/inlier\n"
               "counts, the resolution used and a summary of DeepF's weights.\n"
               "Convention: X2 = R X1 + t, i.e. R, t map points from camera-1 to camera-2 coordinates.\n"
               "Exit status 3 when no pose could be estimated.")
    sp.add_argument("image1")
    sp.add_argument("image2")
    sp.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels of both images (of image 1 with --intrinsics2)")
    sp.add_argument("--intrinsics2", help="fx,fy,cx,cy of image 2 when its camera differs (e.g. a rectified stereo pair's right view)")
    sp.add_argument("--variant", default=None, help=f"any variant of params.yaml (default: {DEFAULT_ESTIMATE_VARIANT})")
    sp.add_argument("--model", help="a registered model instead of the pipeline's checkpoints, e.g. models:/deepfepe@best "
                                    "or models:/deepfepe@default-Sp-Df-fp-end-seed0 (deepfepe/registry.py)")
    _checkpoint_flags(sp)
    sp.add_argument("--plot", help="write a PNG of the matches and epipolar lines here")

    sp = stage("trajectory", cmd_trajectory, "visual odometry over a folder of images or a video",
               "Reads: SOURCE, a folder of images (sorted by file name) or a video file OpenCV decodes, all frames of\n"
               "one size from one camera; for learned variants the pipeline's checkpoints (or --checkpoint / --superpoint).\n"
               "Each consecutive pair gets the variant's relative pose (as `deepfepe estimate`), and the poses are chained\n"
               "with unit steps (--step-m metres); a failed pair counts as no rotation and one step straight ahead,\n"
               "the rule of the vo stage.\n"
               "Writes: --out (KITTI poses, camera-to-world, 12 numbers a row), --pairs (CSV: per-pair matches, inliers,\n"
               "failed; default: --out with .pairs.csv), --plot (top view). Prints: JSON summary, and with --gt the\n"
               "KITTI metric after Sim(3) alignment (segment lengths and step of evaluation.vo unless given).")
    sp.add_argument("source", help="folder of images or a video file")
    sp.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels of the frames")
    sp.add_argument("--variant", default="Si-Ran", help="any variant of params.yaml (default: Si-Ran)")
    sp.add_argument("--out", default="trajectory.txt", help="KITTI pose file to write (default: trajectory.txt)")
    sp.add_argument("--pairs", help="per-pair CSV to write (default: --out with the suffix .pairs.csv)")
    sp.add_argument("--plot", help="write a PNG top view here")
    sp.add_argument("--step-m", type=float, default=1.0, help="metres per step (default 1: unit steps)")
    sp.add_argument("--gt", help="ground-truth KITTI pose file of the same frames: print the KITTI metric")
    sp.add_argument("--lengths", default="", help="with --gt: comma-separated segment lengths in metres")
    sp.add_argument("--step", type=int, default=0, help="with --gt: frames between segment starts")
    _checkpoint_flags(sp)

    sp = stage("convert-apolloscape", cmd_convert_apolloscape, "ApolloScape road folder to the KITTI odometry layout",
               "Reads: SRC, one ApolloScape road folder: image/<day>/<Record>/Camera N/*.jpg with\n"
               "pose/<day>/<Record>/Camera N.txt (self-localization; rows: name roll,pitch,yaw,x,y,z), or\n"
               "ColorImage/<Record>/Camera N/*.jpg with Pose/<Record>/Camera N/pose.txt (rows: 4x4 camera-to-world, name).\n"
               "Writes: DST/sequences/XX/image_2/NNNNNN.png, calib.txt (the camera's intrinsics, scaled to the written\n"
               "size, as P0 and P2), times.txt; DST/poses/XX.txt (KITTI convention, relative to the first frame);\n"
               "DST/mapping.json (sequence -> record). One sequence per record; images without a pose are reported\n"
               "and left out.")
    sp.add_argument("src", help="an ApolloScape road folder, e.g. .../Road11")
    sp.add_argument("dst", help="the KITTI-layout root to write (point a disk domain's root at it)")
    sp.add_argument("--camera", type=int, default=5, help="camera number (default 5, the paper's)")
    sp.add_argument("--records", nargs="+", help="records to convert, e.g. Record001 Record002 (default: all)")
    sp.add_argument("--resize", help="write the images at WIDTHxHEIGHT, e.g. 800x600 (default: their own size)")

    sp = sub.add_parser("kitti-metric", help="KITTI odometry metric between two KITTI pose files",
                        description="Reads: GT_POSES and EST_POSES (KITTI poses/XX.txt format, same number of rows).\n"
                                    "Prints: JSON with t_err_percent, r_err_deg_per_100m, num_segments, per-length values.",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sp.add_argument("gt_poses")
    sp.add_argument("est_poses")
    sp.add_argument("--lengths", default="", help="comma-separated segment lengths in metres (default 100,...,800)")
    sp.add_argument("--step", type=int, default=10, help="frames between segment starts")
    sp.add_argument("--no-align", action="store_true", help="skip the Sim(3) Umeyama alignment")
    sp.set_defaults(func=cmd_kitti_metric, threads=1)
    ap.epilog = _grouped_help(summaries)
    return ap


def _terminated(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def main(argv: Sequence[str] | None = None) -> None:
    from deepfepe.config import ConfigError
    from deepfepe.errors import CacheError, CheckpointError, KittiLayoutError, LabelsFileError, ShapesFileError

    args = build_parser().parse_args(argv)
    # A terminated job (Snakemake stopping on Ctrl-C or an error, Slurm's scancel) unwinds like
    # Ctrl-C, so the writers remove their temporary files instead of leaving them behind.
    signal.signal(signal.SIGTERM, _terminated)
    try:
        _threads(args.threads, args.command)
        args.func(args)
    except (UserError, ConfigError, CacheError, KittiLayoutError, FileNotFoundError, ShapesFileError, CheckpointError,
            LabelsFileError) as exc:
        print(f"deepfepe {args.command}: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print(f"deepfepe {args.command}: interrupted; nothing unfinished was kept under its final name "
              "(a training job resumes from its last checkpoint when rerun)", file=sys.stderr)
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 128 + signal.SIGTERM:
            print(f"deepfepe {args.command}: terminated; nothing unfinished was kept under its final name "
                  "(a training job resumes from its last checkpoint when rerun)", file=sys.stderr)
        raise


if __name__ == "__main__":
    main()
