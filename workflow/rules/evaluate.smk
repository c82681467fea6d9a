# Pose evaluation of every variant on every evaluation domain, and visual odometry.


rule evaluate:
    input:
        unpack(reuse_inputs("evaluate")),
        code=code_of("evaluate"),
        cache=variant_cache,
        model=variant_model,
        tracking=P("mlflow_init"),
    output:
        pairs=P("pairs"),
        metrics=P("metrics"),
    params:
        reads=reads("evaluate"),
        model_flag=lambda w, input: f"--model {input.model}" if input.model else "",
        reuse=lambda w, input: reuse_flags(input),
    log:
        LOG("evaluate"),
    benchmark:
        BENCHMARK("evaluate")
    threads: 1
    priority: PRIORITY("evaluate")
    shell:
        "deepfepe evaluate --configfile {CFG} --threads {threads} --variant {wildcards.variant} --seed {wildcards.seed} "
        "--domain {wildcards.domain} --cache {input.cache} --pairs {output.pairs} --metrics {output.metrics} "
        "{params.model_flag} {params.reuse} > {log} 2>&1"


rule diagnose:
    input:
        unpack(reuse_inputs("diagnose")),
        unpack(ransac_inputs),
        code=code_of("diagnose"),
        cache=variant_cache,
        model=variant_model,
        tracking=P("mlflow_init"),
    output:
        P("diagnose"),
    params:
        reads=reads("diagnose"),
        reuse=lambda w, input: reuse_flags(input),
    log:
        LOG("diagnose"),
    benchmark:
        BENCHMARK("diagnose")
    threads: 1
    priority: PRIORITY("diagnose")
    shell:
        "deepfepe diagnose --configfile {CFG} --threads {threads} --variant {wildcards.variant} --seed {wildcards.seed} "
        "--domain {wildcards.domain} --cache {input.cache} --model {input.model} --out {output} {params.reuse} > {log} 2>&1"


rule vo:
    input:
        code=code_of("vo"),
        pairs=lambda w: P("pairs", variant=w.variant, domain=config["evaluation"]["vo"]["domain"], seed=w.seed),
        poses=pose_files(config["evaluation"]["vo"]["domain"], "test"),
        tracking=P("mlflow_init"),
    output:
        P("vo"),
    params:
        reads=reads("vo"),
    log:
        LOG("vo"),
    benchmark:
        BENCHMARK("vo")
    threads: 1
    shell:
        "deepfepe vo --configfile {CFG} --threads {threads} --variant {wildcards.variant} --seed {wildcards.seed} --pairs {input.pairs} "
        "--out {output} > {log} 2>&1"
