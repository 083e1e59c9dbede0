"""Tiny CogACT: save in the released layout, load back, identical outputs for the same seed / noise."""

from __future__ import annotations

import json

import numpy as np
import torch

from policy.vla.checkpoint import load_cogact, save_checkpoint_dir
from runtime.contracts.policy import Policy


def test_saved_layout_matches_release(tiny_model, tmp_path):
    out = save_checkpoint_dir(tiny_model, tmp_path / "ck", config={"vla": {"base_vlm": "tiny-dinosiglip-test"}})
    pts = list((out / "checkpoints").glob("*.pt"))
    assert len(pts) == 1
    blob = torch.load(pts[0], weights_only=True)
    assert sorted(blob["model"]) == ["action_model", "llm_backbone", "projector", "vision_backbone"]
    vision, llm = blob["model"]["vision_backbone"], blob["model"]["llm_backbone"]
    assert all(k.startswith(("dino_featurizer.", "siglip_featurizer.")) for k in vision)
    assert any(k.startswith("dino_featurizer.blocks.") for k in vision)
    assert any(k.startswith("siglip_featurizer.blocks.") for k in vision)
    assert all(k.startswith(("llm.model.", "llm.lm_head.")) for k in llm)
    assert "llm.model.layers.1.self_attn.q_proj.weight" in llm and "llm.lm_head.weight" in llm
    assert sorted(blob["model"]["projector"]) == [f"projector.{i}.{p}" for i in (0, 2, 4) for p in ("bias", "weight")]
    assert all(k.startswith("net.") for k in blob["model"]["action_model"])
    config = json.loads((out / "config.json").read_text())
    assert config["vla"]["base_vlm"] == "tiny-dinosiglip-test"
    assert json.loads((out / "dataset_statistics.json").read_text()).keys() == tiny_model.statistics.keys()


def test_load_gives_identical_outputs(tiny_model, image, tmp_path):
    save_checkpoint_dir(tiny_model, tmp_path / "ck")
    loaded = load_cogact(tmp_path / "ck")
    for name, tensor in tiny_model.state_dict().items():
        assert torch.equal(tensor, loaded.state_dict()[name]), name

    instr = "Pick up the red block"
    torch.testing.assert_close(loaded.cognition([image], [instr]), tiny_model.cognition([image], [instr]),
                               rtol=0, atol=0)
    a0, n0 = tiny_model.predict_action(image, instr, unnorm_key="bridge_orig", seed=11)
    a1, n1 = loaded.predict_action(image, instr, unnorm_key="bridge_orig", seed=11)
    np.testing.assert_array_equal(n0, n1)
    np.testing.assert_array_equal(a0, a1)
    noise = np.random.default_rng(5).standard_normal((16, 7)).astype(np.float32)
    b0, m0 = tiny_model.predict_action(image, instr, unnorm_key="fractal20220817_data", noise=noise)
    b1, m1 = loaded.predict_action(image, instr, unnorm_key="fractal20220817_data", noise=noise)
    np.testing.assert_array_equal(m0, m1)
    np.testing.assert_array_equal(b0, b1)
    assert a0.shape == (16, 7) and n0.shape == (16, 7) and np.isfinite(a0).all()
    assert set(np.unique(a0[:, 6])) <= {0.0, 1.0}  # gripper binarized
    assert np.all(np.abs(n0) <= 1.0)


def test_seed_and_noise_control_sampling(tiny_model, image):
    instr = "stack the cup into the bowl"
    _, n_a = tiny_model.predict_action(image, instr, unnorm_key="bridge_orig", seed=1)
    _, n_b = tiny_model.predict_action(image, instr, unnorm_key="bridge_orig", seed=1)
    _, n_c = tiny_model.predict_action(image, instr, unnorm_key="bridge_orig", seed=2)
    np.testing.assert_array_equal(n_a, n_b)
    assert not np.array_equal(n_a, n_c)
    # the seed's noise is N(0, I) drawn on the CPU: passing the same tensor explicitly gives the same chunk
    noise = torch.randn(1, 16, 7, generator=torch.Generator().manual_seed(1))
    _, n_d = tiny_model.predict_action(image, instr, unnorm_key="bridge_orig", noise=noise[0])
    np.testing.assert_array_equal(n_a, n_d)


