"""cogact-train on PyTorch's distributed engine (policy/distributed/), for real on this CPU.

torchrun starts two gloo processes on this machine (`python -m torch.distributed.run --standalone
--nproc-per-node 2 -m policy.train_cli ...`, through runtime/child_process.py so nothing outlives the test), and
their result is compared with one process running the same global batch (batch 2 x 2 ranks = batch 2 x grad_accum
2): the small model with DDP, a reduced-size full CogACT with FSDP (its gathered checkpoint loads strictly with
load_cogact). A rank killed mid-run ends the job with an error naming it and leaves a resumable checkpoint;
resuming (on two processes, or on one with the same global batch) gives the loss curve and weights of the
uninterrupted run. LoRA trains the adapters and the DiT only, and its merged checkpoint loads strictly and computes
what the LoRA model computes.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.distributed.activation_checkpointing import checkpoint_layers, decoder_layers
from policy.distributed.engine import KILL_ENV
from policy.distributed.launch import TORCHRUN_VARS
from policy.distributed.lora import LoRALinear, apply_lora, lora_scales, merge_lora_state_dict
from policy.distributed.resume import STATE_FILE, find_checkpoint
from policy.distributed.sampler import GlobalBatchSampler, micro_seed
from policy.episodes import Episode, save_episode
from policy.small_backbone import SmallPolicyConfig, build_small_policy, load_small_policy, save_small_policy
from policy.train import TrainConfig, train
from runtime import child_process

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
TINY_SMALL = SmallPolicyConfig(image_size=32, cnn_channels=(8, 8, 16, 16), width=32, text_buckets=64, max_words=8,
                               fusion_layers=1, fusion_heads=2, action_model_type="tiny", action_hidden_size=32,
                               action_depth=1, action_num_heads=2)
COMMON = ["--batch-size", "2", "--repeats", "1", "--precision", "fp32", "--no-progress", "--threads", "1",
          "--lr", "1e-3", "--log-every", "1"]
ACTION_STATS = {"q01": [-0.02] * 6 + [0.0], "q99": [0.02] * 6 + [1.0], "min": [-0.04] * 6 + [0.0],
                "max": [0.04] * 6 + [1.0], "mean": [0.0] * 6 + [0.5], "std": [0.01] * 6 + [0.5],
                "mask": [True] * 6 + [False]}
WEIGHT_ATOL = 1e-5  # measured: 0.0 (gloo's all-reduce of two ranks rounds as the local accumulation does)


def _episodes(folder: Path, n: int, length: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    instructions = ["put the red block on the plate", "open the top drawer", "pick up the red block"]
    for i in range(n):
        actions = np.concatenate([0.01 * rng.normal(size=(length, 6)), (np.arange(length) < length // 2)[:, None]], 1)
        images = rng.integers(0, 255, (length, 48, 64, 3), dtype=np.uint8)
        save_episode(folder, i, Episode(actions, instructions[i % 3], images=images))


def _torchrun(args: list[str], kill_at: str | None = None, nproc: int = 2) -> "child_process.subprocess.CompletedProcess":
    env = {k: v for k, v in os.environ.items() if k != KILL_ENV}
    env.update(OMP_NUM_THREADS="1", PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")])))
    if kill_at is not None:
        env[KILL_ENV] = kill_at
    output = Path(args[args.index("--output") + 1])
    # torchrun's per-run logs beside the output (its default is a fresh /tmp/torchelastic_* that nothing removes)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(nproc),
           "--log-dir", str(output.parent / f"{output.name}-torchrun-logs"), "-m", "policy.train_cli", *args]
    return child_process.run(cmd, timeout=300, capture_output=True, text=True, cwd=str(ROOT), env=env)


def _ok(done) -> str:
    assert done.returncode == 0, f"torchrun failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-6000:]}"
    return done.stdout + done.stderr


def _final_losses(output: Path) -> list[float]:
    """The whole loss curve at full precision (losses.csv rounds to 6 digits): the newest training checkpoint's."""
    return json.loads((find_checkpoint(output) / STATE_FILE).read_text())["losses"]


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert set(a) == set(b)
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a if a[k].is_floating_point())


