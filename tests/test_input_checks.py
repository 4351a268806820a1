"""No non-finite action, ever: each input the policy reads is checked, by key, through saved processors."""

import pytest
import torch
from fuse_fixtures import CAMERA, STATE, TACTILE, VALID, WAVEFORM, raw_batch

from lerobot_fuse.policy.input_checks import InvalidInputError

MEL = "observation.audio.mel"


@pytest.fixture(scope="module")
def saved(backbone_dir, tmp_path_factory):
    """A tiny policy and its processors saved the LeRobot way, then loaded by LeRobot's factory."""
    from fuse_fixtures import language_table, tiny_config
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_fuse.policy.modeling_fuse import FusePolicy
    from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

    root = tmp_path_factory.mktemp("checked")
    torch.manual_seed(0)
    table = str(language_table().save(root / "fuse_language.json"))
    config = tiny_config(backbone_dir, language_table_path=table)
    policy = FusePolicy(config)
    pre, post = make_fuse_pre_post_processors(config)
    for part in (policy, pre, post):
        part.save_pretrained(root / "ckpt")
    loaded = FusePolicy.from_pretrained(root / "ckpt")
    pre, post = make_pre_post_processors(loaded.config, pretrained_path=str(root / "ckpt"))
    return loaded, pre, post


def raw_observation() -> dict:
    """One robot observation, unbatched, as a robot or `lerobot-record` hands it to the preprocessor."""
    batch = raw_batch(1)
    observation = {k: v[0] for k, v in batch.items() if k.startswith("observation.")}
    observation["task"] = batch["task"][0]
    return observation


def test_a_clean_observation_gives_a_finite_action(saved):
    policy, pre, post = saved
    policy.reset()
    action = post(policy.select_action(pre(raw_observation())))
    assert action.shape == (1, 7) and torch.isfinite(action).all()


NON_FINITE = [
    (STATE, (3,), float("nan")),
    (CAMERA, (1, 2, 3), float("nan")),
    (TACTILE[0], (0, 4, 5), float("inf")),
    (TACTILE[1], (2, 0, 0), float("nan")),
    (f"{TACTILE[0]}_background", (1, 1, 1), float("nan")),
    (f"{TACTILE[1]}_background", (0, 3, 2), float("-inf")),
    (WAVEFORM, (17,), float("nan")),
    (VALID, (0,), float("nan")),
]


@pytest.mark.parametrize(("key", "index", "value"), NON_FINITE, ids=[k for k, _, _ in NON_FINITE])
def test_a_non_finite_value_is_refused_under_its_own_key(saved, key, index, value):
    _, pre, _ = saved
    observation = raw_observation()
    observation[key] = observation[key].clone()
    observation[key][index] = value
    # The index is the value's own (LeRobot's batch step adds a batch axis to cameras and state only).
    where = ", ".join(map(str, index))
    expected = (
        rf"'{key}': expected finite values, found .* among \d+ values \(first at index \((0, )?{where},?\)\)"
    )
    with pytest.raises(InvalidInputError, match=expected):
        pre(observation)


def test_a_non_finite_precomputed_spectrogram_is_refused(saved):
    # A data set or robot with only spectrograms (no waveform) hands the mel itself to the policy.
    policy, pre, _ = saved
    observation = raw_observation()
    observation.pop(WAVEFORM)
    mel = torch.zeros(policy.config.audio_n_mels, policy.config.audio_frames)
    mel[4, 9] = float("nan")
    observation[MEL] = mel
    with pytest.raises(InvalidInputError, match=rf"'{MEL}': expected finite values, found 1 NaN and 0 inf"):
        pre(observation)


@pytest.mark.parametrize("flag", [0.5, 2.0, -1.0])
def test_a_microphone_flag_outside_zero_one_is_refused(saved, flag):
    _, pre, _ = saved
    observation = raw_observation()
    observation[VALID] = torch.tensor([flag])
    with pytest.raises(InvalidInputError, match=rf"'{VALID}': expected 0 or 1 .*, found \[{flag}\]"):
        pre(observation)


def test_both_microphone_flags_are_accepted(saved):
    _, pre, _ = saved
    for flag in (torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([True])):
        observation = raw_observation()
        observation[VALID] = flag
        assert torch.isfinite(pre(observation)[MEL]).all()
