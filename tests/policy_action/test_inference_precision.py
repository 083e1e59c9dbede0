"""policy.precision / --precision: the bf16 path of the DiT sampler and the small backbone, its float32 state,
its refresh when the weights change, and how the YAML and cogact-serve reach it."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

import policy.inference_precision as ip
from policy.action_model import ActionModel
from policy.inference_precision import apply_inference_precision, resolve_inference_precision
from policy.serve_cli import main as serve_main
from policy.small_backbone import SmallPolicyConfig, build_small_policy, save_small_policy
from runtime.app import make_policy_client
from runtime.config import load_robot_config

SMALL = SmallPolicyConfig(image_size=64, cnn_channels=(16, 32, 48, 64), width=64, text_buckets=512,
                          fusion_layers=1, action_hidden_size=64, action_depth=2, action_num_heads=4)


@pytest.fixture()
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)


def _tiny_action_model() -> ActionModel:
    torch.manual_seed(0)
    model = ActionModel("tiny", token_size=32, hidden_size=64, depth=2, num_heads=4).eval()
    with torch.no_grad():
        model.net.final_layer.linear.weight.normal_(0, 0.05, generator=torch.Generator().manual_seed(1))
    return model


def _inputs(model: ActionModel, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 1, model.token_size, generator=g), torch.randn(1, 16, 7, generator=g)


def test_resolution_names_bad_values_and_auto_follows_the_cpu(monkeypatch):
    with pytest.raises(ValueError, match="'fp16'"):
        resolve_inference_precision("fp16")
    monkeypatch.setattr(ip, "bf16_support", lambda: (True, "CPU has amx_bf16"))
    assert resolve_inference_precision("auto")[0] == "bf16"
    monkeypatch.setattr(ip, "bf16_support", lambda: (False, "CPU has neither"))
    assert resolve_inference_precision("auto")[0] == "fp32"
    got, why = resolve_inference_precision("bf16")
    assert got == "bf16" and "slower" in why  # asked for explicitly: done, with the warning
    assert resolve_inference_precision("fp32")[0] == "fp32"


def test_bf16_sampling_keeps_a_float32_state_and_fp32_again_is_exact():
    model = _tiny_action_model()
    cognition, noise = _inputs(model)
    fp32 = model.sample(cognition, noise=noise)
    model.set_compute_dtype(torch.bfloat16)
    bf16 = model.sample(cognition, noise=noise)
    assert bf16.dtype == torch.float32
    assert all(p.dtype == torch.float32 for p in model.parameters())  # the master weights are untouched
    deviation = float((bf16 - fp32).abs().max())
    assert 0 < deviation < 0.1, deviation  # bf16 rounding, not another function
    model.set_compute_dtype(torch.float32)
    assert torch.equal(model.sample(cognition, noise=noise), fp32)
    with pytest.raises(ValueError, match="float16"):
        model.set_compute_dtype(torch.float16)


def test_the_bf16_copy_follows_the_float32_weights_when_they_change():
    model = _tiny_action_model()
    model.set_compute_dtype(torch.bfloat16)
    cognition, noise = _inputs(model)
    before = model.sample(cognition, noise=noise)
    with torch.no_grad():
        model.net.final_layer.linear.weight.mul_(2.0)
    after = model.sample(cognition, noise=noise)
    fresh = _tiny_action_model()
    fresh.load_state_dict(model.state_dict())
    fresh.set_compute_dtype(torch.bfloat16)
    assert not torch.equal(before, after)
    assert torch.equal(after, fresh.sample(cognition, noise=noise))


def test_the_small_model_in_bf16_runs_its_backbone_in_bf16_and_stays_close(image):
    fp32 = build_small_policy(seed=2, config=SMALL)
    bf16 = build_small_policy(seed=2, config=SMALL)
    for p in (fp32, bf16):
        with torch.no_grad():
            p.action_model.net.final_layer.linear.weight.normal_(0, 0.05, generator=torch.Generator().manual_seed(0))
    note = apply_inference_precision(bf16, "bf16")
    assert note.startswith("bf16")
    seen = []
    bf16.backbone.cnn[0].register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    cognition = bf16.cognition([image], ["open the drawer"])
    assert seen == [torch.bfloat16] and cognition.dtype == torch.float32
    a = fp32.predict_action(image, "open the drawer", seed=0)[1]
    b = bf16.predict_action(image, "open the drawer", seed=0)[1]
    assert np.abs(a[:, :6] - b[:, :6]).max() < 0.1


def test_the_yaml_key_reaches_an_in_process_model_and_a_bad_value_is_named(tmp_path, image):
    model = build_small_policy(seed=0, config=SMALL)
    path = save_small_policy(model, tmp_path / "small.pt")
    loaded = load_robot_config("realman_sim")
    for precision, dtype in (("bf16", torch.bfloat16), ("fp32", torch.float32)):
        pol = loaded.config.policy.model_copy(update={"source": "small_model", "checkpoint": str(path),
                                                      "precision": precision})
        client = make_policy_client(loaded, loaded.config.model_copy(update={"policy": pol}), None, None, None)
        try:
            assert client.policy.action_model.compute_dtype == dtype and client.policy.backbone_dtype == dtype
        finally:
            client.close()
    yaml_text = load_robot_config("realman_sim").path.read_text()
    text, replaced = re.subn(r"^  precision: .*$", "  precision: half", yaml_text, count=1, flags=re.M)
    assert replaced == 1  # the profile names its precision (auto)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(Exception, match="precision"):
        load_robot_config(str(bad))


def test_the_precision_note_is_said_once_per_process_for_every_policy_built(tmp_path, capsys, monkeypatch):
    import runtime.app as app  # its record of the notes said, emptied for this test

    monkeypatch.setattr(app, "_PRECISION_NOTES_SAID", set())
    path = save_small_policy(build_small_policy(seed=0, config=SMALL), tmp_path / "small.pt")
    loaded = load_robot_config("realman_sim")
    pol = loaded.config.policy.model_copy(update={"source": "small_model", "checkpoint": str(path),
                                                  "precision": "bf16"})
    for _ in range(3):  # as a cogact-eval worker does, one policy per attempt
        client = make_policy_client(loaded, loaded.config.model_copy(update={"policy": pol}), None, None, None)
        try:
            assert client.policy.action_model.compute_dtype == torch.bfloat16  # applied every time
        finally:
            client.close()
    assert capsys.readouterr().err.count("policy.precision bf16: bf16") == 1


def test_cogact_serve_refuses_precision_for_the_scripted_expert(capsys):
    assert serve_main(["--scripted", "franka_sim", "--precision", "bf16"]) == 2
    assert "--precision" in capsys.readouterr().err


def test_bench_policy_prints_the_bf16_rows_against_fp32(capsys, tmp_path):
    from policy.bench.suite import main

    model = build_small_policy(seed=0, config=SMALL)
    with torch.no_grad():  # random init zeroes the DiT's output layer: every chunk would be the same
        model.action_model.net.final_layer.linear.weight.normal_(0, 0.05, generator=torch.Generator().manual_seed(0))
    small = save_small_policy(model, tmp_path / "s.pt")
    assert main(["--models", "DiT-S", "--repeats", "1", "--warmup", "0", "--threads", "1", "--precision", "bf16",
                 "--small-model", str(small), "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "reduced precision: --precision bf16 -> bf16" in out
    rows = [ln.split() for ln in out.splitlines()[out.splitlines().index(next(
        ln for ln in out.splitlines() if ln.startswith("reduced precision"))):] if ln.startswith(("DiT-S", "small"))]
    assert [r[0] for r in rows] == ["DiT-S", "small"]
    for r in rows:  # the ratio is printed to 2 decimals: 0.24x for 0.235 is 2.1 % off, so allow the rounding too
        fp32_med, bf16_med, ratio, max_dev = float(r[1]), float(r[3]), float(r[5].rstrip("x")), float(r[6])
        assert fp32_med > 0 and bf16_med > 0 and ratio == pytest.approx(fp32_med / bf16_med, rel=0.02, abs=0.006)
        assert 0 < max_dev < 0.5
    import json
    saved = json.loads((tmp_path / "r.json").read_text())["precision"]
    assert saved["resolved"] == "bf16" and saved["models"][0]["deviation_inputs"] == 8


def test_without_onednn_bf16_the_packed_linear_is_plain_f_linear(monkeypatch):
    """An AVX2-only CPU (no AVX512, no AVX-NE-CONVERT): oneDNN has no bf16 linear there and its reorder raises, so
    nothing is packed and the bf16 sampler runs F.linear (it crashed with mkldnn_reorder_linear_weight before)."""
    import policy.action_model.packed_linear as pl

    monkeypatch.setattr(pl, "onednn_bf16_supported", lambda: False)
    torch.manual_seed(0)
    linear = torch.nn.Linear(64, 256).to(torch.bfloat16).requires_grad_(False)
    packed = pl.PackedLinear(linear, rows=34)
    assert packed.onednn is None and packed.packed is None and not packed.fuses_gelu
    x = torch.randn(34, 64).to(torch.bfloat16)
    assert torch.equal(packed(x), torch.nn.functional.linear(x, linear.weight, linear.bias))


def test_the_packed_bf16_linear_equals_f_linear_and_fuses_gelu():
    from policy.action_model.packed_linear import PackedLinear, onednn_bf16_packing_available

    torch.manual_seed(0)
    linear = torch.nn.Linear(64, 256).to(torch.bfloat16).requires_grad_(False)
    if not onednn_bf16_packing_available(linear.weight):
        pytest.skip("torch has no oneDNN bf16 linear packing here")
    packed = PackedLinear(linear, rows=34)
    x = torch.randn(34, 64).to(torch.bfloat16)
    plain = torch.nn.functional.linear(x, linear.weight, linear.bias)
    assert packed.fuses_gelu and torch.equal(packed(x), plain)
    fused = packed.linear_gelu_tanh(x).float()
    expected = torch.nn.functional.gelu(plain.float(), approximate="tanh")
    assert float((fused - expected).abs().max()) <= 2 ** -7 * float(expected.abs().max())  # bf16 rounding
    other_rows = torch.randn(5, 64).to(torch.bfloat16)
    assert torch.equal(packed(other_rows), torch.nn.functional.linear(other_rows, linear.weight, linear.bias))
    with pytest.raises(ValueError, match="row count"):
        packed.linear_gelu_tanh(other_rows)
