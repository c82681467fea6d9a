# Correspondence cache (HDF5) per (features, domain, split), and its quality (Table VII).


rule cache:
    input:
        split_pose_files,
    output:
        P("cache"),
    params:
        features=lambda w: config["features"][w.features],
        sequences=lambda w: config["domains"][w.domain]["splits"][w.split],
    log:
        f"{LOGS}/cache/{{features}}/{{domain}}/{{split}}.log",
    benchmark:
        f"{BENCH}/cache/{{features}}/{{domain}}/{{split}}.tsv"
    threads: 1
    shell:
        "deepfepe cache --configfile {CFG} --threads {threads} --features {wildcards.features} "
        "--domain {wildcards.domain} --split {wildcards.split} --out {output} > {log} 2>&1"


rule correspondences:
    input:
        P("cache", split="test"),
    output:
        P("correspondences"),
    params:
        thresholds=config["evaluation"]["epipolar_thresholds_px"],
    log:
        f"{LOGS}/correspondences/{{features}}/{{domain}}.log",
    benchmark:
        f"{BENCH}/correspondences/{{features}}/{{domain}}.tsv"
    threads: 1
    shell:
        "deepfepe correspondences --configfile {CFG} --threads {threads} --cache {input} --out {output} > {log} 2>&1"
