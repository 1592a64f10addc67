# Two CPU processes with gloo (what the DDP test runs through torchrun):
#   accelerate launch --config_file configs/accelerate/cpu2.yaml -m rosa.train ARGS
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_CPU
num_machines: 1
num_processes: 2
machine_rank: 0
mixed_precision: 'no'
use_cpu: true
