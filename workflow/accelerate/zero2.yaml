# One process per GPU with DeepSpeed ZeRO stage 2 (optimizer state and gradients sharded across
# the GPUs, weights replicated), as LLaVA and MoE-LLaVA train (their scripts/zero2.json):
# no offload, overlap of communication, contiguous gradients. Needs `deepspeed` installed in the
# cluster environment (pip install deepspeed); the rule passes --num_processes (its gpu
# resource) and --num_machines 1. Gradient clipping and accumulation are left to the Trainer's
# arguments (accelerate's "auto"), precision to the trainers (bf16 autocast over fp32 weights).
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  zero_stage: 2
  offload_optimizer_device: none
  offload_param_device: none
  zero3_init_flag: false
num_machines: 1
machine_rank: 0
mixed_precision: 'no'
rdzv_backend: static
same_network: true
main_training_function: main
use_cpu: false
