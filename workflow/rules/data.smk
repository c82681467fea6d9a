# Rendered driving data in KITTI layout (one job per sequence).


rule render:
    output:
        seq=directory(P("scene_seq")),
        poses=P("scene_poses"),
    params:
        render=lambda w: domain_params(w.domain)["render"],
        trajectory=lambda w: domain_params(w.domain).get("trajectory_files", {}).get(w.seq, ""),
    log:
        f"{LOGS}/render/{{domain}}/{{seq}}.log",
    benchmark:
        f"{BENCH}/render/{{domain}}/{{seq}}.tsv"
    threads: 1
    shell:
        "deepfepe render --configfile {CFG} --threads {threads} --domain {wildcards.domain} "
        "--sequence {wildcards.seq} > {log} 2>&1"