# ---------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    base = tmp_path_factory.mktemp("small")
    _episodes(base / "episodes", n=3, length=10, seed=3)
    save_small_policy(build_small_policy(seed=0, statistics={}, config=TINY_SMALL), base / "small_policy.pt")
    return base


def _small_args(data: Path, output: Path, *extra: str) -> list[str]:
    return ["--episodes", str(data / "episodes"), "--output", str(output), "--small-model",
            str(data / "small_policy.pt"), "--augment-shift", "2", *COMMON, *extra]


@pytest.fixture(scope="module")
def small_two_process(small_data):
    """The uninterrupted 2-process DDP run: 6 steps, a resumable checkpoint every 2."""
    output = small_data / "two_process"
    text = _ok(_torchrun(_small_args(small_data, output, "--steps", "6", "--checkpoint-every", "2")))
    return output, text


@pytest.fixture(scope="module")
def tiny_cogact(tmp_path_factory):
    """A reduced-size full CogACT (tiny_architecture at 56 px: 16 patches) saved in the released layout."""
    from policy.vla.checkpoint import save_checkpoint_dir
    from policy.vla.config import tiny_architecture
    from policy.vla.model import CogACT
    from policy.vla.tiny_tokenizer import build_tiny_tokenizer

    base = tmp_path_factory.mktemp("cogact")
    tok = build_tiny_tokenizer(base / "tokenizer")
    torch.manual_seed(0)
    model = CogACT(tiny_architecture(vocab_size=len(tok), image_size=56), tok, {}, model_id="tiny").eval()
    save_checkpoint_dir(model, base / "model", statistics={"tiny": {"action": ACTION_STATS}})
    _episodes(base / "episodes", n=2, length=8, seed=4)
    return base


def _cogact_config(base: Path, output: Path, **kw) -> TrainConfig:
    args = dict(episodes=base / "episodes", output=output, steps=4, batch_size=2, repeated_diffusion_steps=1,
                precision="fp32", progress=False, threads=1, lr=1e-3, log_every=0, full_finetune=True,
                strategy="fsdp", grad_accum=2)
    args.update(kw)
    return TrainConfig(**args)


def _load_cogact(path: Path):
    from policy.vla.checkpoint import load_cogact

    return load_cogact(path)


# ---------------------------------------------------------------------------------------------- unit checks
def test_the_global_batch_order_depends_on_seed_and_layout_only_and_resumes_from_one_integer():
    two = [GlobalBatchSampler(30, seed=5, batch_size=2, world_size=2, grad_accum=1) for _ in range(2)]
    one = GlobalBatchSampler(30, seed=5, batch_size=2, world_size=1, grad_accum=2)
    for _ in range(20):  # 20 steps of 4 examples: the stream crosses two epoch boundaries
        got = [mb for r, s in enumerate(two) for mb in s.micro_batches(r)]
        want = one.micro_batches(0)
        assert [g for g, _ in got] == [g for g, _ in want] == [0, 1]
        assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(got, want))
        for s in (*two, one):
            s.advance()
    epoch0 = GlobalBatchSampler(30, seed=5, batch_size=30).micro_batches(0)[0][1]
    assert sorted(epoch0.tolist()) == list(range(30))  # an epoch is a permutation
    other_seed = GlobalBatchSampler(30, seed=6, batch_size=30).micro_batches(0)[0][1]
    assert not np.array_equal(epoch0, other_seed)
    resumed = GlobalBatchSampler(30, seed=5, batch_size=2, world_size=1, grad_accum=2)
    resumed.load_state_dict(one.state_dict())
    assert np.array_equal(resumed.micro_batches(0)[1][1], one.micro_batches(0)[1][1])
    assert micro_seed(0, 1, 0) != micro_seed(0, 1, 1) != micro_seed(0, 2, 0)
    with pytest.raises(ValueError, match="seed"):
        GlobalBatchSampler(30, seed=7, batch_size=2).load_state_dict(one.state_dict())


