"""`lerobot-fuse input-probe`: the loss with one input swapped between frames."""

import pytest
import torch

from lerobot_fuse.input_probe import (
    derangement,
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
