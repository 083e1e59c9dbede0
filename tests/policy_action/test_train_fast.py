"""cogact-train's fast path for the small model: frames cached once (in memory or memory-mapped) exactly as the
model's own preprocessing frames them, bf16 autocast and fp32 both training, the fp32 path seeded-deterministic,
and a run writing a loadable model, its checkpoint and a loss-curve picture."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.cpu_precision import resolve_precision
from policy.episodes import Episode, save_episode
from policy.frame_cache import FrameCache, pixels_to_input
from policy.small_backbone import SmallPolicyConfig, build_small_policy, load_small_policy
from policy.train import TrainConfig, train
from policy.train_cli import main as train_main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY = SmallPolicyConfig(image_size=32, cnn_channels=(8, 8, 16, 16), width=32, text_buckets=64, max_words=8,
                         fusion_layers=1, fusion_heads=2, action_model_type="tiny", action_hidden_size=32,
                         action_depth=1, action_num_heads=2)


def _episodes(folder, n: int = 3, length: int = 10, h: int = 48, w: int = 64) -> None:
    rng = np.random.default_rng(3)
    for i in range(n):
        actions = np.concatenate([0.01 * rng.normal(size=(length, 6)), (np.arange(length) < 5)[:, None]], 1)
        images = rng.integers(0, 255, (length, h, w, 3), dtype=np.uint8)
        save_episode(folder, i, Episode(actions, f"put block {i} on the plate", images=images))


def _config(tmp_path, name: str, **kw) -> TrainConfig:
    base = dict(episodes=tmp_path / "ep", output=tmp_path / name, steps=4, batch_size=4, repeated_diffusion_steps=2,
                lr=1e-3, full_finetune=True, seed=7)
    base.update(kw)
    return TrainConfig(**base)


def test_frame_cache_matches_the_models_preprocessing_in_memory_and_memory_mapped(tmp_path):
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (5, 48, 64, 3), dtype=np.uint8)
    policy = build_small_policy(seed=0, config=TINY)
    expected = policy.preprocess(list(images))
    mem = FrameCache.build([lambda: images], [5], 32)
    assert mem.file is None and mem.pixels.dtype == np.uint8 and mem.pixels.shape == (5, 3, 32, 32)
    got = pixels_to_input(mem.batch([0, 1, 2, 3, 4]), policy.pixel_mean, policy.pixel_std)
    assert torch.allclose(got, expected, atol=1e-5)
    mapped = FrameCache.build([lambda: images], [5], 32, file=tmp_path / "c.npy", max_ram_bytes=100)
    assert mapped.file is not None and mapped.file.is_file() and isinstance(mapped.pixels, np.memmap)
    assert np.array_equal(np.asarray(mapped.pixels), mem.pixels)
    mapped.close()
    assert not (tmp_path / "c.npy").exists()
    with pytest.raises(ValueError, match="no cache file"):
        FrameCache.build([lambda: images], [5], 32, max_ram_bytes=100)
    with pytest.raises(ValueError, match="expected 4 images, got 5"):
        FrameCache.build([lambda: images], [4], 32)


def test_fp32_training_is_seeded_deterministic_and_writes_a_loadable_model_and_loss_curve(tmp_path):
    _episodes(tmp_path / "ep")
    runs = []
    for name in ("a", "b"):
        policy = build_small_policy(seed=0, statistics={}, config=TINY)
        result = train(_config(tmp_path, name, precision="fp32"), vla=policy)
        runs.append((result, {k: v.clone() for k, v in policy.state_dict().items()}))
    (ra, sa), (rb, sb) = runs
    assert ra.extra["precision"] == "fp32" and ra.extra["frame_cache"]["frames"] == 30
    assert ra.losses == rb.losses and all(np.isfinite(ra.losses))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    reloaded = load_small_policy(ra.extra["model"])
    assert list(reloaded.statistics) == ["custom_finetuning"]  # no placeholder statistics left in the model
    assert all(torch.equal(v, sa[k]) for k, v in reloaded.state_dict().items())
    ckpt = torch.load(ra.checkpoint, weights_only=True)
    assert set(ckpt) == {"model"} and set(ckpt["model"]) == {"action_model"}
    png = (tmp_path / "a" / "loss_curve.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 5000
    assert (tmp_path / "a" / "losses.csv").read_text().count("\n") == 1 + 4
    assert not list((tmp_path / "a").glob("frame_cache_*"))  # an in-memory cache, nothing left behind
    out = reloaded.predict_action(np.zeros((48, 64, 3), np.uint8), "put block 1 on the plate")
    assert np.isfinite(np.asarray(out[0] if isinstance(out, tuple) else out, dtype=float)).all()


def test_bf16_autocast_trains_too_and_differs_from_fp32_only_by_rounding(tmp_path):
    _episodes(tmp_path / "ep")
    fp32 = train(_config(tmp_path, "f", precision="fp32", steps=3),
                 vla=build_small_policy(seed=0, statistics={}, config=TINY))
    policy = build_small_policy(seed=0, statistics={}, config=TINY)
    seen = []
    for stage in policy.backbone.cnn:
        stage.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    bf16 = train(_config(tmp_path, "b", precision="bf16", steps=3, max_cache_mb=0), vla=policy)
    assert bf16.extra["precision"] == "bf16" and bf16.extra["frame_cache"]["memory_mapped"]
    assert seen and all(d == torch.bfloat16 for d in seen)  # the convolutions ran in bf16
    assert all(p.dtype == torch.float32 for p in policy.parameters())  # master weights stay fp32
    assert bf16.losses != fp32.losses
    assert np.allclose(bf16.losses[0], fp32.losses[0], rtol=0.1)  # same batch, same noise: rounding apart
    assert (tmp_path / "b" / "loss_curve.png").read_bytes().startswith(PNG_MAGIC)
    assert not list((tmp_path / "b").glob("frame_cache_*"))  # the memory-mapped cache is removed at the end
    load_small_policy(bf16.extra["model"])


def test_precision_auto_follows_the_cpu_and_bad_values_are_refused(monkeypatch):
    import policy.cpu_precision as cp

    monkeypatch.setattr(cp, "cpu_flags", lambda: {"avx2"})
    assert cp.resolve_precision("auto")[0] == "fp32" and "fallback" in cp.resolve_precision("auto")[1]
    monkeypatch.setattr(cp, "cpu_flags", lambda: {"avx512f", "amx_bf16"})
    assert cp.resolve_precision("auto")[0] == "bf16"
    assert resolve_precision("fp32")[0] == "fp32"
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("fp16")


def test_cli_trains_a_new_small_model_and_refuses_bad_sizes(tmp_path, capsys):
    _episodes(tmp_path / "ep", n=2, length=6)
    rc = train_main(["--episodes", str(tmp_path / "ep"), "--output", str(tmp_path / "run"), "--small-model", "new",
                     "--image-size", "32", "--steps", "2", "--batch-size", "4", "--repeats", "1",
                     "--precision", "fp32", "--no-progress", "--threads", "1"])
    out = capsys.readouterr().out
    assert rc == 0 and "samples/s" in out and "loss curve:" in out
    model = load_small_policy(tmp_path / "run" / "model" / "small_policy.pt")
    assert model.config.image_size == 32
    assert model.config.film_words > 0 and model.config.keypoints  # a new model has both conditioning paths
    assert (tmp_path / "run" / "checkpoints" / "action_model.pt").is_file()
    rc = train_main(["--episodes", str(tmp_path / "ep"), "--output", str(tmp_path / "plain"), "--small-model", "new",
                     "--image-size", "32", "--steps", "1", "--batch-size", "4", "--repeats", "1", "--film-words", "0",
                     "--no-keypoints", "--precision", "fp32", "--no-progress", "--threads", "1"])
    plain = load_small_policy(tmp_path / "plain" / "model" / "small_policy.pt")
    assert rc == 0 and plain.config.film_words == 0 and not plain.config.keypoints  # the shipped model's layout
    capsys.readouterr()
    rc = train_main(["--episodes", str(tmp_path / "ep"), "--output", str(tmp_path / "r4"), "--small-model",
                     str(tmp_path / "plain" / "model" / "small_policy.pt"), "--film-words", "4"])
    assert rc == 2 and "--film-words" in capsys.readouterr().err
    rc = train_main(["--episodes", str(tmp_path / "ep"), "--output", str(tmp_path / "r2"), "--small-model", "new",
                     "--image-size", "30"])
    assert rc == 2 and "--image-size 30" in capsys.readouterr().err
    rc = train_main(["--episodes", str(tmp_path / "ep"), "--output", str(tmp_path / "r3"), "--image-size", "32"])
    assert rc == 2 and "need --small-model" in capsys.readouterr().err
    rc = train_main(["--episodes", str(tmp_path / "ep"), "--output", str(tmp_path / "r5"), "--small-model", "new",
                     "--image-size", "32", "--warmup-steps", "3"])
    assert rc == 2 and "warmup_steps needs lr_schedule cosine" in capsys.readouterr().err


def test_bench_train_prints_both_precisions_and_the_ratio(capsys):
    from policy.bench.train import main as bench_main

    assert bench_main(["--image-size", "32", "--batch-size", "4", "--repeats", "1", "--steps", "1",
                       "--warmup", "0"]) == 0
    out = capsys.readouterr().out
    import re

    for name in ("fp32, PIL per step", "fp32", "bf16"):
        assert re.search(rf"^  {re.escape(name)} *: median step .* samples/s$", out, re.M), out
    assert "speed-up bf16 / fp32" in out and "speed-up bf16 + frame cache / fp32, PIL per step" in out
    assert "load average" in out


def test_random_shift_moves_each_frame_within_the_pad_and_keeps_its_pixels():
    from policy.random_shift import random_shift

    frames = torch.arange(2 * 3 * 8 * 8, dtype=torch.uint8).reshape(2, 3, 8, 8)
    assert random_shift(frames, 0, np.random.default_rng(0)) is frames
    out = random_shift(frames, 2, np.random.default_rng(0))
    assert out.shape == frames.shape and out.dtype == torch.uint8
    for i in range(2):  # each output frame is its frame, edge-padded by 2 and cropped at some offset
        padded = torch.nn.functional.pad(frames[i:i + 1].float(), (2, 2, 2, 2), mode="replicate")[0]
        crops = [padded[:, dy:dy + 8, dx:dx + 8] for dy in range(5) for dx in range(5)]
        assert any(torch.equal(out[i].float(), c) for c in crops)
    seen = {tuple(random_shift(frames, 2, np.random.default_rng(s))[0, 0, 4, :2].tolist()) for s in range(20)}
    assert len(seen) > 1, "the offsets never changed"


def test_training_reads_several_episode_folders_as_one_dataset_and_saves_bf16_weights(tmp_path):
    _episodes(tmp_path / "a", n=2)
    _episodes(tmp_path / "b", n=1, length=6)
    policy = build_small_policy(seed=0, statistics={}, config=TINY)
    result = train(_config(tmp_path, "run", episodes=[tmp_path / "a", tmp_path / "b"], augment_shift_px=3,
                           weights_dtype="bfloat16", steps=2, save_every=1), vla=policy)
    stats = __import__("json").loads(result.statistics.read_text())
    assert sum(1 for _ in stats) == 1  # one dataset: both folders' frames in one set of statistics
    saved = torch.load(result.extra["model"], weights_only=True)
    assert saved["weights_dtype"] == "bfloat16"
    assert all(v.dtype == torch.bfloat16 for v in saved["state_dict"].values() if v.is_floating_point())
    reloaded = load_small_policy(result.extra["model"])
    assert all(p.dtype == torch.float32 for p in reloaded.parameters())
    for name, p in reloaded.state_dict().items():  # the float32 weights are the bf16-rounded trained ones
        assert torch.equal(p, policy.state_dict()[name].to(torch.bfloat16).float()), name
    assert (tmp_path / "run" / "intermediate" / "step-000001" / "small_policy.pt").is_file()
    assert result.extra["frame_cache"]["frames"] == 2 * 10 + 6


def test_the_auxiliary_chunk_regression_trains_the_backbone_and_stays_out_of_the_saved_model(tmp_path):
    _episodes(tmp_path / "ep")
    plain_policy = build_small_policy(seed=0, statistics={}, config=TINY)
    plain = train(_config(tmp_path, "plain", precision="fp32", steps=3), vla=plain_policy)
    aux_policy = build_small_policy(seed=0, statistics={}, config=TINY)
    from policy.train import TrainingRun
    run = TrainingRun(_config(tmp_path, "aux", precision="fp32", steps=3, aux_chunk_weight=1.0), vla=aux_policy)
    for _ in range(3):
        run.step()
    result = run.finish()
    assert len(run.aux_losses) == 3 and all(np.isfinite(run.aux_losses))
    # the diffusion losses are what the curve records, so runs with and without the head compare
    assert result.losses[0] == pytest.approx(plain.losses[0])
    moved = [k for k, v in aux_policy.backbone.state_dict().items()
             if not torch.equal(v, plain_policy.backbone.state_dict()[k])]
    assert moved  # the head's gradient reached the backbone
    saved = load_small_policy(result.extra["model"])
    assert set(saved.state_dict()) == set(plain_policy.state_dict())  # no head in the file
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="aux_chunk_weight"):
            _config(tmp_path, "bad", aux_chunk_weight=bad).validate()


def test_a_cosine_run_ends_at_rate_zero_and_with_ema_saves_the_weight_average_not_the_last_step(tmp_path):
    _episodes(tmp_path / "ep")
    from policy.train import TrainingRun
    policy = build_small_policy(seed=0, statistics={}, config=TINY)
    run = TrainingRun(_config(tmp_path, "ema", precision="fp32", steps=5, lr_schedule="cosine", warmup_steps=1,
                              ema_decay=0.9), vla=policy)
    rates = []
    for _ in range(5):
        run.step()
        rates.append(run.optimizer.param_groups[0]["lr"])
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in zip(rates, rates[1:]))
    last_step = {k: v.clone() for k, v in policy.state_dict().items()}
    shadow = [s.clone() for s in run.ema.shadow]
    run.save_intermediate(2)
    assert all(torch.equal(v, last_step[k]) for k, v in policy.state_dict().items())  # training goes on unchanged
    result = run.finish()
    saved = load_small_policy(result.extra["model"])
    trained = [p for p in policy.parameters() if p.requires_grad]
    names = {id(p): n for n, p in policy.named_parameters()}
    saved_state = saved.state_dict()
    assert all(torch.equal(saved_state[names[id(p)]], s) for p, s in zip(trained, shadow))
    assert any(not torch.equal(saved_state[k], v) for k, v in last_step.items())
    assert result.extra["weights"] == "exponential moving average, decay 0.9"
    intermediate = load_small_policy(tmp_path / "ema" / "intermediate" / "step-000002" / "small_policy.pt")
    assert all(torch.equal(v, saved_state[k]) for k, v in intermediate.state_dict().items())  # the average too
