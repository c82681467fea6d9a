# Pose estimation: DeepF trained from the correspondence cache (variants whose pose is `deepf`).

PE_DOMAIN = config["pe"]["domain"]
DEEPF_VARIANTS = [v for v, d in config["variants"].items() if d["pose"] == "deepf" and not d["end_to_end"]]


def pe_inputs(wildcards):
    """Train / val caches of the variant's features on pe.domain, and the init checkpoint if any."""
    v = config["variants"][wildcards.variant]
    files = {s: P("cache", features=v["features"], domain=PE_DOMAIN, split=s) for s in ("train", "val")}
    if v["init"] != "none":
        files["init"] = P("pe_model", variant=v["init"], seed=wildcards.seed)  # the same run seed
    return files


rule pe_train:
    input:
        unpack(pe_inputs),
        code=code_of("pe_train"),
        tracking=P("mlflow_init"),
    output:
        model=P("pe_model"),
        metrics=P("pe_metrics"),
    params:
        reads=reads("pe_train"),
        out_dir=lambda w, output: os.path.dirname(output.model),
        init_flag=lambda w, input: f"--init {input.init}" if "init" in input.keys() else "",
    wildcard_constraints:
        variant="|".join(map(re.escape, DEEPF_VARIANTS)) or "^$",
    log:
        LOG("pe_train"),
    benchmark:
        BENCHMARK("pe_train")
    threads: 1
    priority: PRIORITY("pe_train")
    shell:
        "deepfepe pe-train --configfile {CFG} --threads {threads} --variant {wildcards.variant} --seed {wildcards.seed} --train {input.train} "
        "--val {input.val} {params.init_flag} --out-dir {params.out_dir} > {log} 2>&1"
