# Snakemake's workflow profile, read on every run from this checkout: an interrupted run (Ctrl-C,
# a killed terminal, a node lost) leaves incomplete outputs that the next run redoes by itself.
# Each stage writes to a temporary name and renames at the end, so what a run finds finished is.
rerun-incomplete: true
