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
# Short CPU jobs travel together: one Slurm job per group instead of one per job, since each Slurm
# job costs a queue wait and a Snakemake start-up. All renders form one group job, and so do the
# reporting jobs at the end of the DAG (VO, correspondence statistics, figures, tables, summary).
# A group job asks for at most `cores` CPUs (also the cap on any job's threads) and runs its jobs
# in layers inside them; its memory is the sum over one layer.
cores: 8
groups:
  render: render
  vo: report
  correspondences: report
  e2e_correspondences: report
  figures: report
  keypoint_figure: report
  keypoint_distribution: report
  paper_figures: report
  summary: report
  tables: report
group-components:
  render: 1000
  report: 1000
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
  render:
    mem_mb: 2000
    runtime: 60
