# Snakemake's workflow profile, read on every run from this checkout: an interrupted run (Ctrl-C,
# a killed terminal, a node lost) leaves incomplete outputs that the next run redoes by itself.
# Each stage writes to a temporary name and renames at the end, so what a run finds finished is.
rerun-incomplete: true
# Snakemake's default rate limit (100/1s) re-runs its job selection every second while jobs wait
# for a core, stat-ing every input of every waiting job (each lists its code files): about 7 % of
# a core during a default run. 100 jobs per 5 s never binds on a workstation and wakes it every
# 5 s; a finished job still wakes it at once (40 two-second jobs on 2 cores: 6.8 s of Snakemake
# CPU with 100/1s, 5.1 s with this).
max-jobs-per-timespan: 100/5s
