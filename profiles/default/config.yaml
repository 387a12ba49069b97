# The laptop (Snakemake reads profiles/default on its own): local jobs, 2 cores, the environment
# that runs Snakemake (make builds .venv). A cluster run names its own: --workflow-profile
# profiles/slurm.
cores: 2
