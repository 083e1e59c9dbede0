"""Loader errors: every broken checkpoint directory gets a message that names the problem."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from policy.cogact_policy import UnknownUnnormKey
from policy.vla.checkpoint import CheckpointError, load_cogact, save_checkpoint_dir


@pytest.fixture(scope="module")
def saved(tiny_model, tmp_path_factory):
    return save_checkpoint_dir(tiny_model, tmp_path_factory.mktemp("saved") / "ck")


@pytest.fixture
def ck(saved, tmp_path):
    """A fresh, writable copy of a valid checkpoint directory."""
    return shutil.copytree(saved, tmp_path / "ck")


def _pt(ck):
    return next((ck / "checkpoints").glob("*.pt"))


def _rewrite(ck, edit):
    blob = torch.load(_pt(ck), weights_only=True)
    edit(blob)
    torch.save(blob, _pt(ck))


def test_missing_directory(tmp_path):
    with pytest.raises(CheckpointError, match="checkpoint directory not found"):
        load_cogact(tmp_path / "nope")


def test_missing_config(ck):
    (ck / "config.json").unlink()
    with pytest.raises(CheckpointError, match="config.json not found"):
        load_cogact(ck)


def test_config_not_json(ck):
    (ck / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_cogact(ck)


def test_config_without_base_vlm(ck):
    (ck / "config.json").write_text(json.dumps({"vla": {"type": "x"}}))
    with pytest.raises(CheckpointError, match='"vla" object with "base_vlm"'):
        load_cogact(ck)


def test_unknown_base_vlm(ck):
    (ck / "config.json").write_text(json.dumps({"vla": {"base_vlm": "prism-clip-336px+13b"}}))
    with pytest.raises(CheckpointError, match=r"base_vlm 'prism-clip-336px\+13b' unknown; known: prism-dinosiglip"):
        load_cogact(ck)


def test_missing_statistics(ck):
    (ck / "dataset_statistics.json").unlink()
    with pytest.raises(CheckpointError, match="dataset_statistics.json not found"):
        load_cogact(ck)


def test_no_checkpoints_folder(ck):
    shutil.rmtree(ck / "checkpoints")
    with pytest.raises(CheckpointError, match="no checkpoints/ folder"):
        load_cogact(ck)


def test_zero_or_two_weight_files(ck):
    shutil.copy(_pt(ck), ck / "checkpoints" / "second.pt")
    with pytest.raises(CheckpointError, match=r"exactly one \*.pt file, found 2 \(cogact.pt, second.pt\)"):
        load_cogact(ck)
    for f in (ck / "checkpoints").glob("*.pt"):
        f.unlink()
    with pytest.raises(CheckpointError, match=r"found 0 \(none\)"):
        load_cogact(ck)


def test_not_a_torch_file(ck):
    _pt(ck).write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot be read as a torch checkpoint"):
        load_cogact(ck)


def test_wrong_top_level_layout(ck):
    blob = torch.load(_pt(ck), weights_only=True)
    torch.save(blob["model"], _pt(ck))  # parts at the top instead of under "model"
    with pytest.raises(CheckpointError, match=r'wrong layout, expected \{"model": \{...\}\} at the top'):
        load_cogact(ck)


def test_missing_part(ck):
    _rewrite(ck, lambda b: b["model"].pop("projector"))
    with pytest.raises(CheckpointError, match=r"lacks \['projector'\]"):
        load_cogact(ck)


def test_missing_and_unexpected_keys_are_named(ck):
    def edit(blob):
        llm = blob["model"]["llm_backbone"]
        llm["llm.model.layers.7.mlp.up_proj.weight"] = llm["llm.model.layers.1.mlp.up_proj.weight"]
        del llm["llm.model.layers.1.mlp.up_proj.weight"]

    _rewrite(ck, edit)
    with pytest.raises(CheckpointError) as info:
        load_cogact(ck)
    msg = str(info.value)
    assert msg.startswith("llm_backbone: state dict does not match the model")
    assert "missing keys: llm.model.layers.1.mlp.up_proj.weight" in msg
    assert "unexpected keys: llm.model.layers.7.mlp.up_proj.weight" in msg


def test_unprefixed_vision_keys(ck):
    def edit(blob):
        blob["model"]["vision_backbone"] = {k.split(".", 1)[1] if k.startswith("dino") else k: v
                                            for k, v in blob["model"]["vision_backbone"].items()}

    _rewrite(ck, edit)
    with pytest.raises(CheckpointError, match=r"vision_backbone: .*missing keys: dino_featurizer\..*unexpected keys"):
        load_cogact(ck)


def test_shape_mismatch_is_named(ck):
    def edit(blob):
        w = blob["model"]["projector"]["projector.4.weight"]
        blob["model"]["projector"]["projector.4.weight"] = w[:, :-1].clone()

    _rewrite(ck, edit)
    with pytest.raises(CheckpointError, match=r"projector: shape mismatch: projector.4.weight \(64, 63\) vs model \(64, 64\)"):
        load_cogact(ck)


def test_ema_requested_but_absent(ck):
    with pytest.raises(CheckpointError, match="use_ema requested but the checkpoint has no 'ema_diffusion'"):
        load_cogact(ck, use_ema=True)


def test_action_model_type_conflict(ck):
    with pytest.raises(CheckpointError, match="action_model_type 'DiT-L' requested, config.json records 'DiT-S'"):
        load_cogact(ck, action_model_type="DiT-L")


def test_missing_tokenizer(ck):
    shutil.rmtree(ck / "tokenizer")
    with pytest.raises(CheckpointError, match="no tokenizer found .*meta-llama/Llama-2-7b-hf .*tokenizer.model.*"
                                              "cogact-serve --tokenizer DIR.*policy.tokenizer"):
        load_cogact(ck)
    with pytest.raises(FileNotFoundError, match="tokenizer directory not found"):
        load_cogact(ck, tokenizer_path=ck / "elsewhere")


def test_unknown_unnorm_key_lists_known(tiny_model, image):
    with pytest.raises(UnknownUnnormKey, match="'kuka' not in .*; known: bridge_orig, fractal20220817_data"):
        tiny_model.predict_action(image, "pick up the block", unnorm_key="kuka")
    with pytest.raises(UnknownUnnormKey, match="unnorm_key is required .*known: bridge_orig, fractal20220817_data"):
        tiny_model.predict_action(image, "pick up the block")


def test_bad_inputs_are_named(tiny_model, image):
    with pytest.raises(ValueError, match="instruction is empty"):
        tiny_model.predict_action(image, "   ", unnorm_key="bridge_orig")
    with pytest.raises(ValueError, match=r"H x W x 3 RGB, got shape \(10, 10\)"):
        tiny_model.predict_action(np.zeros((10, 10), np.uint8), "go", unnorm_key="bridge_orig")
    with pytest.raises(ValueError, match="must be uint8, got dtype float64"):
        tiny_model.predict_action(np.zeros((10, 10, 3)), "go", unnorm_key="bridge_orig")
    with pytest.raises(ValueError, match=r"noise must be \(1, 16, 7\)"):
        tiny_model.predict_action(image, "go", unnorm_key="bridge_orig", noise=np.zeros((8, 7), np.float32))
    with pytest.raises(ValueError, match="noise contains non-finite values"):
        tiny_model.predict_action(image, "go", unnorm_key="bridge_orig", noise=np.full((16, 7), np.nan, np.float32))
    with pytest.raises(ValueError, match="ddim_steps must be in 1..100, got 0"):
        tiny_model.predict_action(image, "go", unnorm_key="bridge_orig", ddim_steps=0)


def test_legacy_rotary_buffers_in_the_checkpoint_are_ignored(ck, tiny_model):
    def edit(blob):
        blob["model"]["llm_backbone"]["llm.model.layers.0.self_attn.rotary_emb.inv_freq"] = torch.ones(8)

    _rewrite(ck, edit)
    loaded = load_cogact(ck)
    torch.testing.assert_close(loaded.llm_backbone.llm.model.rotary_emb.inv_freq,
                               tiny_model.llm_backbone.llm.model.rotary_emb.inv_freq)


def test_malformed_recorded_architecture(ck):
    config = json.loads((ck / "config.json").read_text())
    del config["cogact_robot"]["architecture"]["llm"]
    (ck / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match=r"\"architecture\"\]: malformed architecture block: 'llm'"):
        load_cogact(ck)


def test_too_long_prompt_is_refused(tiny_model, image):
    with pytest.raises(ValueError, match="image tokens exceeds the LLM's 512 positions"):
        tiny_model.predict_action(image, "zq " * 300, unnorm_key="bridge_orig")
    with pytest.raises(ValueError, match="more than 1000"):
        tiny_model.predict_action(image, "a" * 1001, unnorm_key="bridge_orig")


def test_a_tokenizer_given_beside_the_checkpoint_loads_it(ck, tmp_path, image):
    tokenizer = shutil.move(ck / "tokenizer", tmp_path / "llama_tokenizer")
    model = load_cogact(ck, tokenizer_path=tokenizer)
    assert np.isfinite(model.predict_action(image, "pick up the block", unnorm_key="bridge_orig")).all()


def test_a_tokenizer_of_another_vocabulary_is_refused(ck, tmp_path):
    from policy.vla.tiny_tokenizer import build_tiny_tokenizer

    build_tiny_tokenizer(tmp_path / "smaller", vocab_size=200)  # 201 with <PAD> -> 256 rows; the checkpoint has 320
    with pytest.raises(CheckpointError, match=r"does not fit this checkpoint: it has 201 tokens with <PAD> .*"
                                              r"padded to 256 embedding rows; the checkpoint's LLM has 320 rows"):
        load_cogact(ck, tokenizer_path=tmp_path / "smaller")
    build_tiny_tokenizer(tmp_path / "near", vocab_size=260)  # same 320 rows, but <PAD> is id 260, not 263
    with pytest.raises(CheckpointError, match=r"\(<PAD> id 260\), padded to 320 .* <PAD> id 263"):
        load_cogact(ck, tokenizer_path=tmp_path / "near")


def test_the_released_vocabulary_rule():
    from policy.vla.config import FULL_7B
    from policy.vla.tokenizer_fit import check_tokenizer_fits, padded_vocabulary

    assert padded_vocabulary(32001) == 32064 == FULL_7B.llm.vocab_size
    check_tokenizer_fits(32001, 32000, FULL_7B.llm, "llama2")  # LLaMA-2's 32000 + <PAD>: fits
    with pytest.raises(ValueError, match="<PAD> id 0"):
        check_tokenizer_fits(32001, 0, FULL_7B.llm, "other")  # same size, pad elsewhere: another tokenizer
    with pytest.raises(ValueError, match="padded to 32128 embedding rows"):
        check_tokenizer_fits(32065, 32064, FULL_7B.llm, "bigger")


def test_vision_backbone_is_optional_given_local_tower_weights(tiny_model, ck, tmp_path, image):
    towers = tmp_path / "towers.pt"
    torch.save(tiny_model.vision_backbone.state_dict(), towers)
    _rewrite(ck, lambda blob: blob["model"].pop("vision_backbone"))
    with pytest.raises(CheckpointError, match="no vision_backbone weights .*timm-pretrained.*pass vision_weights="):
        load_cogact(ck)
    with pytest.raises(CheckpointError, match="vision_weights file not found"):
        load_cogact(ck, vision_weights=tmp_path / "nope.pt")
    model = load_cogact(ck, vision_weights=towers)
    torch.manual_seed(0)
    got = model.predict_action(image, "pick up the block", unnorm_key="bridge_orig")
    torch.manual_seed(0)
    want = tiny_model.predict_action(image, "pick up the block", unnorm_key="bridge_orig")
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_action_model_is_optional_for_fine_tuning_only(ck):
    _rewrite(ck, lambda blob: blob["model"].pop("action_model"))
    with pytest.raises(CheckpointError, match="no action_model weights .*serving refuses"):
        load_cogact(ck)
    model = load_cogact(ck, new_action_model=True)
    params = list(model.action_model.parameters())
    assert params and all(not p.is_meta and torch.isfinite(p).all() for p in params)
    assert model.action_model.net.final_layer.linear.weight.abs().sum() == 0  # the DiT's own initialisation
