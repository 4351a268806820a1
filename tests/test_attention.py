"""The attention rules: masked sensors cannot influence anything, readouts are read by nobody else."""

import pytest
import torch
from fuse_fixtures import TACTILE, VALID, WAVEFORM, raw_batch

from lerobot_fuse.attention import Role, position_ids, positions_taken, prefix_attention, with_action_suffix


def test_rule_table_on_a_small_prefix():
    roles = torch.tensor([Role.CONTEXT, Role.CONTEXT, Role.STATE, Role.READOUT])
    visible = torch.tensor([[True, False, True, True]])
    expected = torch.tensor(
        [
            [1, 0, 0, 0],  # context: visible context only
            [1, 1, 0, 0],  # an invisible token still sees context (and itself); nobody sees it
            [1, 0, 1, 0],  # state: context and itself
            [1, 0, 1, 1],  # readout: everything visible
        ],
        dtype=torch.bool,
    )
    assert torch.equal(prefix_attention(visible, roles)[0], expected)
    full = with_action_suffix(prefix_attention(visible, roles), visible, roles, [True, True])
    assert torch.equal(full[0, 4:], torch.tensor([[1, 0, 1, 0, 1, 0], [1, 0, 1, 0, 1, 1]], dtype=torch.bool))
    assert not full[0, :4, 4:].any()  # the prefix never attends to actions


def test_suffix_blocks_express_pi0s_state_then_bidirectional_actions():
    roles = torch.tensor([Role.CONTEXT, Role.CONTEXT, Role.READOUT])
    visible = torch.tensor([[True, False, True]])
    # pi0's suffix: a state token (its own block), then one block of three action tokens.
    full = with_action_suffix(prefix_attention(visible, roles), visible, roles, [True, True, False, False])
    suffix = full[0, 3:]
    assert torch.equal(suffix[:, :3], torch.tensor([[1, 0, 0]] * 4, dtype=torch.bool))  # no readouts
    assert torch.equal(
        suffix[:, 3:],
        torch.tensor([[1, 0, 0, 0], [1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1]], dtype=torch.bool),
    )
    assert not full[0, :3, 3:].any()


def _actions(policy, batch):
    torch.manual_seed(123)
    noise = torch.randn(batch["observation.state"].shape[0], policy.config.chunk_size, 7)
    return policy.predict_action_chunk(batch, noise=noise)


def test_masked_audio_cannot_change_actions(make_policy):
    policy, pre, _ = make_policy(optional_sensors=["audio"])
    base = raw_batch(2)
    base.pop("action"), base.pop("action_is_pad")
    silent = {**base, VALID: torch.zeros(2, 1)}
    other = {**silent, WAVEFORM: torch.randn(2, base[WAVEFORM].shape[1])}
    first, second = _actions(policy, pre(dict(silent))), _actions(policy, pre(dict(other)))
    assert torch.equal(first, second)
    # With the microphone valid, the same change does reach the actions (so the check above can fail).
    heard = _actions(policy, pre({**base}))
    heard_other = _actions(policy, pre({**base, WAVEFORM: other[WAVEFORM]}))
    assert not torch.equal(heard, heard_other)


def test_generative_pass_ignores_masked_sensors(make_policy):
    policy, pre, _ = make_policy()
    model = policy.model.eval()
    batch = pre(raw_batch(2))
    changed = dict(batch)
    for key in TACTILE:
        changed[key] = torch.randn_like(batch[key])
    with torch.no_grad():
        visual_audio = frozenset({"visual", "audio"})
        tactile_only = frozenset({"tactile"})
        a = model.readout_outputs(*model.observation_groups(batch), [visual_audio, tactile_only])
        b = model.readout_outputs(*model.observation_groups(changed), [visual_audio, tactile_only])
    assert torch.equal(a[0], b[0])  # tactile masked: bit-identical
    assert not torch.allclose(a[1], b[1])  # tactile shown: it matters


def test_readouts_are_not_attended_by_observation_tokens(make_policy):
    policy, pre, _ = make_policy()
    model = policy.model.eval()
    batch = pre(raw_batch(2))
    with torch.no_grad():
        observation, sensors = model.observation_groups(batch)
        prefix = model.backbone.prefix(observation, list(sensors.values()), with_language=False)
        groups = [*prefix, model.readouts.group(2)]
        before = model.backbone.encode(groups)
        model.readouts.tokens.add_(torch.randn_like(model.readouts.tokens))
        groups[-1] = model.readouts.group(2)
        after = model.backbone.encode(groups)
    readouts = model.config.num_readout_tokens
    assert torch.equal(before[:, :-readouts], after[:, :-readouts])
    assert not torch.allclose(before[:, -readouts:], after[:, -readouts:])


