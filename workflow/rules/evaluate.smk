# Pose evaluation of every variant on every evaluation domain, and visual odometry.


rule evaluate:
    input:
        variant_cache,
    output:
        pairs=P("pairs"),
        metrics=P("metrics"),
    params:
        variant=lambda w: config["variants"][w.variant],
        estimators=config["estimators"],
        evaluation={k: v for k, v in config["evaluation"].items() if k not in ("vo", "epipolar_thresholds_px", "domains")},
    log:
        f"{LOGS}/evaluate/{{variant}}/{{domain}}.log",
    benchmark:
        f"{BENCH}/evaluate/{{variant}}/{{domain}}.tsv"
    threads: 1
    shell:
        "deepfepe evaluate --configfile {CFG} --threads {threads} --variant {wildcards.variant} "
        "--domain {wildcards.domain} --cache {input} --pairs {output.pairs} --metrics {output.metrics} > {log} 2>&1"


rule vo:
    input:
        pairs=lambda w: P("pairs", variant=w.variant, domain=config["evaluation"]["vo"]["domain"]),
        poses=pose_files(config["evaluation"]["vo"]["domain"], "test"),
    output:
        P("vo"),
    params:
        vo=config["evaluation"]["vo"],
    log:
        f"{LOGS}/vo/{{variant}}.log",
    benchmark:
        f"{BENCH}/vo/{{variant}}.tsv"
    threads: 1
    shell:
        "deepfepe vo --configfile {CFG} --threads {threads} --pairs {input.pairs} --out {output} > {log} 2>&1"
