# DeepSpeed ZeRO-3 for the 7B `paper` preset on 8 GPUs (needs `pip install deepspeed`):
#   accelerate launch --config_file configs/accelerate/zero3.yaml -m rosa.train --preset paper ARGS
# Under DeepSpeed the engine does the optimizer step inside backward: use --grad-accum 1 (rosa train refuses
# more) and set clipping here (the paper-default 1.0).
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
num_machines: 1
num_processes: 8
machine_rank: 0
mixed_precision: bf16
deepspeed_config:
  zero_stage: 3
  gradient_accumulation_steps: 1
  gradient_clipping: 1.0
  offload_optimizer_device: none
  offload_param_device: none
  zero3_init_flag: false
  zero3_save_16bit_model: true      # final/ gets a consolidated state dict
use_cpu: false
