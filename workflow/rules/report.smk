# The paper's tables and the figures, from the metrics and per-pair files.


def table_inputs(wildcards):
    """Every metrics file the tables read (deepfepe.report.tables.collect reads the same)."""
    t = config["report"]["tables"]
    listed = set().union(*map(set, t.values()))
    files = []
    for v in VARIANTS:
        if v not in listed:
            continue
        files += [P("metrics", variant=v, domain=d, seed=s) for d in EVAL_DOMAINS for s in seeds_of(v)]
        if v in t["vo"]:
            files += [P("vo", variant=v, seed=s) for s in seeds_of(v)]
        if v in t["correspondences"]:
            files += [str(f) for f in paths.correspondence_files(config, v, config["report"]["source_domain"])]
    # The main target also builds the figures (Snakemake report, DVC plots).
    files += [P(k, domain=d) for k in ("figure_cdf", "figure_pair") for d in EVAL_DOMAINS]
    files += keypoint_figure()
    # ... and the claims summary and the paper's figures, so `snakemake reports/tables.tex` builds everything.
    files += [P("summary"), P("bootstrap"), *paper_figures(), *keypoint_distribution()]
    return sorted(set(files)) + [P("mlflow_init")]


COMPARED = [v for v in ("Si-Ran", "Si-Df-fp", "Sp-Df-fp-end") if v in config["variants"]]
# The "does it learn?" diagnostic on the source domain (deepfepe/evaluate/diagnose.py) for the DeepF
# variants that evaluation.diagnose.variants names.
DIAGNOSED = paths.diagnosed_variants(config)
FIRST_SEED = int(config["seeds"][0])  # figures show the first run seed
E2E_SHOWN = ["Sp-Df-fp-end"] if "Sp-Df-fp-end" in E2E_VARIANTS else E2E_VARIANTS[:1]


def paper_figures():
    """Fig. 3 comparison, VO trajectories and training curves (when a variant they show is defined)."""
    deepf = [v for v, d in config["variants"].items() if d["pose"] == "deepf"]
    return [P("figure_comparison"), P("figure_vo"), P("figure_curves")] if COMPARED and deepf else []


def keypoint_distribution():
    """Fig. 5 for one end-to-end variant (Sp-Df-fp-end when defined)."""
    return [P("figure_keypoint_distribution", variant=E2E_SHOWN[0])] if E2E_SHOWN else []


def trained_models(wildcards=None):
    """Every trained DeepF checkpoint and its training metrics (the training-curve figure reads their runs)."""
    files = []
    for v, d in config["variants"].items():
        if d["pose"] == "deepf":
            kinds = ("e2e_deepf", "e2e_metrics") if d["end_to_end"] else ("pe_model", "pe_metrics")
            files += [P(k, variant=v, seed=s) for k in kinds for s in seeds_of(v)]
    return files


rule summary:
    input:
        code=code_of("summary"),
        pairs=[P("pairs", variant=v, domain=d, seed=s) for v in VARIANTS for s in seeds_of(v)
               for d in {config["report"]["source_domain"], config["report"]["target_domain"]}],
        metrics=[P("metrics", variant=v, domain=d, seed=s) for v in VARIANTS for d in EVAL_DOMAINS for s in seeds_of(v)],
        # tables.collect reads the VO and correspondence files too
        tables=lambda w: [f for f in table_inputs(w) if f.endswith(".json")],
        diagnose=[P("diagnose", variant=v, domain=config["report"]["source_domain"], seed=s) for v in DIAGNOSED for s in seeds_of(v)],
        # what blocks a claim: each DeepF variant's training summary (deepfepe/report/blockers.py)
        training=[P("e2e_metrics" if config["variants"][v]["end_to_end"] else "pe_metrics", variant=v, seed=s)
                  for v in VARIANTS if config["variants"][v]["pose"] == "deepf" for s in seeds_of(v)],
        tracking=P("mlflow_init"),
    output:
        summary=report(P("summary"), category="Tables", caption="../report/summary.rst"),
        bootstrap=P("bootstrap"),
    params:
        reads=reads("summary"),
    log:
        LOG("summary"),
    benchmark:
        BENCHMARK("summary")
    threads: 1
    shell:
        "deepfepe summary --configfile {CFG} --out {output.summary} --bootstrap {output.bootstrap} > {log} 2>&1"


