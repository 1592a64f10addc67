# Multi-GPU DDP on one machine: accelerate launch --config_file configs/accelerate/ddp.yaml -m rosa.train ARGS
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 8          # one per GPU
machine_rank: 0
mixed_precision: bf16
gpu_ids: all
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
