# End-to-end fine-tuning of SuperPoint + DeepF from images (variants with `end_to_end: true`),
# then the variant's own correspondence cache, extracted with its fine-tuned SuperPoint.

E2E_VARIANTS = [v for v, d in config["variants"].items() if d["end_to_end"]]


def e2e_inputs(wildcards):
    """The pre-trained SuperPoint, the init variant's DeepF, pe.domain's train / val frames and its
    val-split SuperPoint cache (extracted with that SuperPoint: it scores the starting networks)."""
    v = config["variants"][wildcards.variant]
    return {
        "superpoint": P("superpoint"),
        "init": P("pe_model", variant=v["init"], seed=wildcards.seed),
        "val_cache": P("cache", features="superpoint", domain=PE_DOMAIN, split="val"),
        "poses": pose_files(PE_DOMAIN, "train") + pose_files(PE_DOMAIN, "val"),
        "images": sequence_dirs(PE_DOMAIN, "train") + sequence_dirs(PE_DOMAIN, "val"),
    }


rule e2e_train:
    input:
        unpack(e2e_inputs),
        code=code_of("e2e_train"),
        tracking=P("mlflow_init"),
    output:
        superpoint=P("e2e_superpoint"),
        deepf=P("e2e_deepf"),
        metrics=P("e2e_metrics"),
    params:
        reads=reads("e2e_train"),
        out_dir=lambda w, output: os.path.dirname(output.metrics),
    wildcard_constraints:
        variant="|".join(map(re.escape, E2E_VARIANTS)) or "^$",
    log:
        LOG("e2e_train"),
    benchmark:
        BENCHMARK("e2e_train")
    threads: 1
    priority: PRIORITY("e2e_train")
    shell:
        "deepfepe e2e-train --configfile {CFG} --threads {threads} --variant {wildcards.variant} --seed {wildcards.seed} "
        "--superpoint {input.superpoint} --init {input.init} --val-cache {input.val_cache} --out-dir {params.out_dir} > {log} 2>&1"


rule e2e_cache:
    input:
        code=code_of("e2e_cache"),
        poses=split_pose_files,
        images=split_sequence_dirs,
        model=P("e2e_superpoint"),
        # A run that published its start has the stage's SuperPoint: its cache is then a copy of these.
        base_cache=P("cache", features="superpoint"),
        base_model=P("superpoint"),
        tracking=P("mlflow_init"),
    output:
        P("e2e_cache"),
    params:
        reads=reads("e2e_cache"),
    wildcard_constraints:
        variant="|".join(map(re.escape, E2E_VARIANTS)) or "^$",
    log:
        LOG("e2e_cache"),
    benchmark:
        BENCHMARK("e2e_cache")
    threads: 1
    priority: PRIORITY("e2e_cache")
    shell:
        "deepfepe cache --configfile {CFG} --threads {threads} --features superpoint --variant {wildcards.variant} --seed {wildcards.seed} "
        "--domain {wildcards.domain} --split {wildcards.split} --out {output} --model {input.model} "
        "--reuse-cache {input.base_cache} --reuse-model {input.base_model} > {log} 2>&1"


rule e2e_correspondences:
    input:
        code=code_of("e2e_correspondences"),
        cache=P("e2e_cache", split="test"),
        tracking=P("mlflow_init"),
    output:
        P("e2e_correspondences"),
    params:
        reads=reads("e2e_correspondences"),
    wildcard_constraints:
        variant="|".join(map(re.escape, E2E_VARIANTS)) or "^$",
    log:
        LOG("e2e_correspondences"),
    benchmark:
        BENCHMARK("e2e_correspondences")
    threads: 1
    shell:
        "deepfepe correspondences --configfile {CFG} --threads {threads} --features superpoint --variant {wildcards.variant} --seed {wildcards.seed} "
        "--domain {wildcards.domain} --cache {input.cache} --out {output} > {log} 2>&1"
