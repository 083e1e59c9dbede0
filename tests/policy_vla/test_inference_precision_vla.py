"""policy.precision on a released-layout CogACT: the DiT samples in bf16, the backbone keeps the loader's dtype."""

from __future__ import annotations

import copy

import numpy as np
import torch

from policy.inference_precision import apply_inference_precision


def test_bf16_reaches_the_dit_of_a_released_model_and_leaves_its_backbone_alone(tiny_model, image):
    model = copy.deepcopy(tiny_model)  # the fixture is shared by the session
    backbone_dtype = model.backbone_dtype
    note = apply_inference_precision(model, "bf16")
    assert note.startswith("bf16")
    assert model.action_model.compute_dtype == torch.bfloat16 and model.backbone_dtype == backbone_dtype
    noise = np.random.default_rng(0).standard_normal((16, 7)).astype(np.float32)
    reduced = model.predict_action(image, "pick up the spoon", "bridge_orig", noise=noise)[0]
    reference = tiny_model.predict_action(image, "pick up the spoon", "bridge_orig", noise=noise)[0]
    assert np.isfinite(reduced).all() and not np.array_equal(reduced, reference)
    assert np.abs(reduced[:, :6] - reference[:, :6]).max() < 0.05  # unnormalized: bf16 rounding of small deltas
    apply_inference_precision(model, "fp32")
    np.testing.assert_array_equal(model.predict_action(image, "pick up the spoon", "bridge_orig", noise=noise)[0],
                                  reference)