def test_the_single_process_loop_is_untouched_without_the_new_settings(tmp_path):
    assert not TrainConfig(episodes=tmp_path, output=tmp_path).uses_engine()
    for kw in ({"strategy": "auto"}, {"grad_accum": 2}, {"checkpoint_every": 5}, {"lora_rank": 8},
               {"resume": tmp_path}, {"freeze": ()}):
        assert TrainConfig(episodes=tmp_path, output=tmp_path, **kw).uses_engine(), kw
    with pytest.raises(ValueError, match="strategy"):
        TrainConfig(episodes=tmp_path, output=tmp_path, strategy="zero3").validate()
    with pytest.raises(ValueError, match="freeze"):
        TrainConfig(episodes=tmp_path, output=tmp_path, freeze=("lm_head",)).validate()


def test_activation_checkpointing_keeps_the_gradients_and_the_state_dict_keys(tiny_cogact):
    model = _load_cogact(tiny_cogact / "model")
    model.train()
    images = [np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)] * 2
    instructions = ["open the top drawer", "pick up the red block"]

    def grads() -> dict[str, torch.Tensor]:
        model.zero_grad(set_to_none=True)
        model.cognition_features(images, instructions).pow(2).sum().backward()
        return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}

    keys = set(model.state_dict())
    plain = grads()
    assert checkpoint_layers(decoder_layers(model.llm_backbone)) == 2
    checkpointed = grads()
    assert set(model.state_dict()) == keys
    assert set(plain) == set(checkpointed) and _max_diff(plain, checkpointed) < 1e-6


# ---------------------------------------------------------------------------------------------- (a) small model, DDP
def test_two_gloo_processes_train_the_small_model_as_one_process_with_the_same_global_batch(small_data,
                                                                                            small_two_process, tmp_path):
    output, text = small_two_process
    assert "rank 0 of 2 (gloo, cpu): ddp" in text and "global batch 4 (2 per micro-batch x 2 ranks x 1" in text
    policy = load_small_policy(small_data / "small_policy.pt")
    result = train(TrainConfig(episodes=small_data / "episodes", output=tmp_path / "one", steps=6, batch_size=2,
                               repeated_diffusion_steps=1, precision="fp32", progress=False, threads=1, lr=1e-3,
                               log_every=0, full_finetune=True, augment_shift_px=2, strategy="ddp", grad_accum=2),
                   vla=policy)
    assert result.extra["world_size"] == 1 and result.extra["global_batch"] == 4
    two = load_small_policy(output / "model" / "small_policy.pt").state_dict()
    one = load_small_policy(result.extra["model"]).state_dict()
    start = load_small_policy(small_data / "small_policy.pt").state_dict()
    assert _max_diff(two, one) <= WEIGHT_ATOL
    assert _max_diff(two, start) > 1e-3  # it trained
    np.testing.assert_allclose(_final_losses(output), result.losses, rtol=1e-6, atol=0)
    assert len(result.losses) == 6
    saved = torch.load(output / "checkpoints" / "action_model.pt", weights_only=True)
    assert set(saved) == {"model"} and set(saved["model"]) == {"action_model"}
    config = json.loads((output / "config.json").read_text())["cogact_robot"]
    assert config["distributed"]["world_size"] == 2 and config["distributed"]["global_batch"] == 4