rule paper_figures:
    input:
        code=code_of("paper_figures"),
        pairs=[P("pairs", variant=v, domain=config["report"]["source_domain"], seed=FIRST_SEED) for v in COMPARED],
        caches=[str(paths.variant_cache(config, v, config["report"]["source_domain"], FIRST_SEED)) for v in COMPARED],
        models=trained_models(),
        vo=[P("vo", variant=v, seed=FIRST_SEED) for v in config["report"]["tables"]["vo"] if v in config["variants"]],
        poses=lambda w: pose_files(config["report"]["source_domain"], "test") + pose_files(config["evaluation"]["vo"]["domain"], "test"),
        images=lambda w: sequence_dirs(config["report"]["source_domain"], "test"),
        tracking=P("mlflow_init"),
    output:
        comparison=report(P("figure_comparison"), category="Figures", subcategory="paper", caption="../report/comparison.rst"),
        vo=report(P("figure_vo"), category="Figures", subcategory="paper", caption="../report/vo_trajectories.rst"),
        curves=report(P("figure_curves"), category="Figures", subcategory="paper", caption="../report/training_curves.rst"),
        data=[P("plot_training", curve=c) for c in paths.TRAINING_CURVES],
    params:
        reads=reads("paper_figures"),
        plots_dir=os.path.dirname(paths.PATTERNS["plot_training"]),
    log:
        LOG("paper_figures"),
    benchmark:
        BENCHMARK("paper_figures")
    threads: 1
    shell:
        "deepfepe paper-figures --configfile {CFG} --threads {threads} --comparison {output.comparison} --vo {output.vo} "
        "--curves {output.curves} --plots-dir {params.plots_dir} > {log} 2>&1"


rule keypoint_distribution:
    input:
        code=code_of("keypoint_distribution"),
        frozen=P("cache", features="superpoint", domain=config["report"]["source_domain"], split="test"),
        tuned=lambda w: P("e2e_cache", variant=w.variant, domain=config["report"]["source_domain"], split="test", seed=FIRST_SEED),
        images=lambda w: sequence_dirs(config["report"]["source_domain"], "test"),
        tracking=P("mlflow_init"),
    output:
        report(P("figure_keypoint_distribution"), category="Figures", subcategory="paper",
               caption="../report/keypoint_distribution.rst"),
    params:
        reads=reads("keypoint_distribution"),
    wildcard_constraints:
        variant="|".join(map(re.escape, E2E_VARIANTS)) or "^$",
    log:
        LOG("keypoint_distribution"),
    benchmark:
        BENCHMARK("keypoint_distribution")
    threads: 1
    shell:
        "deepfepe keypoint-distribution --configfile {CFG} --threads {threads} --variant {wildcards.variant} --out {output} > {log} 2>&1"


rule figures:
    input:
        code=code_of("figures"),
        pairs=lambda w: [P("pairs", variant=v, domain=w.domain, seed=FIRST_SEED) for v in VARIANTS],
        poses=lambda w: pose_files(w.domain, "test"),
        images=lambda w: sequence_dirs(w.domain, "test"),
        tracking=P("mlflow_init"),
    output:
        cdf=report(P("figure_cdf"), category="Figures", subcategory="{domain}", caption="../report/cdf.rst"),
        pair=report(P("figure_pair"), category="Figures", subcategory="{domain}", caption="../report/pair.rst"),
        data=[P("plot_cdf", error=e) for e in paths.CDF_ERRORS],
    params:
        reads=reads("figures"),
        plots_dir=os.path.dirname(paths.PATTERNS["plot_cdf"]),
    log:
        LOG("figures"),
    benchmark:
        BENCHMARK("figures")
    threads: 1
    shell:
        "deepfepe figures --configfile {CFG} --threads {threads} --domain {wildcards.domain} "
        "--cdf {output.cdf} --pair {output.pair} --plots-dir {params.plots_dir} > {log} 2>&1"


def keypoint_figure():
    """The keypoint figure, built when a variant uses SuperPoint features."""
    return [P("figure_keypoints")] if paths.uses_superpoint(config) else []


rule keypoint_figure:
    input:
        code=code_of("keypoint_figure"),
        superpoint=P("superpoint"),
        magicpoint=P("magicpoint"),
        shapes=P("shapes", split="test"),
        poses=lambda w: pose_files(config["report"]["source_domain"], "test"),
        images=lambda w: sequence_dirs(config["report"]["source_domain"], "test"),
        tracking=P("mlflow_init"),
    output:
        report(P("figure_keypoints"), category="Figures", subcategory="keypoints", caption="../report/keypoints.rst"),
    params:
        reads=reads("keypoint_figure"),
    log:
        LOG("keypoint_figure"),
    benchmark:
        BENCHMARK("keypoint_figure")
    threads: 1
    shell:
        "deepfepe keypoint-figure --configfile {CFG} --threads {threads} --superpoint {input.superpoint} "
        "--magicpoint {input.magicpoint} --shapes {input.shapes} --out {output} > {log} 2>&1"


rule tables:
    input:
        table_inputs,
        code=code_of("tables"),
    output:
        tex=report(paths.PATTERNS["tables"], category="Tables", caption="../report/tables.rst"),
        metrics=report(paths.PATTERNS["report_metrics"], category="Tables", caption="../report/metrics.rst"),
    params:
        reads=reads("tables"),
    log:
        LOG("tables"),
    benchmark:
        BENCHMARK("tables")
    threads: 1
    shell:
        "deepfepe tables --configfile {CFG} --out {output.tex} --metrics {output.metrics} > {log} 2>&1"
