# deepfepe: the DeepFEPE ablation pipeline. The one source of truth for the DAG.
#   snakemake -c2 reports/tables.tex                                      (default profile)
#   snakemake -c2 reports/tables.tex --configfile workflow/params/ci.yaml (minutes)
# Rules live in workflow/rules/*.smk, grouped by stage; each calls one `deepfepe <stage>` command.

configfile: "params.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/data.smk"
include: "workflow/rules/features.smk"
include: "workflow/rules/correspondences.smk"
include: "workflow/rules/pose.smk"
include: "workflow/rules/end_to_end.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/report.smk"


rule all:
    input:
        "reports/tables.tex",
        "reports/metrics.json",
        expand(P("figure_cdf"), domain=EVAL_DOMAINS),
        expand(P("figure_pair"), domain=EVAL_DOMAINS),
        keypoint_figure(),
        P("summary"),
        paper_figures(),
        keypoint_distribution(),
    default_target: True


onstart:
    start_pipeline_run()


onsuccess:
    end_pipeline_run(True)
    write_benchmarks_report()
    record_in_dvc()
    print_mlflow_hint()


onerror:
    end_pipeline_run(False)
