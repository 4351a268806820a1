"""The packed auxiliary passes (the default) against the masked layout: same readouts, same losses."""

from __future__ import annotations

import random

import torch
from fuse_fixtures import VALID, raw_batch

from lerobot_fuse.attention import Role, packed_prefixes, prefix_attention
from lerobot_fuse.generative import COMBINATIONS

EVERYTHING = frozenset({"visual", "tactile", "audio"})


def test_packed_prefixes_are_independent_blocks_with_their_own_positions():
    first = (torch.tensor([[True, False, True]]), torch.tensor([Role.CONTEXT, Role.CONTEXT, Role.READOUT]))
    second = (torch.tensor([[True, True]]), torch.tensor([Role.CONTEXT, Role.STATE]))
    attention, positions = packed_prefixes([first, second])
    assert attention.shape == (1, 5, 5)
    assert torch.equal(attention[0, :3, :3], prefix_attention(*first)[0])
    assert torch.equal(attention[0, 3:, 3:], prefix_attention(*second)[0])
    assert not attention[0, :3, 3:].any() and not attention[0, 3:, :3].any()
    assert positions.tolist() == [[0, 0, 1, 0, 1]]


def _batch(pre):
    batch = raw_batch(3, seed=4)
    batch[VALID] = torch.tensor([[1.0], [0.0], [1.0]])  # one sample without a microphone: masked per sample
    return pre(batch)


def test_packed_readouts_equal_the_masked_ones_for_every_combination(make_policy):
    policy, pre, _ = make_policy(optional_sensors=["audio"])
    model = policy.model.eval()
    batch = _batch(pre)
    passes = [EVERYTHING, *COMBINATIONS]
    with torch.no_grad():
        groups = model.observation_groups(batch)
        model.config.auxiliary_pass_layout = "masked"
        masked = model.readout_outputs(*groups, passes)
        model.config.auxiliary_pass_layout = "packed"
        packed = model.readout_outputs(*groups, passes)
    assert packed.shape == masked.shape == (8, 3, model.config.num_readout_tokens, model.backbone.width)
    torch.testing.assert_close(packed, masked, rtol=1e-5, atol=1e-5)
    # Each pass differs from the others (the check above would catch a pass read from the wrong block).
    assert not torch.allclose(packed[1], packed[2])


def _loss_and_grads(policy, batch, layout: str, combinations: int, seed: int):
    policy.config.auxiliary_pass_layout = layout
    policy.config.generative_combinations_per_step = combinations
    policy.model._rng = random.Random(seed)
    policy.zero_grad()
    size = batch["action"].shape[0]
    generator = torch.Generator().manual_seed(7)
    noise = torch.randn(size, policy.config.chunk_size, 7, generator=generator)
    time = torch.rand(size, generator=generator) * 0.9 + 0.05
    loss, info = policy.forward(batch, noise=noise, time=time)
    loss.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    return loss.detach(), info, grads


def test_efficient_and_faithful_modes_give_the_same_loss_when_every_combination_is_sampled(make_policy):
    policy, pre, _ = make_policy(optional_sensors=["audio"])
    batch = _batch(pre)
    faithful = _loss_and_grads(policy, batch, "masked", 7, seed=0)
    efficient = _loss_and_grads(policy, batch, "packed", 7, seed=0)
    torch.testing.assert_close(efficient[0], faithful[0], rtol=1e-5, atol=1e-6)
    for part in ("loss_bc", "loss_generative", "loss_contrastive"):
        assert abs(efficient[1][part] - faithful[1][part]) < 1e-5, part
    assert efficient[1]["loss_generative"] > 0 and efficient[1]["loss_contrastive"] > 0
    assert set(efficient[2]) == set(faithful[2])
    for name, grad in faithful[2].items():
        torch.testing.assert_close(efficient[2][name], grad, rtol=1e-4, atol=1e-6, msg=name)


def test_sampled_combinations_give_the_masked_layouts_loss(make_policy):
    policy, pre, _ = make_policy()
    batch = _batch(pre)
    drawn_everything = False
    for seed in range(4):
        drawn = random.Random(seed).sample(list(COMBINATIONS), 3)
        drawn_everything |= EVERYTHING in drawn  # then packed shares it with the contrastive pass
        masked = _loss_and_grads(policy, batch, "masked", 3, seed)[1]
        packed = _loss_and_grads(policy, batch, "packed", 3, seed)[1]
        assert abs(packed["loss_generative"] - masked["loss_generative"]) < 1e-5, seed
        assert abs(packed["loss_contrastive"] - masked["loss_contrastive"]) < 1e-5, seed
    assert drawn_everything
    # Fewer combinations is a different estimate of the generative loss, not the same number.
    every = _loss_and_grads(policy, batch, "packed", 7, 0)[1]["loss_generative"]
    assert abs(_loss_and_grads(policy, batch, "packed", 1, 0)[1]["loss_generative"] - every) > 1e-4
