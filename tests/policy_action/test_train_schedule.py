"""The learning-rate schedules and the weight average (policy/train_schedule.py), against their formulas."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from policy.train import TrainConfig
from policy.train_schedule import WeightAverage, ema_decay_at, learning_rate_at


def test_the_constant_schedule_is_the_base_rate_at_every_step():
    assert [learning_rate_at(t, 5, 2e-4) for t in range(1, 6)] == [2e-4] * 5


def test_the_cosine_schedule_warms_up_linearly_then_falls_to_zero_at_the_last_step():
    lr = [learning_rate_at(t, 110, 1.0, "cosine", warmup_steps=10) for t in range(1, 111)]
    assert lr[:10] == pytest.approx([t / 10 for t in range(1, 11)])  # 0.1 .. 1.0 over the warm-up
    assert lr[59] == pytest.approx(0.5)  # halfway through the decay (step 60 = 10 + 100 / 2)
    assert lr[-1] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in zip(lr[9:], lr[10:]))  # never rises after the warm-up
    assert learning_rate_at(1, 4, 1.0, "cosine") == pytest.approx(0.5 * (1 + math.cos(math.pi / 4)))


def test_bad_schedules_and_steps_are_refused_by_name():
    with pytest.raises(ValueError, match="lr_schedule must be one of constant, cosine, got 'linear'"):
        learning_rate_at(1, 10, 1e-4, "linear")
    with pytest.raises(ValueError, match=r"step must be in 1 \.\. 10, got 11"):
        learning_rate_at(11, 10, 1e-4)


def test_the_average_ramps_its_decay_and_follows_the_formula():
    assert ema_decay_at(1, 0.999) == pytest.approx(2 / 11)
    assert ema_decay_at(100_000, 0.999) == 0.999
    layer = nn.Linear(2, 1, bias=False)
    with torch.no_grad():
        layer.weight.fill_(1.0)
    average = WeightAverage(list(layer.parameters()), decay=0.5)
    expected = 1.0
    for step, value in enumerate((3.0, -1.0, 5.0), start=1):
        with torch.no_grad():
            layer.weight.fill_(value)
        average.update()
        d = ema_decay_at(step, 0.5)
        expected = d * expected + (1 - d) * value
        assert average.shadow[0] == pytest.approx(torch.full((1, 2), expected))


def test_swapped_in_holds_the_average_inside_and_restores_the_trained_weights_bit_for_bit():
    torch.manual_seed(0)
    layer = nn.Linear(3, 3).to(torch.bfloat16)
    average = WeightAverage(list(layer.parameters()), decay=0.9)
    with torch.no_grad():
        for p in layer.parameters():
            p.add_(1.0)
    average.update()
    trained = [p.detach().clone() for p in layer.parameters()]
    with average.swapped_in():
        inside = [p.detach().clone() for p in layer.parameters()]
        assert all(p.dtype == torch.bfloat16 for p in layer.parameters())
    assert all(torch.equal(a, s.to(torch.bfloat16)) for a, s in zip(inside, average.shadow))
    assert not all(torch.equal(a, b) for a, b in zip(inside, trained))
    assert all(torch.equal(p, t) for p, t in zip(layer.parameters(), trained))


def test_the_training_config_names_each_bad_schedule_setting(tmp_path):
    def config(**kw) -> TrainConfig:
        return TrainConfig(episodes=tmp_path, output=tmp_path / "out", steps=10, **kw)

    config(lr_schedule="cosine", warmup_steps=9, ema_decay=0.99).validate()
    for kw, message in (({"lr_schedule": "step"}, "lr_schedule must be one of constant, cosine, got 'step'"),
                        ({"lr_schedule": "cosine", "warmup_steps": 10}, r"warmup_steps must be in 0 \.\. steps - 1"),
                        ({"warmup_steps": 2}, "warmup_steps needs lr_schedule cosine"),
                        ({"ema_decay": 1.0}, r"ema_decay must be 0 \(off\) or in \(0, 1\), got 1.0"),
                        ({"ema_decay": -0.1}, "ema_decay must be 0"),
                        ({"ema_decay": 0.99, "grad_accum": 2}, "ema_decay is for the single-process loop")):
        with pytest.raises(ValueError, match=message):
            config(**kw).validate()
    with pytest.raises(ValueError, match="ema_decay must be in"):
        WeightAverage([], decay=1.5)
