"""The auxiliary pass layouts.

The packed passes (the default) against the masked layout: same readouts, same losses. The shared-camera
passes against a reference run of each pass alone with its camera tokens blind to the pass's sensors.
"""

from __future__ import annotations

import random

import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES, VALID, raw_batch

from lerobot_fuse.attention import (
    Role,
    batch_segments,
    concat_groups,
    position_ids,
    prefix_attention,
    shared_block_attention,
)
from lerobot_fuse.generative import COMBINATIONS

EVERYTHING = frozenset({"visual", "tactile", "audio"})


def _assert_same_gradient(actual: torch.Tensor, expected: torch.Tensor, name: str) -> None:
    """Equal up to float rounding: the error's norm within 2e-3 of the gradient's norm (+ 1e-6).

    The two layouts sum in another order, and the deep random audio ResNet (weight-standardised
    convolutions, GroupNorm) amplifies that: single entries differed by up to 2.7e-4 of the tensor's
    largest entry, which elementwise tolerances failed in CI (2026-12-17). Measured over three
    initialisations per backbone, the error's norm stays under 5e-4 of the gradient's (a quarter of
    this bound). A token leaking past its mask changes a gradient by far more.
    """
    error, size = float((actual - expected).norm()), float(expected.norm())
    assert error <= 2e-3 * size + 1e-6, f"{name}: gradient differs by {error:.3g} (norm {size:.3g})"


def _segment(length: int, batch: int = 2, width: int = 3, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    embeddings = torch.randn(batch, length, width, generator=generator)
    visible = torch.rand(batch, length, generator=generator) > 0.2
    roles = torch.full((length,), int(Role.CONTEXT))
    roles[-1] = int(Role.READOUT)
    return embeddings, visible, roles


def test_segments_of_similar_length_share_a_call_and_keep_their_own_mask_and_positions():
    segments = [_segment(length, seed=length) for length in (5, 9, 2, 8, 3)]
    calls = batch_segments(segments)
    # 9, 8 and 5 are at least half of 9; 3 and 2 go to a second call.
    assert [call.indices for call in calls] == [[1, 3, 0], [4, 2]]
    first = calls[0]
    assert first.embeddings.shape == (6, 9, 3) and first.attention.shape == (6, 9, 9)
    for k, index in enumerate(first.indices):
        embeddings, visible, roles = segments[index]
        length = embeddings.shape[1]
        rows = slice(2 * k, 2 * k + 2)
        assert torch.equal(first.embeddings[rows, :length], embeddings)
        assert not first.embeddings[rows, length:].any()
        assert torch.equal(first.attention[rows, :length, :length], prefix_attention(visible, roles))
        assert not first.attention[rows, :length, length:].any()  # nobody attends to the padding
        assert torch.equal(first.positions[rows, :length], position_ids(visible))


def test_shared_block_is_read_by_the_segments_that_see_it_and_reads_nobody():
    shared_visible = torch.tensor([[True, True, False]])
    shared_roles = torch.full((3,), int(Role.CONTEXT))
    sensor_then_readout = (torch.tensor([[True, True]]), torch.tensor([Role.CONTEXT, Role.READOUT]))
    attention, positions = shared_block_attention(
        (shared_visible, shared_roles), [sensor_then_readout, sensor_then_readout], [True, False]
    )
    assert attention.shape == (1, 7, 7)
    assert torch.equal(attention[0, :3, :3], prefix_attention(shared_visible, shared_roles)[0])
    assert not attention[0, :3, 3:].any()  # the shared block never sees a segment
    seen = torch.tensor([[1, 1, 0, 1, 0], [1, 1, 0, 1, 1]], dtype=torch.bool)
    assert torch.equal(attention[0, 3:5, :5], seen)  # sensor: cameras and itself; readout: everything
    assert not attention[0, 3:5, 5:].any() and not attention[0, 5:, 3:5].any()
    assert not attention[0, 5:, :3].any()  # the second segment does not read the shared block
    assert positions.tolist() == [[0, 1, 1, 2, 3, 0, 1]]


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
    # Same dropout draws in every layout (multi_task_dit's DiT keeps LeRobot's dropout of 0.1).
    torch.manual_seed(seed)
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
        _assert_same_gradient(efficient[2][name], grad, name)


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


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_shared_camera_passes_equal_separate_passes_whose_cameras_see_only_cameras(
    make_policy, backbone_type
):
    policy, pre, _ = make_policy(optional_sensors=["audio"])
    model = policy.model.eval()
    backbone = model.backbone
    batch = _batch(pre)
    passes = [EVERYTHING, *COMBINATIONS]
    with torch.no_grad():
        observation, sensors = model.observation_groups(batch)
        model.config.auxiliary_pass_layout = "shared_cameras"
        shared = model.readout_outputs(observation, sensors, passes)
        model.config.auxiliary_pass_layout = "packed"
        packed = model.readout_outputs(observation, sensors, passes)
        readouts = model.readouts.group(observation.batch_size)
        reference = []
        for shown in passes:
            # The pass alone, in the prefix order of `Backbone.prefix`, camera rows blind to other tokens.
            cameras = observation.cameras if "visual" in shown else []
            others = [g for name, g in sensors.items() if name in shown]
            state = [observation.state] if observation.state is not None else []
            embeddings, visible, roles = concat_groups([*cameras, *others, *state, readouts])
            attention = prefix_attention(visible, roles)
            camera_tokens = sum(g.tokens.shape[1] for g in cameras)
            attention[:, :camera_tokens, camera_tokens:] = False
            out = backbone.run_prefix(embeddings, attention, position_ids(visible))
            reference.append(out[:, -readouts.tokens.shape[1] :])
    reference = torch.stack(reference)
    torch.testing.assert_close(shared, reference, rtol=1e-5, atol=1e-5)
    # The layouts agree where no pass shows cameras with another sensor, and differ where one does.
    unchanged = [i for i, shown in enumerate(passes) if "visual" not in shown or shown == {"visual"}]
    changed = [i for i in range(len(passes)) if i not in unchanged]
    assert len(unchanged) == 4 and len(changed) == 4
    torch.testing.assert_close(shared[unchanged], packed[unchanged], rtol=1e-5, atol=1e-5)
    for i in changed:
        assert not torch.allclose(shared[i], packed[i], rtol=1e-4, atol=1e-4), passes[i]


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_packed_losses_equal_the_masked_ones_on_every_backbone(make_policy, backbone_type):
    policy, pre, _ = make_policy(optional_sensors=["audio"])
    batch = _batch(pre)
    masked = _loss_and_grads(policy, batch, "masked", 7, seed=0)
    packed = _loss_and_grads(policy, batch, "packed", 7, seed=0)
    torch.testing.assert_close(packed[0], masked[0], rtol=1e-5, atol=1e-6)
    for name, grad in masked[2].items():
        _assert_same_gradient(packed[2][name], grad, name)
    # The shared-camera layout is another computation: its auxiliary losses differ.
    shared = _loss_and_grads(policy, batch, "shared_cameras", 7, seed=0)[1]
    assert abs(shared["loss_bc"] - masked[1]["loss_bc"]) < 1e-6
    assert abs(shared["loss_generative"] - masked[1]["loss_generative"]) > 1e-6
