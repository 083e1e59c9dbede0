"""The fast sampler gives the reference loop's result (same initial noise), deterministically."""

from __future__ import annotations

import pytest
import torch

from policy.action_model import ActionModel
from policy.action_model.packed_linear import PackedLinear
from policy.reference_sampler import reference_sample
from tests.policy_action.conftest import tiny_model


@pytest.mark.parametrize("cfg_scale", [1.5, 1.0, 3.0, 0.5])
@pytest.mark.parametrize("batch", [1, 3])
def test_fast_equals_reference_tiny(cfg_scale: float, batch: int) -> None:
    model = tiny_model(seed=batch)
    cognition = torch.randn(batch, 1, model.token_size)
    noise = torch.randn(batch, 16, 7)
    ref = reference_sample(model.net, cognition, noise, cfg_scale=cfg_scale)
    fast = model.sample(cognition, cfg_scale=cfg_scale, noise=noise)
    assert fast.shape == (batch, 16, 7)
    assert (fast - ref).abs().max().item() < 1e-4
    assert ref.abs().max().item() > 0.1  # not a trivial all-zero comparison


@pytest.mark.parametrize("depth", [1, 3])
@pytest.mark.parametrize("ddim_steps", [5, 10, 20])
def test_fast_equals_reference_depths_and_steps(depth: int, ddim_steps: int) -> None:
    model = tiny_model(seed=depth, depth=depth)
    cognition = torch.randn(2, 1, model.token_size)
    noise = torch.randn(2, 16, 7)
    ref = reference_sample(model.net, cognition, noise, ddim_steps=ddim_steps)
    fast = model.sample(cognition, ddim_steps=ddim_steps, noise=noise)
    assert (fast - ref).abs().max().item() < 1e-4


def test_fast_equals_reference_dit_s() -> None:
    torch.manual_seed(0)
    model = ActionModel("DiT-S").eval()
    with torch.no_grad():
        torch.nn.init.normal_(model.net.final_layer.linear.weight, std=0.02)
    cognition = torch.randn(1, 1, 4096)
    noise = torch.randn(1, 16, 7)
    ref = reference_sample(model.net, cognition, noise, cfg_scale=1.5, ddim_steps=10)
    fast = model.sample(cognition, noise=noise)
    assert (fast - ref).abs().max().item() < 1e-4


def test_guidance_is_off_at_scale_one() -> None:
    """s <= 1 samples with the condition only; s > 1 differs from that."""
    model = tiny_model(seed=3)
    cognition = torch.randn(1, 1, model.token_size)
    noise = torch.randn(1, 16, 7)
    plain = model.sample(cognition, cfg_scale=1.0, noise=noise)
    assert torch.equal(plain, model.sample(cognition, cfg_scale=0.7, noise=noise))
    assert not torch.allclose(plain, model.sample(cognition, cfg_scale=1.5, noise=noise))


