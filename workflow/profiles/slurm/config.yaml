# Snakemake on a Slurm cluster (snakemake-executor-plugin-slurm):
#   snakemake --profile workflow/profiles/slurm reports/tables.tex [--configfile workflow/params/paper.yaml]
# Per-rule threads and resources live here, not in the rules. mem_mb in MB, runtime in minutes.
# Sized for the paper profile on one GPU per training job; the default profile's largest job peaks
# at 1.4 GB and its training jobs run for minutes (reports/benchmarks.md).
# Site settings to edit: slurm_partition (and slurm_account, or keep slurm-no-account).
executor: slurm
jobs: 100
latency-wait: 60            # shared file systems show new files late
rerun-incomplete: true
retries: 1                  # a job killed by a node failure resumes from its checkpoint
slurm-no-account: true
slurm-init-seconds-before-status-checks: 20
default-resources:
  slurm_partition: "main"
  mem_mb: 4000
  runtime: 60
# No job groups: with snakemake-executor-plugin-slurm 2.8 a group job asks for the CPUs of its
# jobs side by side but runs them one after another (plugin issue #469), and `cores`, which would
# cap a group's request, also caps every job's threads. Where a site wants short jobs batched,
# add e.g. `groups: {render: render}` and `group-components: {render: 64}` here.
set-threads:
  render: 2
  shapes: 2
  magicpoint: 8
  ha_labels: 4
  superpoint: 8
  cache: 4
  pe_train: 4
  e2e_train: 8
  e2e_cache: 4
  evaluate: 4
set-resources:
  magicpoint:
    mem_mb: 16000
    runtime: 720
    gpu: 1
  ha_labels:
    mem_mb: 16000
    runtime: 240
    gpu: 1
  superpoint:
    mem_mb: 16000
    runtime: 720
    gpu: 1
  pe_train:
    mem_mb: 16000
    runtime: 480
    gpu: 1
  e2e_train:
    mem_mb: 24000
    runtime: 720
    gpu: 1
  cache:
    mem_mb: 8000
    runtime: 120
  e2e_cache:
    mem_mb: 8000
    runtime: 120
  evaluate:
    mem_mb: 8000
    runtime: 120
