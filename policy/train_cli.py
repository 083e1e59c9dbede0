"""`cogact-train`: fine-tune the CogACT action module (or the full model) on recorded episodes.

    cogact-train --episodes data/pick_place --output runs/pick_place --model-type DiT-B --steps 2000
    cogact-train --episodes data/pick_place --output runs/ft --vla /models/CogACT-Base [--full-finetune]
    cogact-train --episodes data/demos --output runs/small --small-model new --image-size 96 --steps 20000

--small-model trains policy/small_backbone.py's SmallPolicy end to end (backbone and DiT; --freeze-backbone for the
DiT alone) from the episodes' images: `new` starts from a seeded random initialisation, a FILE from that model. The
frames are decoded and resized once into a uint8 cache (policy/frame_cache.py), the steps run in bf16 autocast
where the CPU has AMX / AVX512-BF16 (--precision auto, else fp32; policy/cpu_precision.py). The trained model is
OUTPUT/model/small_policy.pt (what `--policy small-model:FILE` loads), the loss curve OUTPUT/loss_curve.png.

Episodes: a folder of episode_XXXX.npz (policy/episodes.py), or several (`--episodes A B`: one dataset, one set of
statistics, e.g. the demonstrations of two arms). Without --vla every episode must carry precomputed
`cognition` features; with --vla the model computes them from the episodes' images.

Or a local LeRobotDataset v3.0 (`--dataset PATH`, whoever wrote it): its actions become CogACT's 7-D action by a
declared mapping (--action-map, policy/lerobot_format/action_map.py; default: a 7-wide `action` column as xyz, rpy,
gripper), its camera (--image-key, default: the first video / image feature) the images. Mapping and key are
checked against meta/info.json first, then each episode's values (NaN, the gripper's range), each error naming
the column; the episodes are then written once as episode files under OUTPUT/lerobot_episodes/ (reused while the
dataset and the mapping stay the same) and trained on as --episodes would:

    cogact-train --dataset ~/lerobot/pick --action-map "ee[0:3]=xyz,ee[3:6]=axis_angle,grip[0]=gripper@1:0" \
                 --image-key observation.images.top --output runs/pick --small-model new --image-size 96
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import NoReturn

from policy.distributed import launch
from policy.distributed.launch import RankFailure
from policy.small_backbone import SmallPolicyConfig, build_small_policy, load_small_policy
from policy.train import TrainConfig, train


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-train", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--episodes", type=Path, nargs="+", metavar="DIR",
                     help="folder(s) of episode_XXXX.npz (several folders are one dataset, in the order given)")
    src.add_argument("--dataset", type=Path, default=None, metavar="PATH",
                     help="a local LeRobotDataset v3.0 folder (meta/info.json, data/, videos/)")
    p.add_argument("--action-map", default=None, metavar="SPEC|FILE.yaml",
                   help="with --dataset: which columns give xyz, the rotation and the gripper, e.g. "
                        "action[0:3]=xyz,action[3:6]=rpy,action[6]=gripper (the default) or a YAML file")
    p.add_argument("--image-key", default=None, metavar="KEY",
                   help="with --dataset: the camera feature (default: the first video / image feature)")
    p.add_argument("--output", type=Path, required=True, help="output folder (checkpoint, statistics, config)")
    p.add_argument("--dataset-name", default="custom_finetuning", help="unnorm_key written to the statistics")
    p.add_argument("--model-type", default="DiT-B", help="DiT-S, DiT-B, DiT-L, or a name with --hidden/--depth/--heads")
    p.add_argument("--hidden", type=int, default=None, help="custom hidden size")
    p.add_argument("--depth", type=int, default=None, help="custom number of blocks")
    p.add_argument("--heads", type=int, default=None, help="custom number of attention heads")
    p.add_argument("--init", type=Path, default=None, help="start from this released-layout checkpoint's action_model")
    p.add_argument("--vla", type=Path, default=None, help="full CogACT checkpoint directory (computes cognition)")
    p.add_argument("--tokenizer", type=Path, default=None, help="tokenizer directory for --vla, if not inside it")
    p.add_argument("--vision-weights", type=Path, default=None,
                   help="--vla without vision_backbone weights: a local state dict of the vision towers")
    p.add_argument("--full-finetune", action="store_true", help="with --vla: train the backbone too")
    p.add_argument("--small-model", default=None, metavar="FILE|new",
                   help="train the small CPU model end to end: `new` (seeded random init) or a small_policy.pt")
    p.add_argument("--image-size", type=int, default=None,
                   help="with --small-model new: the model's input size in pixels (default 128)")
    p.add_argument("--augment-shift", type=int, default=0, metavar="PX",
                   help="with --small-model: shift each training frame by up to PX pixels (edges replicated)")
    p.add_argument("--weights-dtype", default="float32", choices=["float32", "bfloat16"],
                   help="with --small-model: the saved model's weights (bfloat16: half the file, loaded as float32)")
    p.add_argument("--freeze-backbone", action="store_true", help="with --small-model: train the DiT alone")
    p.add_argument("--film-words", type=int, default=None, metavar="N",
                   help="with --small-model new: instruction FiLM of the CNN over the first N words (0: off; default "
                        "12; policy/small_backbone.py)")
    p.add_argument("--no-keypoints", action="store_true",
                   help="with --small-model new: no spatial-softmax keypoints on the cognition token")
    p.add_argument("--aux-chunk-weight", type=float, default=0.0, metavar="W",
                   help="add W x MSE of a linear chunk regression from the cognition feature (training only; "
                        "policy/train.py TrainConfig.aux_chunk_weight)")
    p.add_argument("--precision", default="auto", choices=["auto", "bf16", "fp32"],
                   help="auto: bf16 autocast where the CPU has AMX / AVX512-BF16, else fp32")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: every usable CPU)")
    p.add_argument("--max-cache-mb", type=int, default=512,
                   help="frame cache in memory up to this size, else a memory-mapped file in OUTPUT")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines instead)")
    p.add_argument("--statistics", type=Path, default=None, help="reuse this dataset_statistics.json")
    p.add_argument("--unnorm-key", default=None, help="dataset in --statistics to normalize with")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=2e-5, help="AdamW learning rate (paper: 2e-5, constant)")
    p.add_argument("--lr-schedule", default="constant", choices=["constant", "cosine"],
                   help="cosine: linear warm-up over --warmup-steps, then a cosine decay to 0 at the last step "
                        "(policy/train_schedule.py)")
    p.add_argument("--warmup-steps", type=int, default=0, help="with --lr-schedule cosine: linear warm-up steps")
    p.add_argument("--ema", type=float, default=0.0, metavar="DECAY",
                   help="save the exponential moving average of the weights with this decay (e.g. 0.999; 0: off)")
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--repeats", type=int, default=4, help="repeated diffusion steps per example")
    p.add_argument("--max-grad-norm", type=float, default=1.0)
    p.add_argument("--save-every", type=int, default=0, help="also write intermediate checkpoints every N steps")
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    # distributed / parameter-efficient training (policy/distributed/; README "Fine-tuning on GPUs")
    g = p.add_argument_group("distributed training (torchrun) and LoRA")
    g.add_argument("--strategy", default=None, choices=["auto", "ddp", "fsdp"],
                   help="DDP or FSDP (full sharding); auto: DDP for the small model, FSDP for --vla. Default: auto "
                        "under torchrun, else the single-process loop")
    g.add_argument("--grad-accum", type=int, default=1, metavar="N",
                   help="accumulate N micro-batches per optimizer step (global batch = batch size x processes x N)")
    g.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="continue from a training checkpoint: a run's output folder (its newest) or OUTPUT/resume/step-N")
    g.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="write a resumable checkpoint (model, optimizer, data position) every N steps and at the end")
    g.add_argument("--lora-rank", type=int, default=0, metavar="R",
                   help="with --vla: LoRA adapters of rank R on the LLM (LLM, vision, projector frozen; DiT trained); "
                        "the saved model has them merged")
    g.add_argument("--lora-alpha", type=float, default=None, help="LoRA scale alpha / R (default alpha = R)")
    g.add_argument("--freeze", nargs="+", default=None, metavar="PART",
                   choices=["vision_backbone", "projector", "llm_backbone", "none"],
                   help="with --vla --full-finetune on the distributed engine: parts kept frozen (default: "
                        "vision_backbone, as the reference; `none` trains everything)")
    return p


def _small_model(args: argparse.Namespace):
    if args.vla is not None:
        raise ValueError("--small-model and --vla are two different models: pass one")
    if args.small_model == "new":
        size = 128 if args.image_size is None else args.image_size
        if not 16 <= size <= 512 or size % 16:
            raise ValueError(f"--image-size {size}: must be a multiple of 16 in 16 .. 512 (the CNN halves it 4 times)")
        arch: dict = {"image_size": size, "keypoints": not args.no_keypoints}
        if args.film_words is not None:
            if not 0 <= args.film_words <= 32:
                raise ValueError(f"--film-words {args.film_words}: must be in 0 .. 32")
            arch["film_words"] = args.film_words
        # no placeholder statistics: the saved model carries the training data's only
        return build_small_policy(seed=args.seed, statistics={}, config=SmallPolicyConfig(**arch))
    if args.image_size is not None or args.film_words is not None or args.no_keypoints:
        raise ValueError("--image-size, --film-words and --no-keypoints apply to --small-model new only "
                         "(a saved model keeps its own architecture)")
    return load_small_policy(args.small_model, device=args.device)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    config = TrainConfig(
        episodes=args.episodes, output=args.output, dataset_name=args.dataset_name, model_type=args.model_type,
        hidden_size=args.hidden, depth=args.depth, num_heads=args.heads, init_checkpoint=args.init,
        statistics=args.statistics, unnorm_key=args.unnorm_key, steps=args.steps, batch_size=args.batch_size,
        lr=args.lr, lr_schedule=args.lr_schedule, warmup_steps=args.warmup_steps, ema_decay=args.ema,
        weight_decay=args.weight_decay, repeated_diffusion_steps=args.repeats,
        max_grad_norm=args.max_grad_norm, save_every=args.save_every, log_every=args.log_every, seed=args.seed,
        device=args.device,
        full_finetune=args.full_finetune or (args.small_model is not None and not args.freeze_backbone),
        precision=args.precision, threads=args.threads, progress=not args.no_progress, max_cache_mb=args.max_cache_mb,
        augment_shift_px=args.augment_shift, weights_dtype=args.weights_dtype, aux_chunk_weight=args.aux_chunk_weight,
        strategy=args.strategy, grad_accum=args.grad_accum, resume=args.resume, checkpoint_every=args.checkpoint_every,
        lora_rank=args.lora_rank, lora_alpha=args.lora_alpha,
        freeze=None if args.freeze is None else tuple(f for f in args.freeze if f != "none"),
    )
    if config.uses_engine():
        args.device = "cpu"  # load on the CPU (memory-mapped); the engine places it (cuda:LOCAL_RANK, or sharded)
    vla = None
    try:
        if args.dataset is None and (args.action_map is not None or args.image_key is not None):
            raise ValueError("--action-map and --image-key apply to --dataset")
        if args.dataset is not None:
            from policy.lerobot_format.episode_cache import episodes_from_dataset  # pyarrow: only for --dataset

            config.episodes = episodes_from_dataset(args.dataset, args.output / "lerobot_episodes", args.action_map,
                                                    args.image_key, log=logging.getLogger("cogact-train").info)
        if args.small_model is not None:
            vla = _small_model(args)
        elif args.image_size is not None or args.freeze_backbone or args.augment_shift or args.weights_dtype != "float32":
            raise ValueError("--image-size, --freeze-backbone, --augment-shift and --weights-dtype need --small-model")
        elif args.vla is not None:
            from policy.vla.checkpoint import load_cogact  # transformers, timm (the 7B model's code): only for --vla

            # as the reference: a checkpoint without a DiT (a VLM only) starts a new one to fine-tune
            vla = load_cogact(args.vla, tokenizer_path=args.tokenizer, device=args.device,
                              vision_weights=args.vision_weights, new_action_model=True)
        elif args.full_finetune:
            raise ValueError("--full-finetune needs --vla")
        result = train(config, vla=vla)
    except (ValueError, FileNotFoundError, KeyError) as e:
        print(f"cogact-train: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        if not isinstance(e, RankFailure):
            raise
        print(f"cogact-train: {e}", file=sys.stderr)
        return 1
    if result.extra.get("rank", 0) != 0:  # torchrun: rank 0 reports
        return 0
    first = sum(result.losses[:10]) / min(10, len(result.losses))
    last = sum(result.losses[-10:]) / min(10, len(result.losses))
    print(f"trained {len(result.losses)} steps in {result.seconds:.1f} s: loss {first:.4f} -> {last:.4f}")
    print(f"checkpoint: {result.checkpoint}")
    print(f"statistics: {result.statistics}  (adaptive ensemble K = {result.ensemble_k})")
    samples = (len(result.losses) - result.extra.get("resumed_steps", 0)) * result.extra.get("global_batch",
                                                                                           config.batch_size)
    print(f"speed: {samples / result.seconds:.1f} samples/s overall (frame caching and start-up included), "
          f"{result.extra['precision_note']}, {result.extra['threads']} threads")
    if "model" in result.extra:
        print(f"model: {result.extra['model']}")
    if "loss_curve" in result.extra:
        print(f"loss curve: {result.extra['loss_curve']}")
    return 0


def run() -> NoReturn:
    """The cogact-train command and `python -m policy.train_cli`: main(), then the process ends with its code.

    A torchrun worker ends with launch.end_worker (no interpreter finalization; policy/distributed/launch.py says
    why); any other process exits normally."""
    code = main()
    if launch.launched_by_torchrun():
        launch.end_worker(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
