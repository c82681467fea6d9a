# Feature extraction: synthetic shapes -> MagicPoint -> homography-adaptation labels -> SuperPoint.
# Pulled into the DAG only by variants whose features are `superpoint`.

FE = config["fe"]
HA_DOMAIN = FE["adaptation"]["domain"]


rule shapes:
    input:
        tracking=P("mlflow_init"),
    output:
        P("shapes"),
    params:
        reads=reads("shapes"),
    log:
        LOG("shapes"),
    benchmark:
        BENCHMARK("shapes")
    threads: 1
    shell:
        "deepfepe shapes --configfile {CFG} --threads {threads} --split {wildcards.split} --out {output} > {log} 2>&1"


rule magicpoint:
    input:
        train=P("shapes", split="train"),
        val=P("shapes", split="val"),
        tracking=P("mlflow_init"),
    output:
        model=P("magicpoint"),
        metrics=P("magicpoint_metrics"),
    params:
        reads=reads("magicpoint"),
        out_dir=lambda w, output: os.path.dirname(output.model),
    log:
        LOG("magicpoint"),
    benchmark:
        BENCHMARK("magicpoint")
    threads: 2
    shell:
        "deepfepe magicpoint --configfile {CFG} --threads {threads} --train {input.train} --val {input.val} "
        "--out-dir {params.out_dir} > {log} 2>&1"


rule ha_labels:
    input:
        model=P("magicpoint"),
        poses=split_pose_files,
        images=split_sequence_dirs,
        tracking=P("mlflow_init"),
    output:
        P("ha_labels"),
    params:
        reads=reads("ha_labels"),
    log:
        LOG("ha_labels"),
    benchmark:
        BENCHMARK("ha_labels")
    threads: 1
    shell:
        "deepfepe ha-labels --configfile {CFG} --threads {threads} --domain {wildcards.domain} --split {wildcards.split} "
        "--model {input.model} --out {output} > {log} 2>&1"


rule superpoint:
    input:
        init=P("magicpoint"),
        train=P("ha_labels", domain=HA_DOMAIN, split="train"),
        val=[P("ha_labels", domain=HA_DOMAIN, split=s) for s in FE["adaptation"]["splits"] if s == "val"],
        tracking=P("mlflow_init"),
    output:
        model=P("superpoint"),
        metrics=P("superpoint_metrics"),
    params:
        reads=reads("superpoint"),
        out_dir=lambda w, output: os.path.dirname(output.model),
    log:
        LOG("superpoint"),
    benchmark:
        BENCHMARK("superpoint")
    threads: 2
    shell:
        "deepfepe superpoint --configfile {CFG} --threads {threads} --train {input.train} --val {input.val} "
        "--init {input.init} --out-dir {params.out_dir} > {log} 2>&1"
