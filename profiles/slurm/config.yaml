# A SLURM cluster through Snakemake's executor plugin (snakemake-executor-plugin-slurm):
#   snakemake --workflow-profile profiles/slurm --config profile=paper -- reports/all
# Each job asks for what its rule declares (threads, and the gpu / mem_mb / runtime /
# cpus_per_gpu resources of config.yaml's profiles.paper.resources); set the placeholders below
# to your site's partition and account. The jobs run the Python of the environment Snakemake
# runs in (a .venv on the shared file system); add --software-deployment-method conda to run
# every stage in the conda environment envs/socialnav.yaml instead (install torch with CUDA
# there for the GPU nodes: see that file).
executor: slurm
jobs: 50                          # jobs queued or running at once
cores: 1024                       # caps one job's threads only (Snakemake scales a rule's threads down
                                  # to --cores, snakemake#2821): high enough to cap nothing
latency-wait: 60                  # shared file systems show outputs late
retries: 1                        # a job killed at its time limit is tried once more
# slurm-status-command: squeue   # a site without job accounting (no slurmdbd); needs MinJobAge >= 120 s
default-resources:
  slurm_partition: "<cpu-partition>"
  slurm_account: "<account>"
  mem_mb: 8000
  runtime: 60
set-resources:                    # the GPU rules run on the GPU partition
  align: {slurm_partition: "<gpu-partition>"}
  sft: {slurm_partition: "<gpu-partition>"}
  rft: {slurm_partition: "<gpu-partition>"}
  moeft: {slurm_partition: "<gpu-partition>"}
  evaluate_moe: {slurm_partition: "<gpu-partition>"}
  evaluate_sft: {slurm_partition: "<gpu-partition>"}
  evaluate_align: {slurm_partition: "<gpu-partition>"}
  evaluate_blank: {slurm_partition: "<gpu-partition>"}