def test_deterministic_given_seed_and_different_across_seeds(tiny) -> None:
    cognition = torch.randn(2, 1, tiny.token_size)
    a = tiny.sample(cognition, generator=torch.Generator().manual_seed(7))
    b = tiny.sample(cognition, generator=torch.Generator().manual_seed(7))
    c = tiny.sample(cognition, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.allclose(a, c)
    noise = tiny.initial_noise(2, torch.Generator().manual_seed(7))
    assert torch.equal(a, tiny.sample(cognition, noise=noise))


def test_cache_follows_weight_updates(tiny) -> None:
    cognition = torch.randn(1, 1, tiny.token_size)
    noise = torch.randn(1, 16, 7)
    before = tiny.sample(cognition, noise=noise)
    with torch.no_grad():
        tiny.net.t_embedder.mlp[2].weight.mul_(3.0)  # in-place, as an optimizer step would
        tiny.net.z_embedder.uncondition.add_(0.5)
        tiny.net.blocks[1].mlp.fc2.weight.mul_(-1.0)
    after = tiny.sample(cognition, noise=noise)
    assert not torch.allclose(before, after)
    assert (after - reference_sample(tiny.net, cognition, noise)).abs().max().item() < 1e-4
    tiny.load_state_dict(tiny_model(seed=9).state_dict())
    assert (tiny.sample(cognition, noise=noise) - reference_sample(tiny.net, cognition, noise)).abs().max() < 1e-4


def test_sample_input_checks(tiny) -> None:
    with pytest.raises(ValueError, match="cognition must be"):
        tiny.sample(torch.zeros(1, 1, tiny.token_size + 1))
    with pytest.raises(ValueError, match="noise must be"):
        tiny.sample(torch.zeros(1, 1, tiny.token_size), noise=torch.zeros(1, 15, 7))
    with pytest.raises(ValueError, match="cfg_scale"):
        tiny.sample(torch.zeros(1, 1, tiny.token_size), cfg_scale=float("nan"))
    out = tiny.sample(torch.zeros(2, tiny.token_size))  # (B, D) is accepted as (B, 1, D)
    assert out.shape == (2, 16, 7) and torch.isfinite(out).all()


def test_packed_linear_matches_linear() -> None:
    torch.manual_seed(0)
    lin = torch.nn.Linear(64, 96)
    packed = PackedLinear(lin, rows=34)
    for rows in (34, 16):
        x = torch.randn(rows, 64)
        assert torch.allclose(packed(x), lin(x), atol=1e-5)


def test_sampling_without_inference_mode_gives_the_same_result(tiny) -> None:
    cognition = torch.randn(1, 1, tiny.token_size)
    noise = torch.randn(1, 16, 7)
    a = tiny.sample(cognition, noise=noise)
    tiny.sample_in_inference_mode = False
    b = tiny.sample(cognition, noise=noise)
    assert torch.equal(a, b) and not b.is_inference()


def test_bench_policy_runs_and_reports(capsys) -> None:
    from policy.bench.suite import main

    assert main(["--models", "DiT-S", "--repeats", "1", "--warmup", "0", "--no-small", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("DiT-S"))
    assert "12.5M" in line and float(line.split()[7]) < 1e-4  # max|diff| column
    cols = line.split()
    assert cols[11] == "82" and cols[12].endswith("x")  # the release's quoted figure and the ratio to it
    floor = float(cols[13])  # 12.1M Linear weights x 4 B x 10 steps / bandwidth: some ms, below any measured time
    assert 0.0 < floor < float(cols[5])
    assert "sustained read bandwidth" in out


def test_inplace_gelu_matches_torch() -> None:
    from policy.action_model.sampler import gelu_tanh_inplace

    x = torch.linspace(-12, 12, 10_001)
    expected = torch.nn.functional.gelu(x, approximate="tanh")
    assert (gelu_tanh_inplace(x.clone()) - expected).abs().max().item() < 2e-6


def test_alternating_batch_sizes_and_guidance_reuse_prepared_kernels(tiny) -> None:
    sampler_outputs = []
    for batch, scale in [(1, 1.5), (2, 1.5), (1, 1.5), (2, 1.0), (1, 1.5)]:
        cognition = torch.randn(batch, 1, tiny.token_size, generator=torch.Generator().manual_seed(batch))
        noise = torch.randn(batch, 16, 7, generator=torch.Generator().manual_seed(10 + batch))
        out = tiny.sample(cognition, cfg_scale=scale, noise=noise)
        ref = reference_sample(tiny.net, cognition, noise, cfg_scale=scale)
        assert (out - ref).abs().max().item() < 1e-4
        sampler_outputs.append(out)
    sampler = tiny._samplers[(10, torch.float32)]
    assert len(sampler._prepared) <= sampler.MAX_PREPARED
    assert torch.equal(sampler_outputs[0], sampler_outputs[2])


def test_deepcopy_and_torch_save_after_sampling(tiny, tmp_path) -> None:
    import copy

    cognition = torch.randn(1, 1, tiny.token_size)
    noise = torch.randn(1, 16, 7)
    a = tiny.sample(cognition, noise=noise)
    twin = copy.deepcopy(tiny)
    assert torch.equal(twin.sample(cognition, noise=noise), a)
    with torch.no_grad():
        twin.net.blocks[0].mlp.fc1.weight.mul_(2.0)
    assert torch.equal(tiny.sample(cognition, noise=noise), a)  # the copy has its own weights and caches
    torch.save(tiny, tmp_path / "m.pt")
    loaded = torch.load(tmp_path / "m.pt", weights_only=False)
    assert torch.equal(loaded.sample(cognition, noise=noise), a)