# ---------------------------------------------------------------------------------------------- (c) a killed rank
def test_a_killed_rank_ends_the_job_naming_it_and_resuming_gives_the_uninterrupted_run(small_data, small_two_process,
                                                                                      tmp_path):
    reference, _ = small_two_process
    output = tmp_path / "killed"
    args = _small_args(small_data, output, "--steps", "6", "--checkpoint-every", "2")
    done = _torchrun(args, kill_at="1:3")
    err = done.stdout + done.stderr
    assert done.returncode != 0
    assert re.search(r"rank\s*:\s*1 \(local_rank: 1\)", err) and "SIGKILL" in err, err[-4000:]
    assert "cogact-train: rank 1: COGACT_TRAIN_KILL_AT -> killing this rank after step 3" in err
    checkpoint = find_checkpoint(output)
    assert checkpoint.name == "step-000002"
    assert json.loads((checkpoint / STATE_FILE).read_text())["step"] == 2
    assert not (output / "model").exists()  # the run never finished

    # on one process with the same global batch (2 x grad_accum 2): the 2-rank checkpoint reshards onto 1 rank
    single = tmp_path / "resumed_single"
    result = train(TrainConfig(episodes=small_data / "episodes", output=single, steps=6, batch_size=2,
                               repeated_diffusion_steps=1, precision="fp32", progress=False, threads=1, lr=1e-3,
                               log_every=0, full_finetune=True, augment_shift_px=2, grad_accum=2, resume=output),
                   vla=load_small_policy(small_data / "small_policy.pt"))
    np.testing.assert_allclose(result.losses, _final_losses(reference), rtol=1e-6, atol=0)

    # and on two processes again
    _ok(_torchrun(args + ["--resume", str(output)]))
    np.testing.assert_allclose(_final_losses(output), _final_losses(reference), rtol=1e-6, atol=0)
    want = load_small_policy(reference / "model" / "small_policy.pt").state_dict()
    assert _max_diff(load_small_policy(output / "model" / "small_policy.pt").state_dict(), want) <= WEIGHT_ATOL
    assert _max_diff(load_small_policy(single / "model" / "small_policy.pt").state_dict(), want) <= WEIGHT_ATOL


# ---------------------------------------------------------------------------------------------- (b) full CogACT, FSDP
def test_fsdp_on_two_processes_trains_the_reduced_full_architecture_as_one_process(tiny_cogact, tmp_path):
    output = tmp_path / "fsdp2"
    text = _ok(_torchrun(["--episodes", str(tiny_cogact / "episodes"), "--output", str(output), "--vla",
                          str(tiny_cogact / "model"), "--full-finetune", "--strategy", "fsdp", "--steps", "4",
                          "--checkpoint-every", "2", *COMMON]))
    assert "rank 0 of 2 (gloo, cpu): fsdp" in text and "activation checkpointing" in text
    reference = train(_cogact_config(tiny_cogact, tmp_path / "one"), vla=_load_cogact(tiny_cogact / "model"))
    two = _load_cogact(output / "model").state_dict()  # rank 0's gathered checkpoint, loaded strictly
    one = _load_cogact(Path(reference.extra["model"])).state_dict()
    start = _load_cogact(tiny_cogact / "model").state_dict()
    assert _max_diff(two, one) <= WEIGHT_ATOL
    np.testing.assert_allclose(_final_losses(output), reference.losses, rtol=1e-6, atol=0)
    moved = {k.split(".")[0] for k in two if not torch.equal(two[k], start[k])}
    assert moved == {"projector", "llm_backbone", "action_model"}  # the vision backbone frozen, as the reference
    assert all(torch.equal(two[k], start[k]) for k in two if ".lm_head." in k)
    assert len(list((output / "resume" / "step-000004").glob("*.distcp"))) == 2  # one shard file per rank

    # the sharded 2-rank checkpoint of step 2, resumed on one process: the same steps 3 and 4
    resumed = train(_cogact_config(tiny_cogact, tmp_path / "resumed", resume=output / "resume" / "step-000002"),
                    vla=_load_cogact(tiny_cogact / "model"))
    np.testing.assert_allclose(resumed.losses, reference.losses, rtol=1e-6, atol=0)
    assert _max_diff(_load_cogact(Path(resumed.extra["model"])).state_dict(), one) <= WEIGHT_ATOL