def test_sensor_tokens_after_the_context_see_it_and_are_seen_only_by_state_readouts_and_actions():
    roles = torch.tensor([Role.CONTEXT, Role.SENSOR, Role.SENSOR, Role.STATE, Role.READOUT])
    visible = torch.ones(1, 5, dtype=torch.bool)
    expected = torch.tensor(
        [
            [1, 0, 0, 0, 0],  # context: not the sensors
            [1, 1, 1, 0, 0],  # sensors: context and each other
            [1, 1, 1, 0, 0],
            [1, 1, 1, 1, 0],  # state: context, sensors, itself
            [1, 1, 1, 1, 1],  # readout: everything
        ],
        dtype=torch.bool,
    )
    assert torch.equal(prefix_attention(visible, roles)[0], expected)
    full = with_action_suffix(prefix_attention(visible, roles), visible, roles, [True])
    assert torch.equal(full[0, 5, :5], torch.tensor([1, 1, 1, 1, 0], dtype=torch.bool))


def _camera_and_language_outputs(model, batch):
    observation, sensors = model.observation_groups(batch)
    prefix = model.action_prefix(observation, sensors)
    names = [g.name for g in prefix]
    context = names.index("language") + 1  # cameras then language open the prefix, sensors follow
    assert all(name.startswith("camera:") for name in names[: context - 1]) and "tactile" in names[context:]
    outputs = model.backbone.encode(prefix)
    return outputs[:, : sum(g.tokens.shape[1] for g in prefix[:context])]


def test_after_context_sensor_tokens_leave_the_camera_and_language_outputs_unchanged(make_policy):
    batch_size = 2
    for attention, unchanged in (("after_context", True), ("bidirectional", False)):
        policy, pre, _ = make_policy(sensor_attention=attention)
        model = policy.model.eval()
        base = raw_batch(batch_size)
        base.pop("action"), base.pop("action_is_pad")
        touched = {**base, **{key: torch.rand_like(base[key]) for key in TACTILE}}
        with torch.no_grad():
            before = _camera_and_language_outputs(model, pre(dict(base)))
            after = _camera_and_language_outputs(model, pre(dict(touched)))
        assert torch.equal(before, after) == unchanged, attention
        # The actions still read touch either way.
        assert not torch.equal(_actions(policy, pre(dict(base))), _actions(policy, pre(dict(touched))))
    with pytest.raises(ValueError, match="sensor_attention must be one of .*found 'one_way'"):
        make_policy(sensor_attention="one_way")


def test_sensor_tokens_after_the_context_take_no_position():
    roles = torch.tensor([Role.CONTEXT, Role.CONTEXT, Role.CONTEXT, Role.SENSOR, Role.SENSOR, Role.STATE])
    # Six prefix tokens and two suffix tokens; the second row has an invisible context and sensor token.
    visible = torch.tensor([[True] * 8, [True, False, True, True, False, True, True, True]])
    assert position_ids(visible).tolist() == [list(range(8)), [0, 0, 1, 2, 2, 3, 4, 5]]
    # The sensor tokens share the instruction's last position; everything else is numbered without them.
    assert position_ids(visible, roles).tolist() == [[0, 1, 2, 2, 2, 3, 4, 5], [0, 0, 1, 1, 1, 2, 3, 4]]
    # The same relative positions, shifted by the visible sensor tokens (2 and 1).
    shifted = position_ids(visible, roles, shift_for_sensors=True)
    assert shifted.tolist() == [[2, 3, 4, 4, 4, 5, 6, 7], [1, 1, 2, 2, 2, 3, 4, 5]]
    assert positions_taken(visible[:, :6], roles).tolist() == [[4], [3]]
    # Without sensor tokens the roles change nothing.
    assert torch.equal(
        position_ids(visible, torch.tensor([Role.CONTEXT] * 5 + [Role.STATE])), position_ids(visible)
    )


@pytest.mark.parametrize("backbone_type", ["smolvla", "pi0", "pi05"])
@pytest.mark.parametrize("attention", ["after_context", "bidirectional"])
def test_cached_sampling_gives_the_actions_the_positions_of_the_training_pass(make_policy, attention):
    # One Euler step from t = 1 samples noise - v(noise, 1). The training pass at t = 1 with those actions
    # as targets then has no error exactly when both passes number the prefix and actions alike (with
    # after-context sensors and LeRobot's SmolVLA denoise_step, which numbers the actions on from every
    # visible prefix token, the largest error was 2e-6 to 7e-3 on the tiny backbones).
    policy, pre, _ = make_policy(sensor_attention=attention, num_denoising_steps=1)
    model = policy.model.eval()
    batch = pre(raw_batch(2))
    generator = torch.Generator().manual_seed(0)
    noise = torch.randn(2, policy.config.chunk_size, 7, generator=generator)
    with torch.no_grad():
        observation, sensors = model.observation_groups(batch)
        prefix = model.action_prefix(observation, sensors)
        sampled = model.backbone.sample_actions(prefix, observation, noise)
        errors = model.backbone.action_loss(prefix, observation, sampled, noise, torch.ones(2))
    roles = torch.cat([torch.full((g.tokens.shape[1],), int(g.role)) for g in prefix])
    assert (roles == Role.SENSOR).any() == (attention == "after_context")
    assert errors.max() < 1e-9, float(errors.max())
