# Rendered driving data in KITTI layout (one job per sequence), and the tracking store.


rule mlflow_init:
    input:
        code=code_of("mlflow_init"),
    output:
        P("mlflow_init"),
    log:
        LOG("mlflow_init"),
    benchmark:
        BENCHMARK("mlflow_init")
    threads: 1
    shell:
        "deepfepe mlflow-init --configfile {CFG} --out {output} > {log} 2>&1"


rule render:
    input:
        code=code_of("render"),
        tracking=P("mlflow_init"),
    output:
        seq=directory(P("scene_seq")),
        poses=P("scene_poses"),
    params:
        reads=reads("render"),
    log:
        LOG("render"),
    benchmark:
        BENCHMARK("render")
    threads: 1
    priority: PRIORITY("render")
    shell:
        "deepfepe render --configfile {CFG} --threads {threads} --domain {wildcards.domain} "
        "--sequence {wildcards.seq} > {log} 2>&1"
