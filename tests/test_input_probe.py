"""`lerobot-fuse input-probe`: the loss with one input swapped between frames."""

import pytest
import torch

from lerobot_fuse.input_probe import (
    derangement,
    draw_frames,
    parse_episodes,
    parse_state_slice,
    probe_inputs,
    swap_group,
    swap_state_slice,
)


def test_derangement_sends_every_frame_to_another_episode():
    episodes = [0, 0, 0, 1, 1, 2, 2, 2, 3]
    order = derangement(len(episodes), episodes, seed=3)
    assert sorted(order) == list(range(len(episodes)))
    assert all(episodes[i] != episodes[j] for i, j in enumerate(order))


def test_swap_group_reorders_only_the_group():
    batch = {
        "observation.state": torch.arange(3.0)[:, None],
        "observation.images.primary": torch.arange(3.0),
        "task": ["a", "b", "c"],
    }
    swapped = swap_group(batch, ("task",), [2, 0, 1])
    assert swapped["task"] == ["c", "a", "b"]
    assert swapped["observation.state"] is batch["observation.state"]
    state = swap_group(batch, ("observation.state",), [1, 2, 0])["observation.state"]
    assert torch.equal(state[:, 0], torch.tensor([1.0, 2.0, 0.0]))


def test_swap_state_slice_reorders_only_those_dimensions():
    state = torch.arange(12.0).reshape(3, 4)
    batch = {"observation.state": state, "task": ["a", "b", "c"]}
    swapped = swap_state_slice(batch, 2, 4, [1, 2, 0])
    assert torch.equal(swapped["observation.state"][:, :2], state[:, :2])
    assert torch.equal(swapped["observation.state"][:, 2:], state[[1, 2, 0], 2:])
    assert torch.equal(batch["observation.state"], torch.arange(12.0).reshape(3, 4))  # the input is kept
    assert swapped["task"] is batch["task"]
    with pytest.raises(ValueError, match="'state:2:5' runs past 'observation.state', which has 4"):
        swap_state_slice(batch, 2, 5, [1, 2, 0])
    with pytest.raises(KeyError, match="no 'observation.state'"):
        swap_state_slice({"task": ["a"]}, 0, 1, [0])


@pytest.mark.parametrize("name", ["state:3", "state:a:b", "state:4:2", "state:-1:2", "state:1:2:3"])
def test_state_slice_names_must_be_two_ordered_indices(name):
    assert parse_state_slice("state:0:3") == (0, 3) and parse_state_slice("state") is None
    with pytest.raises(ValueError, match="expected 'state:START:END'"):
        parse_state_slice(name)


def _saved_policy(make_policy, table_path, tmp_path):
    """A tiny FuSe policy and the directory its policy and processors were saved to."""
    policy, preprocessor, postprocessor = make_policy(language_table_path=table_path)
    checkpoint = tmp_path / "ckpt"
    for part in (policy, preprocessor, postprocessor):
        part.save_pretrained(checkpoint)
    return policy, checkpoint


def test_probe_is_deterministic_and_swapping_the_state_changes_the_loss(
    make_policy, table_path, dataset_root, tmp_path
):
    policy, checkpoint = _saved_policy(make_policy, table_path, tmp_path)
    first = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", num_frames=8, seed=1)
    second = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", num_frames=8, seed=1)
    assert first == second
    assert set(first) == {"recorded", "task", "cameras", "state", "tactile", "audio"}
    assert abs(first["state"] - first["recorded"]) > 1e-4
    # One camera alone: with a single camera, swapping it is swapping all cameras, to the last digit (it
    # was not while the processor's instruction draw went on between the losses).
    alone = probe_inputs(
        checkpoint,
        dataset_root,
        "local/fuse_tiny",
        num_frames=8,
        seed=1,
        groups=("cameras", "camera:primary"),
    )
    assert alone["camera:primary"] == alone["cameras"] != alone["recorded"]
    # No groups: the recorded loss alone (an empty tuple once meant every group).
    recorded = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", num_frames=8, seed=1, groups=())
    assert recorded == {"recorded": first["recorded"]}
    # The whole state as a slice is the state group; a part of it changes the loss on its own.
    width = policy.config.input_features["observation.state"].shape[0]
    sliced = probe_inputs(
        checkpoint,
        dataset_root,
        "local/fuse_tiny",
        num_frames=8,
        seed=1,
        groups=(f"state:0:{width}", "state:0:1"),
    )
    assert sliced[f"state:0:{width}"] == first["state"]
    assert sliced["state:0:1"] not in (first["recorded"], first["state"])


def test_probe_reads_the_action_loss_unless_asked_for_the_total(
    make_policy, table_path, dataset_root, tmp_path
):
    # A FuSe policy's total loss adds contrastive and generative terms that depend on the command by
    # construction; the default probe must report the behaviour-cloning part alone.
    policy, checkpoint = _saved_policy(make_policy, table_path, tmp_path)
    groups = ("task",)
    action = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", num_frames=8, seed=1, groups=groups)
    total = probe_inputs(
        checkpoint, dataset_root, "local/fuse_tiny", num_frames=8, seed=1, groups=groups, loss="total"
    )
    assert policy.config.beta > 0 and policy.config.lambda_ > 0
    # The auxiliary losses are positive, so the total exceeds the action loss as recorded and swapped.
    assert total["recorded"] > action["recorded"] + 1e-3
    assert total["task"] > action["task"] + 1e-3
    with pytest.raises(ValueError, match="loss: expected one of"):
        probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", num_frames=8, seed=1, loss="bc")


def test_episodes_are_read_from_indices_and_ranges():
    assert parse_episodes("200:203,7, 9") == [200, 201, 202, 7, 9]
    for text in ("3:3", "a", "1:2:3", "-1"):
        with pytest.raises(ValueError, match="--episodes: expected 'I' or 'START:END'"):
            parse_episodes(text)


def test_frames_are_drawn_from_the_named_episodes_only():
    frame_episodes = [0] * 5 + [1] * 4 + [2] * 6 + [3] * 3
    drawn = draw_frames(frame_episodes, 6, seed=2, episodes=[1, 3])
    assert len(drawn) == len(set(drawn)) == 6
    assert {frame_episodes[i] for i in drawn} == {1, 3}
    # Fewer eligible frames than asked for: all of them.
    assert sorted(draw_frames(frame_episodes, 50, seed=2, episodes=[1, 3])) == list(range(5, 9)) + [
        15,
        16,
        17,
    ]
    # Every episode named draws exactly what no selection draws.
    assert draw_frames(frame_episodes, 6, seed=2, episodes=[0, 1, 2, 3]) == draw_frames(
        frame_episodes, 6, seed=2, episodes=None
    )
    with pytest.raises(
        ValueError, match=r"episodes \[7\] are not in the data set \(it has episodes 0 to 3\)"
    ):
        draw_frames(frame_episodes, 6, seed=2, episodes=[1, 7])
    with pytest.raises(ValueError, match=r"at least 2 episodes, found \[2\]"):
        draw_frames(frame_episodes, 6, seed=2, episodes=[2])


def test_probe_of_some_episodes_reads_only_their_frames(make_policy, table_path, dataset_root, tmp_path):
    _, checkpoint = _saved_policy(make_policy, table_path, tmp_path)
    probe = {"num_frames": 8, "seed": 1, "groups": ()}
    every = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", **probe)
    named = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", episodes=[0, 1, 2], **probe)
    some = probe_inputs(checkpoint, dataset_root, "local/fuse_tiny", episodes=[0, 2], **probe)
    assert named == every
    assert some["recorded"] != every["recorded"]
