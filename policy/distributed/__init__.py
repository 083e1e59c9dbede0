"""cogact-train beyond one process: torchrun + DDP / FSDP, gradient accumulation, resumable checkpoints, LoRA.

    torchrun --nproc-per-node 8 -m policy.train_cli --vla DIR --episodes DATA --output OUT --strategy fsdp
    cogact-train --vla DIR --episodes DATA --output OUT --lora-rank 16          (one GPU: LoRA on the LLM)

(torchrun keeps its workers' logs in a new /tmp/torchelastic_* folder per run unless given `--log-dir DIR`.)

One module per idea:
    launch.py     the process group from torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT;
                  gloo on the CPU, NCCL (+ gloo for CPU tensors) on CUDA); a process outside torchrun is a world of
                  one, with an in-memory store
    sampler.py    the global batch order: a pure function of (seed, step, micro-batch), so the data a rank sees
                  depends on the seed and the world layout only, and the position to resume from is one integer
    wrap.py       DDP or FSDP2 (`fully_shard`: full sharding, bf16 params / reduce where the device has bf16),
                  and gathering the full state dict on rank 0
    activation_checkpointing.py   torch.utils.checkpoint around the LLaMA decoder layers (state-dict keys kept)
    lora.py       LoRA linear layers for the LLaMA projections, merged into plain weights on save
    resume.py     training checkpoints: model + optimizer (torch.distributed.checkpoint, sharded, reshardable),
                  step, sampler position, the losses so far
    engine.py     DistributedRun: policy.train.TrainingRun with the above (what policy.train.train() runs under
                  torchrun or with any of strategy / grad_accum / resume / checkpoint_every / lora_rank)
"""
