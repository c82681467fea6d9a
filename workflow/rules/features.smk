# Feature extraction: synthetic shapes -> MagicPoint -> homography-adaptation labels -> SuperPoint.
# Pulled into the DAG only by variants whose features are `superpoint`.

FE = config["fe"]
HA_DOMAIN = FE["adaptation"]["domain"]
# MagicPoint and SuperPoint take half the cores: a job that needs every core waits until all are
# free at once, and with -c2 one-core jobs kept it waiting for minutes (the FE chain is the
# critical path). Profiles (workflow/profiles/slurm) set threads per rule instead.
try:
    FE_TRAIN_THREADS = max(1, workflow.cores // 2)
except WorkflowError:  # no --cores: a cluster executor, whose profile sets threads per rule
    FE_TRAIN_THREADS = 1


rule shapes:
    input:
        code=code_of("shapes"),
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
    priority: PRIORITY("shapes")
    shell:
        "deepfepe shapes --configfile {CFG} --threads {threads} --split {wildcards.split} --out {output} > {log} 2>&1"


rule magicpoint:
    input:
        code=code_of("magicpoint"),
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
    threads: FE_TRAIN_THREADS
    priority: PRIORITY("magicpoint")
    shell:
        "deepfepe magicpoint --configfile {CFG} --threads {threads} --train {input.train} --val {input.val} "
        "--out-dir {params.out_dir} > {log} 2>&1"


rule ha_labels:
    input:
        code=code_of("ha_labels"),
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
    priority: PRIORITY("ha_labels")
    shell:
        "deepfepe ha-labels --configfile {CFG} --threads {threads} --domain {wildcards.domain} --split {wildcards.split} "
        "--model {input.model} --out {output} > {log} 2>&1"


rule superpoint:
    input:
        code=code_of("superpoint"),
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
    threads: FE_TRAIN_THREADS
    priority: PRIORITY("superpoint")
    shell:
        "deepfepe superpoint --configfile {CFG} --threads {threads} --train {input.train} --val {input.val} "
        "--init {input.init} --out-dir {params.out_dir} > {log} 2>&1"
