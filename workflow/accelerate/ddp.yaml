# One process per GPU, plain DistributedDataParallel (accelerate launch; torchrun underneath).
# The rule passes --num_processes (its gpu resource) and --num_machines 1. Precision is the
# trainers' own (bf16 autocast over fp32 weights, train/trainer.py: precision_kwargs), so no
# mixed_precision here.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
machine_rank: 0
mixed_precision: 'no'
gpu_ids: all
rdzv_backend: static
same_network: true
main_training_function: main
use_cpu: false
