"""Observation history (`--policy.n_obs_steps`): the training window and the acting queue agree."""

import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES, CAMERA, STATE, TACTILE, open_fused_conditioning, raw_batch

from lerobot_fuse.history import HISTORY, STATE_WINDOW


def _acting(raw: dict) -> dict:
    return {k: v for k, v in raw.items() if not k.startswith("action")}


def _window(frames: list[dict]) -> dict:
    """The raw batch LeRobot's data set gives with a history: every observation key on a time axis."""
    batch = {
        k: torch.stack([f[k] for f in frames], dim=1) for k, v in frames[-1].items() if torch.is_tensor(v)
    }
    batch["task"] = frames[-1]["task"]
    return batch


def test_the_window_is_the_last_n_obs_steps_frames(make_policy):
    policy, _, _ = make_policy(n_obs_steps=3)
    assert policy.config.observation_delta_indices == [-2, -1, 0]
    single, _, _ = make_policy()
    assert single.config.observation_delta_indices is None
    assert not [n for n, _ in single.named_parameters() if "history" in n]
    with pytest.raises(ValueError, match="n_obs_steps must be >= 1"):
        make_policy(n_obs_steps=0)


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_acting_builds_the_window_training_sees(make_policy):
    """select_action's queue, step by step, gives the actions of the preprocessed training window."""
    policy, pre, _ = make_policy(n_obs_steps=2, n_action_steps=2, chunk_size=4)
    open_fused_conditioning(policy)
    policy.eval()
    frames = [_acting(raw_batch(2, seed=s)) for s in range(4)]
    for frame in frames:  # an episode's tactile background and task stay the same
        for key in TACTILE:
            frame[f"{key}_background"] = frames[0][f"{key}_background"]
        frame["task"] = frames[0]["task"]
    noise = torch.randn(2, 4, 7, generator=torch.Generator().manual_seed(3))
    policy.reset()
    acted = [policy.select_action(pre(frame), noise=noise) for frame in frames]
    # Step t acts on frames (t-1, t), frame 0 repeated before the start; steps 1 and 3 pop the queue.
    windows = [[frames[0], frames[0]], [frames[1], frames[2]]]
    for t, window in zip((0, 2), windows, strict=True):
        batch = pre(_window(window))
        assert batch[STATE_WINDOW].shape[:2] == (2, 2) and batch[STATE].ndim == 2
        assert batch[CAMERA].ndim == 4 and batch[TACTILE[0]].shape[:2] == (2, 2)
        chunk = policy.predict_action_chunk(batch, noise=noise)
        torch.testing.assert_close(acted[t], chunk[:, 0], rtol=0, atol=1e-5)
        torch.testing.assert_close(acted[t + 1], chunk[:, 1], rtol=0, atol=1e-5)
    # The past frame is read: another past state, or another past touch, changes the actions.
    base = policy.predict_action_chunk(pre(_window([frames[1], frames[2]])), noise=noise)
    for key in (STATE, TACTILE[0]):
        other = dict(frames[1], **{key: frames[3][key]})
        changed = policy.predict_action_chunk(pre(_window([other, frames[2]])), noise=noise)
        assert (changed - base).abs().max() > 1e-4, key


def test_past_states_stay_out_of_the_auxiliary_passes(make_policy, table_path):
    """The contrastive and generative losses see no past state; they see past touch with touch."""
    policy, pre, _ = make_policy(n_obs_steps=2, language_table_path=table_path)
    policy.eval()
    raw = [raw_batch(2, seed=s) for s in (0, 1, 2)]
    batch = pre(_window(raw[:2]))
    observation, sensors = policy.model.observation_groups(batch)
    assert sensors[HISTORY].tokens.shape[1] == 1
    assert sensors["tactile"].tokens.shape[1] == 2 * len(TACTILE) * policy.config.tactile_tokens_per_sensor
    torch.manual_seed(0)
    contrastive, generative = policy.model.auxiliary_losses(batch, observation, sensors)
    other = pre(_window([dict(raw[0], **{STATE: raw[2][STATE]}), raw[1]]))
    observation, sensors = policy.model.observation_groups(other)
    torch.manual_seed(0)
    assert torch.equal(
        torch.stack([contrastive, generative]),
        torch.stack(policy.model.auxiliary_losses(other, observation, sensors)),
    )
