"""The small backbone's two conditioning paths: instruction FiLM of the CNN (word order kept) and spatial-softmax
keypoints on the cognition token; files written before them load as they were trained."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.small_backbone import (
    SmallPolicyConfig,
    build_small_policy,
    hash_words,
    load_small_policy,
    save_small_policy,
    spatial_softmax_keypoints,
)

CONDITIONED = SmallPolicyConfig(image_size=64, cnn_channels=(16, 32, 48, 64), width=64, text_buckets=512,
                                fusion_layers=1, action_hidden_size=64, action_depth=2, action_num_heads=4,
                                film_words=8, film_dim=8, keypoints=True)


def _ids(policy, *instructions: str) -> torch.Tensor:
    return policy.encode_instructions(list(instructions))[0]


def test_spatial_softmax_finds_a_peak_at_its_image_coordinates():
    features = torch.zeros(1, 2, 8, 8)
    features[0, 0, 2, 5] = 50.0  # row 2 (y), column 5 (x)
    features[0, 1, 7, 0] = 50.0
    kp = spatial_softmax_keypoints(features)
    grid = np.linspace(-1.0, 1.0, 8)
    assert kp.shape == (1, 4)
    np.testing.assert_allclose(kp[0].numpy(), [grid[5], grid[0], grid[2], grid[7]], atol=1e-4)  # x0, x1, y0, y1
    flat = spatial_softmax_keypoints(torch.zeros(1, 1, 8, 8))  # no preference: the image centre
    np.testing.assert_allclose(flat[0].numpy(), [0.0, 0.0], atol=1e-6)


def test_film_starts_as_the_identity_and_keeps_word_order_once_trained(image):
    policy = build_small_policy(seed=1, config=CONDITIONED)
    film = policy.backbone.film
    ids = _ids(policy, "put the red block on the blue plate", "put the blue block on the red plate")
    assert all(torch.count_nonzero(g) == 0 and torch.count_nonzero(b) == 0 for g, b in film(ids))
    with torch.no_grad():
        film.mlp[-1].weight.normal_(0, 0.1, generator=torch.Generator().manual_seed(0))
    gammas = film(ids)[0][0]
    assert gammas.shape == (2, 16, 1, 1)
    assert not torch.allclose(gammas[0], gammas[1])  # same words, other order: other modulation
    a = policy.cognition([image], ["put the red block on the blue plate"])
    b = policy.cognition([image], ["put the blue block on the red plate"])
    assert not torch.allclose(a, b)
    long = "put the red block on the blue plate and then wave at the camera twice please"
    assert len(hash_words(long, 512, 32)) > CONDITIONED.film_words
    assert torch.isfinite(policy.cognition([image], [long])).all()  # words past film_words reach fusion only


def test_keypoints_move_the_cognition_token_with_the_image(image):
    policy = build_small_policy(seed=2, config=CONDITIONED)
    off = build_small_policy(seed=2, config=SmallPolicyConfig(**{**CONDITIONED.__dict__, "keypoints": False}))
    assert policy.backbone.keypoint_proj is not None and off.backbone.keypoint_proj is None
    shifted = np.roll(image, 40, axis=1)
    assert not torch.allclose(policy.cognition([image], ["open the drawer"]),
                              policy.cognition([shifted], ["open the drawer"]))


def test_a_file_written_before_the_options_loads_without_them(tmp_path, image):
    legacy = SmallPolicyConfig(**{**CONDITIONED.__dict__, "film_words": 0, "keypoints": False})
    policy = build_small_policy(seed=3, config=legacy)
    path = save_small_policy(policy, tmp_path / "old.pt")
    blob = torch.load(path, weights_only=True)
    for key in ("film_words", "film_dim", "keypoints"):
        blob["config"].pop(key)
    torch.save(blob, path)
    loaded = load_small_policy(path)
    assert loaded.config.film_words == 0 and loaded.config.keypoints is False
    assert loaded.backbone.film is None and loaded.backbone.keypoint_proj is None
    noise = np.random.default_rng(0).standard_normal((16, 7)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict_action(image, "open the drawer", noise=noise)[1],
                                  policy.predict_action(image, "open the drawer", noise=noise)[1])


def test_new_models_have_both_options_on_by_default():
    cfg = SmallPolicyConfig()
    assert cfg.film_words > 0 and cfg.keypoints
    with pytest.raises(TypeError):
        SmallPolicyConfig.from_dict({**cfg.__dict__, "no_such_option": 1})
