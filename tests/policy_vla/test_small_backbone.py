"""Small CPU cognition backbone: (16, 7) finite chunks, determinism with a seed, single-file save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.cogact_policy import UnknownUnnormKey
from runtime.contracts.policy import Policy
from policy.small_backbone import (
    SmallPolicyConfig,
    build_small_policy,
    hash_words,
    load_small_policy,
    save_small_policy,
)

SMALL = SmallPolicyConfig(image_size=64, cnn_channels=(16, 32, 48, 64), width=64, text_buckets=512,
                          fusion_layers=1, action_hidden_size=64, action_depth=2, action_num_heads=4)


@pytest.fixture(scope="module")
def small():
    policy = build_small_policy(seed=3, config=SMALL)
    with torch.no_grad():  # a non-zero final layer so chunks depend on the cognition feature
        policy.action_model.net.final_layer.linear.weight.normal_(0, 0.05, generator=torch.Generator().manual_seed(0))
    return policy


def test_default_policy_predicts_a_finite_chunk(image):
    policy = build_small_policy(seed=0)
    actions, normalized = policy.predict_action(image, "pick up the red block", seed=0)
    assert actions.shape == normalized.shape == (16, 7)
    assert np.isfinite(actions).all() and np.all(np.abs(normalized) <= 1)
    stats = policy.statistics["sim_default"]["action"]
    assert np.all(actions[:, :6] >= np.array(stats["q01"][:6]) - 1e-7)
    assert np.all(actions[:, :6] <= np.array(stats["q99"][:6]) + 1e-7)
    assert set(np.unique(actions[:, 6])) <= {0.0, 1.0}
    assert isinstance(policy, Policy)
    assert policy.predict(image, "pick up the red block")[0].shape == (16, 7)


def test_deterministic_with_seed_and_same_weights_for_same_build_seed(small, image):
    a1, n1 = small.predict_action(image, "open the drawer", seed=5)
    a2, n2 = small.predict_action(image, "open the drawer", seed=5)
    _, n3 = small.predict_action(image, "open the drawer", seed=6)
    np.testing.assert_array_equal(n1, n2)
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(n1, n3)
    again = build_small_policy(seed=3, config=SMALL)
    other = build_small_policy(seed=4, config=SMALL)
    sd, sd_again, sd_other = small.backbone.state_dict(), again.backbone.state_dict(), other.backbone.state_dict()
    assert all(torch.equal(sd[k], sd_again[k]) for k in sd)
    assert not all(torch.equal(sd[k], sd_other[k]) for k in sd)


def test_cognition_depends_on_image_and_instruction(small, image):
    base = small.cognition([image], ["open the drawer"])
    assert base.shape == (1, 1, 64)
    assert not torch.allclose(base, small.cognition([image], ["close the drawer"]))
    assert not torch.allclose(base, small.cognition([image[::-1].copy()], ["open the drawer"]))
    batch = small.cognition([image, image], ["open the drawer", "put the spoon on the towel near the bowl"])
    torch.testing.assert_close(batch[0], base[0], rtol=1e-5, atol=1e-5)  # word padding is masked out


def test_save_and_load_single_file(small, image, tmp_path):
    path = save_small_policy(small, tmp_path / "small.pt")
    loaded = load_small_policy(path)
    assert loaded.config == small.config and loaded.unnorm_keys == small.unnorm_keys
    noise = np.random.default_rng(1).standard_normal((16, 7)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict_action(image, "open the drawer", noise=noise)[1],
                                  small.predict_action(image, "open the drawer", noise=noise)[1])


def test_load_errors(tmp_path, small):
    with pytest.raises(FileNotFoundError, match="small policy file not found"):
        load_small_policy(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(ValueError, match="cannot be read as a torch file"):
        load_small_policy(tmp_path / "junk.pt")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a small-policy file"):
        load_small_policy(tmp_path / "other.pt")
    path = save_small_policy(small, tmp_path / "s.pt")
    blob = torch.load(path, weights_only=True)
    blob["state_dict"].pop("backbone.word_embed.weight")
    torch.save(blob, path)
    with pytest.raises(ValueError, match=r"missing \['backbone.word_embed.weight'\]"):
        load_small_policy(path)


def test_training_loss_backpropagates(small, image):
    small.train()
    try:
        actions = torch.zeros(2, 16, 7)
        loss = small.loss([image, image], ["open the drawer", "close the drawer"], actions, repeated_diffusion_steps=2)
        loss.backward()
    finally:
        small.eval()
        small.zero_grad(set_to_none=True)
    assert torch.isfinite(loss)


def test_bad_inputs(small, image):
    with pytest.raises(ValueError, match="has no words"):
        small.predict_action(image, "?!")
    with pytest.raises(UnknownUnnormKey, match="'bridge_orig' not in .*known: sim_default"):
        small.predict_action(image, "open the drawer", unnorm_key="bridge_orig")
    assert hash_words("Open the DRAWER", 512, 2) == hash_words("open the", 512, 8)


def test_image_batch_forms(small, image):
    single = small.cognition(image, "open the drawer")
    torch.testing.assert_close(small.cognition(np.stack([image, image]), ["open the drawer"] * 2)[1], single[0])
    with pytest.raises(ValueError, match="need as many images as instructions"):
        small.cognition([image, image], ["open the drawer"])
    with pytest.raises(ValueError, match="images must be an image"):
        small.cognition("not an image", ["open the drawer"])
