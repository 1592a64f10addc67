# FSDP (full sharding) for the 7B `paper` preset on 8 GPUs:
#   accelerate launch --config_file configs/accelerate/fsdp.yaml -m rosa.train --preset paper ARGS
# Wraps each transformer decoder layer (Qwen2) and CLIP encoder layer in its own FSDP unit; checkpoints are
# gathered into one full state dict on rank 0 (Accelerator.get_state_dict), resumable state is sharded.
compute_environment: LOCAL_MACHINE
distributed_type: FSDP
num_machines: 1
num_processes: 8
machine_rank: 0
mixed_precision: bf16
fsdp_config:
  fsdp_version: 1
  fsdp_sharding_strategy: FULL_SHARD
  fsdp_auto_wrap_policy: TRANSFORMER_BASED_WRAP
  fsdp_transformer_layer_cls_to_wrap: Qwen2DecoderLayer,CLIPEncoderLayer
  fsdp_backward_prefetch: BACKWARD_PRE
  fsdp_state_dict_type: SHARDED_STATE_DICT
  fsdp_use_orig_params: true        # needed with frozen parts / LoRA and for per-parameter weight decay groups
  fsdp_offload_params: false
  fsdp_sync_module_states: true
  fsdp_cpu_ram_efficient_loading: true
  fsdp_activation_checkpointing: false
use_cpu: false
