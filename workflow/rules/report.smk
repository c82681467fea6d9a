# The paper's tables and the figures, from the metrics and per-pair files.


def table_inputs(wildcards):
    """Every metrics file the tables read (deepfepe.report.tables.collect reads the same)."""
    t = config["report"]["tables"]
    listed = set().union(*map(set, t.values()))
    files = []
    for v in VARIANTS:
        if v not in listed:
            continue
        files += [P("metrics", variant=v, domain=d) for d in EVAL_DOMAINS]
        if v in t["vo"]:
            files.append(P("vo", variant=v))
        if v in t["correspondences"]:
            files.append(P("correspondences", features=paths.features_of(config, v), domain=config["report"]["source_domain"]))
    # The main target also builds the figures (Snakemake report, DVC plots).
    files += [P(k, domain=d) for k in ("figure_cdf", "figure_pair") for d in EVAL_DOMAINS]
    files += keypoint_figure()
    return sorted(set(files)) + [P("mlflow_init")]


rule figures:
    input:
        pairs=lambda w: [P("pairs", variant=v, domain=w.domain) for v in VARIANTS],
        poses=lambda w: pose_files(w.domain, "test"),
        images=lambda w: sequence_dirs(w.domain, "test"),
        tracking=P("mlflow_init"),
    output:
        cdf=report(P("figure_cdf"), category="Figures", subcategory="{domain}", caption="../report/cdf.rst"),
        pair=report(P("figure_pair"), category="Figures", subcategory="{domain}", caption="../report/pair.rst"),
    params:
        reads=reads("figures"),
    log:
        LOG("figures"),
    benchmark:
        BENCHMARK("figures")
    threads: 1
    shell:
        "deepfepe figures --configfile {CFG} --threads {threads} --domain {wildcards.domain} "
        "--cdf {output.cdf} --pair {output.pair} > {log} 2>&1"


def keypoint_figure():
    """The keypoint figure, built when a variant uses SuperPoint features."""
    return [P("figure_keypoints")] if paths.uses_superpoint(config) else []


rule keypoint_figure:
    input:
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
