# The paper's tables from the metrics files.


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
    return sorted(set(files))


rule tables:
    input:
        table_inputs,
    output:
        tex=paths.PATTERNS["tables"],
        metrics=paths.PATTERNS["report_metrics"],
    params:
        report=config["report"],
        profile=config["profile"],
        seeds=config["seeds"],
    log:
        f"{LOGS}/tables.log",
    benchmark:
        f"{BENCH}/tables.tsv"
    threads: 1
    shell:
        "deepfepe tables --configfile {CFG} --out {output.tex} --metrics {output.metrics} > {log} 2>&1"
