# Shared set-up: validate the merged parameters before any job, and the input functions.
import os
import re
import sys
from pathlib import Path

from snakemake.exceptions import WorkflowError

from deepfepe import code_deps, paths, schedule, scheduler_timer, tracking
from deepfepe.config import ConfigError, load_params, validate
from deepfepe.dvc_yaml import record_in_dvc as _record_in_dvc
from deepfepe.stages import stage_values

# Snakemake's scheduler starts one more re-evaluation timer per finished job while jobs wait for a
# core; keep one pending instead (deepfepe/scheduler_timer.py: same schedule; Snakemake's own CPU in a
# default run 76 s instead of over 300 s).
scheduler_timer.patch_snakemake()

# Telemetry off: machines may be offline and runs must not phone home.
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

# The files the stage commands read: params.yaml then every --configfile overlay, in order.
def _rel(f):
    """Overlay paths relative to the working directory when inside it (portable commands and logs)."""
    r = os.path.relpath(os.path.abspath(f))
    return str(f) if r.startswith("..") else r


CONFIGFILES = ["params.yaml"] + [_rel(f) for f in workflow.overwrite_configfiles if os.path.abspath(f) != os.path.abspath("params.yaml")]
try:
    config = validate(config, source=" + ".join(CONFIGFILES))
    if load_params(CONFIGFILES) != config:
        raise ConfigError(
            "parameters given with --config key=value are not seen by the stage commands; "
            "put them in an overlay file and pass it with --configfile"
        )
except ConfigError as exc:
    sys.exit(f"deepfepe: {exc}")

CFG = " ".join(CONFIGFILES)
DATA = paths.data_dir(config)
BENCH = f"{DATA}/benchmarks"
# Jobs find the MLflow store (sqlite:///<repo>/mlflow.db) from here, whatever their directory.
os.environ.setdefault("DEEPFEPE_ROOT", os.path.abspath(workflow.basedir))
VARIANTS = list(config["variants"])
EVAL_DOMAINS = list(config["evaluation"]["domains"])


_WILDCARDS = ("features", "domain", "split", "variant", "seq", "seed")


def P(kind, **fields):
    """Path pattern of one artifact kind (deepfepe/paths.py), wildcards left as {name}."""
    keep = {k: "{" + k + "}" for k in _WILDCARDS}
    keep.update(fields)
    return paths.PATTERNS[kind].format(data=DATA, **keep)


def LOG(rule):
    """The log file pattern of a rule (deepfepe/paths.py LOGS)."""
    return paths.LOGS[rule].format(data=DATA, **{k: "{" + k + "}" for k in _WILDCARDS})


def BENCHMARK(rule):
    """The benchmark file pattern of a rule: its log path under benchmarks/, as .tsv."""
    return LOG(rule).replace(f"{DATA}/logs/", f"{BENCH}/", 1)[: -len(".log")] + ".tsv"


def PRIORITY(rule):
    """A rule's ``priority:``: the jobs of the pipeline's longest chain start first (deepfepe/schedule.py)."""
    return lambda wildcards: schedule.priority(config, rule, dict(wildcards.items()))


def reads(stage):
    """A rule's params: every parameter its stage command reads (deepfepe/stages.py)."""
    return lambda w: stage_values(config, stage, dict(w.items()))


wildcard_constraints:
    domain="|".join(map(re.escape, config["domains"])),
    variant="|".join(map(re.escape, VARIANTS)) or "^$",
    split="train|val|test",
    features="sift|superpoint",
    seq="[0-9A-Za-z_-]+",
    seed="[0-9]+",


def pose_files(domain, split):
    """Ground-truth pose files of every sequence of a domain's split (the render rule's marker)."""
    root = paths.domain_root(config, domain)
    return [str(root / "poses" / f"{s}.txt") for s in config["domains"][domain]["splits"][split]]


def sequence_dirs(domain, split):
    """The image folders of a split (rendered by the render rule, or on disk for real data)."""
    root = paths.domain_root(config, domain)
    return [str(root / "sequences" / s) for s in config["domains"][domain]["splits"][split]]


def split_pose_files(wildcards):
    return pose_files(wildcards.domain, wildcards.split)


def split_sequence_dirs(wildcards):
    return sequence_dirs(wildcards.domain, wildcards.split)


