# Snakemake's workflow profile, read on every run from this checkout: an interrupted run (Ctrl-C,
# a killed terminal, a node lost) leaves incomplete outputs that the next run redoes by itself.
# Each stage writes to a temporary name and renames at the end, so what a run finds finished is.
rerun-incomplete: true
# Snakemake's default rate limit (100/1s) re-runs its job selection every second while jobs wait
# for a core, stat-ing every input of every waiting job (each lists its code files). 100 jobs per
# 5 s never binds on a workstation; a finished job still wakes the scheduler at once. Each such pass
# also starts one more timer, so without deepfepe/scheduler_timer.py (which the Snakefile applies:
# one pending timer) the passes pile up, one chain of them per finished job.
max-jobs-per-timespan: 100/5s