def test_ema_weights_load_when_requested(tiny_model, image, tmp_path):
    save_checkpoint_dir(tiny_model, tmp_path / "ck", include_ema=True)
    blob = torch.load(next((tmp_path / "ck" / "checkpoints").glob("*.pt")), weights_only=True)
    ema = {k: v + 0.01 for k, v in blob["model"]["action_model"].items()}
    blob["model"]["ema_diffusion"] = ema
    torch.save(blob, next((tmp_path / "ck" / "checkpoints").glob("*.pt")))
    loaded = load_cogact(tmp_path / "ck", use_ema=True)
    torch.testing.assert_close(loaded.action_model.net.x_embedder.linear.weight, ema["net.x_embedder.linear.weight"])


def test_batch_matches_single_with_padding(tiny_model, image):
    """Right-padded batches: the cognition token is each sequence's own EOS, unaffected by the others' lengths."""
    short, long = "open the drawer", "put the spoon on the towel and then close the top drawer slowly"
    flipped = np.ascontiguousarray(image[:, ::-1])
    batch = tiny_model.cognition([image, flipped], [short, long])
    torch.testing.assert_close(batch[0], tiny_model.cognition([image], [short])[0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(batch[1], tiny_model.cognition([flipped], [long])[0], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(batch[0], batch[1])
    unnorm, norm = tiny_model.predict_action_batch([image, flipped], [short, long], unnorm_key="bridge_orig", seed=0)
    assert unnorm.shape == norm.shape == (2, 16, 7)


def test_bf16_backbone_keeps_fp32_action_module(tokenizer, statistics, image):
    from policy.vla.config import tiny_architecture
    from policy.vla.model import CogACT

    torch.manual_seed(0)
    model = CogACT(tiny_architecture(vocab_size=len(tokenizer)), tokenizer, statistics).eval()
    model.set_precision("cpu", torch.bfloat16)
    assert model.llm_backbone.llm.model.layers[0].self_attn.q_proj.weight.dtype == torch.bfloat16
    assert model.vision_backbone.dino_featurizer.patch_embed.proj.weight.dtype == torch.bfloat16
    assert model.action_model.net.x_embedder.linear.weight.dtype == torch.float32
    assert model.llm_backbone.llm.model.rotary_emb.inv_freq.dtype == torch.float32
    cognition = model.cognition([image], ["pick up the red block"])
    assert cognition.dtype == torch.float32 and torch.isfinite(cognition).all()
    actions, _ = model.predict_action(image, "pick up the red block", unnorm_key="bridge_orig", seed=0)
    assert np.isfinite(actions).all()


def test_full_model_satisfies_policy_protocol(tiny_model, image):
    assert isinstance(tiny_model, Policy)
    assert tiny_model.unnorm_keys == ("fractal20220817_data", "bridge_orig")
    actions, normalized = tiny_model.predict(image, "pick up the red block", "bridge_orig")
    assert actions.shape == normalized.shape == (16, 7)


def test_describe_checkpoint(tiny_model, tmp_path):
    from policy.vla.checkpoint import describe_checkpoint

    save_checkpoint_dir(tiny_model, tmp_path / "ck")
    info = describe_checkpoint(tmp_path / "ck")
    assert info["base_vlm"] == "tiny-dinosiglip-test" and info["weights"] == "cogact.pt" and not info["has_ema"]
    assert info["unnorm_keys"] == ["bridge_orig", "fractal20220817_data"]
    assert info["parts"]["projector"] == sum(p.numel() for p in tiny_model.projector.parameters())
    assert info["action_model"] == "custom (2 blocks, width 64)"