def variant_cache(wildcards):
    """The test-split cache a variant's run is evaluated on (an end-to-end variant's own, re-extracted)."""
    return str(paths.variant_cache(config, wildcards.variant, wildcards.domain, wildcards.seed))


def variant_model(wildcards):
    """The DeepF checkpoint a deepf variant's run is evaluated with (none for the classical ones)."""
    if config["variants"][wildcards.variant]["pose"] != "deepf":
        return []
    return [str(paths.deepf_model(config, wildcards.variant, wildcards.seed))]


def reuse_inputs(stage):
    """For an end-to-end variant's evaluate / diagnose job: the init variant's result of the same
    stage with the cache and model it scored (deepfepe.paths.reusable_source). The command copies
    that result when its own cache and DeepF weights are byte-identical (a run that published its
    start), and computes otherwise."""
    def inputs(wildcards):
        src = paths.reusable_source(config, wildcards.variant)
        if src is None or (stage == "diagnose" and src not in paths.diagnosed_variants(config)):
            return {}
        w = {"variant": src, "domain": wildcards.domain, "seed": wildcards.seed}
        results = ({"reuse_pairs": P("pairs", **w), "reuse_metrics": P("metrics", **w)} if stage == "evaluate"
                   else {"reuse_diagnosis": P("diagnose", **w)})
        return {**results, "reuse_cache": str(paths.variant_cache(config, src, wildcards.domain, wildcards.seed)),
                "reuse_model": str(paths.deepf_model(config, src, wildcards.seed))}
    return inputs


def ransac_inputs(wildcards):
    """For a diagnose job: the evaluation of the RANSAC variant on the same features, and its
    cache (deepfepe.paths.ransac_baseline); the command takes its inlier sets when that cache is
    the job's own (byte for byte) and runs RANSAC otherwise."""
    base = paths.ransac_baseline(config, wildcards.variant)
    if base is None:
        return {}
    seed = paths.variant_seeds(config, base)[0]
    return {"ransac_pairs": P("pairs", variant=base, domain=wildcards.domain, seed=seed),
            "ransac_cache": str(paths.variant_cache(config, base, wildcards.domain, seed))}


def reuse_flags(input):
    """The --reuse-* (and --ransac-*) flags of the reuse_inputs (ransac_inputs) in a job's input."""
    names = ("reuse_pairs", "reuse_metrics", "reuse_diagnosis", "reuse_cache", "reuse_model", "ransac_pairs", "ransac_cache")
    return " ".join(f"--{n.replace('_', '-')} {getattr(input, n)}" for n in names if n in input.keys())


def seeds_of(variant):
    """The run seeds of a variant (deepfepe.paths.variant_seeds)."""
    return paths.variant_seeds(config, variant)


def write_benchmarks_report():
    """After a successful run (not one DVC started per stage): reports/benchmarks.md from the benchmark files."""
    if not os.environ.get("DEEPFEPE_FROM_DVC") and os.path.isdir(BENCH):
        shell(f"deepfepe benchmarks-report --configfile {CFG} --out {paths.PATTERNS['benchmarks_report']}")


# The source files each rule's `deepfepe <command>` runs (deepfepe/code_deps.py derives them from
# the imports): an edit of one reruns exactly the jobs that run it, as in dvc.yaml. A workflow folder
# without the package beside it (the workflow copied elsewhere, deepfepe installed) takes the
# installed package's files, by absolute path.
CODE = code_deps.workflow_sources(Path(workflow.basedir))


def code_of(rule):
    """The rule's code inputs (deepfepe.code_deps.rule_sources)."""
    return CODE[rule]


def start_pipeline_run():
    """Before the first job: the MLflow run of this invocation, which the jobs' runs nest under
    (not when DVC starts Snakemake once per stage: each of those is one job, not a pipeline run)."""
    if not os.environ.get("DEEPFEPE_FROM_DVC"):
        from deepfepe.registry import log_and_register  # the spool logger registers the training jobs' models

        tracking.start_pipeline_run(config, sys.argv[1:], register=log_and_register)


def end_pipeline_run(ok):
    tracking.end_pipeline_run(ok)


def print_mlflow_hint():
    """After a successful run: how to open the MLflow UI on this pipeline's runs table."""
    init = P("mlflow_init")
    if os.path.isfile(init):
        print(tracking.ui_hint(init))


def record_in_dvc():
    """After a successful run: let DVC record the outputs (skipped when DVC started this run)."""
    _record_in_dvc(CONFIGFILES)