# ---------------------------------------------------------------------------------------------- (d) LoRA
def test_lora_trains_adapters_and_dit_only_and_the_merged_checkpoint_computes_the_same(tiny_cogact, tmp_path):
    vla = _load_cogact(tiny_cogact / "model")
    result = train(_cogact_config(tiny_cogact, tmp_path / "lora", strategy="ddp", grad_accum=1, full_finetune=False,
                                  lora_rank=4, lora_alpha=8.0, lr=1e-2, steps=3), vla=vla)
    trainable = [n for n, p in vla.named_parameters() if p.requires_grad]
    assert trainable and all(n.startswith("action_model.") or n.endswith((".lora_A", ".lora_B")) for n in trainable)
    assert sum(n.endswith(".lora_A") for n in trainable) == 2 * 7  # 2 layers x (q, k, v, o, gate, up, down)
    assert result.extra["trainable_parameters"] == sum(p.numel() for p in vla.parameters() if p.requires_grad)
    merged = _load_cogact(Path(result.extra["model"]))  # strict: no adapter keys left, every key present
    base = _load_cogact(tiny_cogact / "model").state_dict()
    changed = {k for k, v in merged.state_dict().items() if not torch.equal(v, base[k])}
    assert changed and all(k.startswith("action_model.") or re.search(r"_proj\.weight$", k) for k in changed)
    vla.eval()
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(2)]
    instructions = ["open the top drawer", "put the red block on the plate"]
    a, b = vla.cognition(images, instructions), merged.cognition(images, instructions)
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    noise = torch.randn(2, 16, 7, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(vla.action_model.sample(a, noise=noise), merged.action_model.sample(b, noise=noise),
                               rtol=1e-4, atol=1e-5)


def test_lora_merge_gives_back_the_plain_layout():
    layer = torch.nn.Linear(6, 5)
    holder = torch.nn.Module()
    holder.q_proj = layer
    before = {k: v.clone() for k, v in holder.state_dict().items()}
    apply_lora(holder, rank=2, alpha=4.0)
    lora = holder.q_proj
    assert isinstance(lora, LoRALinear) and not lora.weight.requires_grad and lora.lora_B.abs().sum() == 0
    with torch.no_grad():
        lora.lora_B.normal_()
    x = torch.randn(3, 6)
    merged = merge_lora_state_dict(holder.state_dict(), lora_scales(holder))
    assert set(merged) == set(before)
    torch.testing.assert_close(lora(x), torch.nn.functional.linear(x, merged["q_proj.weight"], merged["q_proj.bias"]))


def test_the_cli_refuses_lora_without_a_full_model(small_data, tmp_path, capsys):
    from policy.train_cli import main

    rc = main(["--episodes", str(small_data / "episodes"), "--output", str(tmp_path / "x"), "--small-model",
               str(small_data / "small_policy.pt"), "--lora-rank", "4", "--steps", "1", "--no-progress"])
    assert rc == 2 and "lora_rank needs a CogACT model" in capsys.readouterr().err


_ENDING = """
import atexit, sys
from policy import train_cli
train_cli.main = lambda: 3  # the run's result; what is checked is how the process ends after it
atexit.register(lambda: print("finalized", flush=True))
print("written", end="")
sys.stderr.write("logged")
train_cli.run()
"""


@pytest.mark.parametrize("under_torchrun", [True, False])
def test_a_torchrun_worker_ends_with_its_code_and_output_but_without_finalization(under_torchrun):
    env = {k: v for k, v in os.environ.items() if k not in TORCHRUN_VARS}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    if under_torchrun:
        env.update(RANK="1", WORLD_SIZE="2", LOCAL_RANK="1", MASTER_ADDR="127.0.0.1", MASTER_PORT="1")
    done = child_process.run([sys.executable, "-c", _ENDING], timeout=120, capture_output=True, text=True,
                             cwd=str(ROOT), env=env)
    assert done.returncode == 3, done.stderr[-2000:]
    assert done.stderr.endswith("logged")
    # a worker skips the interpreter's finalization (and so atexit); any other process exits as usual
    assert done.stdout == ("written" if under_torchrun else "writtenfinalized\n")
