# Correspondence cache (HDF5) per (features, domain, split), and its quality (Table VII).


rule cache:
    input:
        code=code_of("cache"),
        poses=split_pose_files,
        images=split_sequence_dirs,
        model=lambda w: [P("superpoint")] if w.features == "superpoint" else [],
        tracking=P("mlflow_init"),
    output:
        P("cache"),
    params:
        reads=reads("cache"),
        model_flag=lambda w, input: f"--model {input.model}" if input.model else "",
    log:
        LOG("cache"),
    benchmark:
        BENCHMARK("cache")
    threads: 1
    priority: PRIORITY("cache")
    shell:
        "deepfepe cache --configfile {CFG} --threads {threads} --features {wildcards.features} "
        "--domain {wildcards.domain} --split {wildcards.split} --out {output} "
        "{params.model_flag} > {log} 2>&1"


rule correspondences:
    input:
        code=code_of("correspondences"),
        cache=P("cache", split="test"),
        tracking=P("mlflow_init"),
    output:
        P("correspondences"),
    params:
        reads=reads("correspondences"),
    log:
        LOG("correspondences"),
    benchmark:
        BENCHMARK("correspondences")
    threads: 1
    shell:
        "deepfepe correspondences --configfile {CFG} --threads {threads} --features {wildcards.features} "
        "--domain {wildcards.domain} --cache {input.cache} --out {output} > {log} 2>&1"
