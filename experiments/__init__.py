"""The experiments whose numbers are in `results/` (results/README.md says which wrote what).

Each script's docstring gives its command, run from the repository root as
`python -m experiments.NAME`; the timing scripts are in `benchmarks/`.
"""
