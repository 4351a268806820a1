"""Grounding pretraining of a random tiny VLM on simulator images: the stand-in for image-text pretraining.

A real VLA starts from a VLM that already knows what "the blue paper" looks like and where it is in an
image (SmolVLM was pretrained on image-text data before SmolVLA). A randomly initialised tiny VLM knows
nothing, and behaviour cloning from a few hundred demonstrations does not teach it: measured here, a
vision-only SmolVLA on `fuse_sim` tabletop learned to use its cameras and state but not the
instruction (the loss hardly changed when frames swapped instructions), while the same policy given
the target's position in its state succeeded in 90% of new scenes. So the perception-and-language
part was missing, not the action part.

This module supplies that part the way VLMs get it: supervised pretraining on image-text pairs, here
rendered by `fuse_sim` (tabletop and button scenes of every object split: the VLM stands in for a
model that has seen the whole world, the robot data does not). For a scene's camera images and a
command that picks out one object or button by name or colour, the VLM must make the target findable
and its position readable *where the action expert reads*: SmolVLA's expert cross-attends to each VLM
layer's keys and values, so one `ExpertReadHead` per camera reads the last layer's cached keys and
values of that camera's tokens with one fixed query per key/value head. A cross-entropy asks that the
query point at the target's token, a regression that the values it pools give the target's pixel
position in that camera's image, and a dense regression that every token's value give its own cell's
position. Half the grounding scenes put the gripper low over the target, so the wrist camera learns it
too (where it is in view). Each scene's robot state goes in with it, and a read-out asks that the state
stay readable at the state token: a VLM grounded with a zero state learned to blur the state token,
and a policy on it could not act even on the target's exact position (docs/reproduce.md rows 33-36).
It runs through
SmolVLA's own prefix embedding and VLM forward; afterwards the head is dropped and the VLM's weights
are saved with `save_pretrained` into the backbone's `vlm/` folder, from where SmolVLA loads them
(`load_vlm_weights=true`), and the SmolVLA checkpoint at the backbone's top level is rewritten with
them (float32: `--policy.path` then finetunes from it without LeRobot's bfloat16 VLM load).

Measured (docs/reproduce.md, "Learnability"): heads that only asked the VLM to mark the target (a
per-token score on the last layer's input, 84% pointing) left a frozen-VLM SmolVLA at 16% success on
new tabletop scenes after 2000 steps; a probe on that VLM showed why: a fixed query over the last
layer's keys found the target (83%), but the position read from the pooled values was off by 13.6
pixels of 64, no better than a guess. With the position losses, 28-40% over two training seeds at
the same budget; grounding the wrist camera too, 32-54% over three (an input probe shows the policy
leans on the wrist camera: swapping it between frames costs 0.59 of loss, the third-person camera
0.02). Those groundings fed the VLM a zero state, and the frozen VLM then blurred the state token the
expert reads (with the exact target in its state, 20% against 82% on a random backbone); with each
scene's real state and the state read-out (the defaults), 62-74% over three seeds at 2000 steps.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

logger = logging.getLogger(__name__)

POSITION_WEIGHT = 1.0
TABLE_HALF = 0.25  # metres: target x, y are regressed in units of the table's half-width
GROUNDING_TASKS = ("tabletop", "buttons")
CAMERAS = ("primary", "wrist")
APPROACH_SHARE = 0.5  # examples with the gripper low over the target
# Where `pretrain_grounding` keeps its heads (per-camera pointing heads, state read-out, state statistics),
# so pointing can later be checked on any scene (e.g. the evaluation scenes a policy failed).
HEADS_FILE = "grounding_heads.safetensors"
STATE_READ_DIMS = 3  # the state read-out asks for the gripper's x, y, z (the state's first three entries)
TARGET_READ_DIMS = 2  # the target read-out asks for the target's table x, y


# Commands a camera can resolve, per `grounding_examples(commands=...)`: in `fuse_sim` a material mostly
# comes with a shape and size (`sim/objects.py`), sounds have no look.
_LOOKABLE = {
    "visual": ("visual",),
    "visual_tactile": ("visual", "tactile", "visual,tactile"),
}
GROUNDING_COMMANDS = tuple(_LOOKABLE)


def grounding_examples(
    rng: np.random.Generator,
    count: int,
    camera_size: int = 64,
    commands: str = "visual",
    rephrase_prob: float = 0.0,
    ambiguous_share: float = 0.0,
) -> dict:
    """`count` (camera images, command, target x, y) examples from random `fuse_sim` scenes.

    Commands are the scene's simple instruction in half the examples; in the others, with `commands=
    "visual"`, its visual one where that alone singles out the target (both name what a camera can see);
    with `"visual_tactile"`, one drawn among its visual, tactile and visual+tactile commands that single
    out the target, so the VLM also learns the material words the tactile commands use (a frozen VLM
    grounded on visual words only gives the expert nothing for them: docs/reproduce.md, "`--scale cpu`, a
    second run"). In `APPROACH_SHARE` of the examples the gripper has moved
    low over the target, as in a grasp's approach, so the wrist camera sees it up close; in the others
    it has made up to three random moves from home above the table. With `rephrase_prob` > 0 the command
    is replaced by one of its rephrasings (`language.rephrase`, the ones FuSe's action loss draws) with that
    probability, so a frozen VLM also points from "Could you fetch the blue paper?". With
    `ambiguous_share` > 0 that share of the examples are ambiguous tabletop scenes (a distractor of the
    target's colour, `ambiguous_prob=1`) named by a command that tells the two apart by touch (with
    `commands="visual_tactile"`: its tactile or visual+tactile command), never by the object's name, so the
    material word is the only way to the target (in random scenes a same-colour pair is rare). Measured
    once at 0.25 (docs/reproduce.md, "Every ambiguous scene ambiguous"): the head found the target of 129
    ambiguous seen scenes of 200 against 120 without, and the policies on it gained nothing from the word.

    Returns:
        {"observation.images.<camera>": uint8 (count, H, W, 3), "task": list of str, "target": float32
        (count, 2) in table half-widths, "target_pixel.<camera>": float32 (count, 2) column and row
        of the target's centre in that camera's image (may lie outside it), "target_visible.<camera>":
        bool (count,) whether it lies inside, "observation.state": float32 (count, 7) the robot state
        the policy would get with these images (`agent_pos`)}.
    """
    from lerobot_fuse.language import COMMAND_ORDER, rephrase
    from lerobot_fuse.sim.env import FuseSimEnv

    if commands not in GROUNDING_COMMANDS:
        raise ValueError(
            f"grounding_examples: 'commands' must be one of {GROUNDING_COMMANDS}, found {commands!r}"
        )
    if not 0.0 <= rephrase_prob <= 1.0:
        raise ValueError(f"grounding_examples: 'rephrase_prob' must lie in [0, 1], found {rephrase_prob}")
    if not 0.0 <= ambiguous_share <= 1.0:
        raise ValueError(f"grounding_examples: 'ambiguous_share' must lie in [0, 1], found {ambiguous_share}")
    if ambiguous_share > 0 and commands == "visual":
        raise ValueError(
            "grounding_examples: 'ambiguous_share' > 0 needs commands='visual_tactile' (a visual command "
            "cannot name the target of an ambiguous scene), found commands='visual'"
        )
    lookable = [COMMAND_ORDER.index(name) for name in _LOOKABLE[commands]]
    envs = {
        task: FuseSimEnv(
            task=task, sensors="vision", objects="all", camera_height=camera_size, camera_width=camera_size
        )
        for task in GROUNDING_TASKS
    }
    # Built only when asked: this runs at every grounding step.
    ambiguous_env = (
        FuseSimEnv(
            task="tabletop",
            sensors="vision",
            objects="all",
            camera_height=camera_size,
            camera_width=camera_size,
            ambiguous_prob=1.0,
        )
        if ambiguous_share > 0
        else None
    )
    frames = []
    for _ in range(count):
        # No draw at 0, so the default replays the scenes of before.
        ambiguous = ambiguous_share > 0 and rng.random() < ambiguous_share
        env = ambiguous_env if ambiguous else envs[GROUNDING_TASKS[int(rng.integers(len(GROUNDING_TASKS)))]]
        observation, _ = env.reset(seed=int(rng.integers(2**31)))
        target = env.target_position()
        if rng.random() < APPROACH_SHARE:
            # Low over the target: the wrist view of an approaching grasp, where precision matters.
            goal = np.array([*(target[:2] + rng.uniform(-0.07, 0.07, 2)), rng.uniform(0.02, 0.14)])
            for _ in range(8):
                observation = _move_open(env, goal - env.position)
        else:
            for _ in range(int(rng.integers(4))):
                observation = _move_open(env, np.array([*rng.uniform(-0.05, 0.05, 2), 0.0]))
        scene = env.scene
        command = scene.simple_instruction
        naming = [i for i in lookable if scene.unique_commands and scene.unique_commands[i]]
        if ambiguous and naming:
            # Every scene of `ambiguous_env` has a same-colour twin, so only the material words name it.
            command = scene.commands[naming[int(rng.integers(len(naming)))]]
        elif naming and rng.random() < 0.5:
            # One draw only where there is a choice, so `commands="visual"` replays the scenes of before.
            index = naming[int(rng.integers(len(naming)))] if len(naming) > 1 else naming[0]
            command = scene.commands[index]
        # No draw at 0, so the default replays the scenes of before.
        if rephrase_prob > 0 and rng.random() < rephrase_prob:
            variants = rephrase(command)
            command = variants[int(rng.integers(len(variants)))]
        frames.append(frame_example(env, observation, command))
    return stack_examples(frames)


def frame_example(env, observation: dict, command: str, target: np.ndarray | None = None) -> dict:
    """One example of `grounding_examples`' layout from a `FuseSimEnv` frame and the command naming its target.

    `target` (x, y, z) labels another object's place instead of the scene's target, e.g. to ask whether a
    head points at a distractor.
    """
    target = env.target_position() if target is None else np.asarray(target, np.float32)
    camera_size = observation["pixels"]["primary"].shape[0]
    example = {f"observation.images.{camera}": observation["pixels"][camera] for camera in CAMERAS}
    example.update(
        task=command, target=target[:2] / TABLE_HALF, **{"observation.state": observation["agent_pos"]}
    )
    example["target_pixel.primary"] = env.cameras.world_to_pixel(
        target[:2], camera_size, camera_size, float(target[2])
    )
    example["target_pixel.wrist"] = env.cameras.wrist_pixel(target[:2], env.position, float(env.rpy[2]))
    return example


def stack_examples(frames: list[dict]) -> dict:
    """`frame_example`s stacked into a batch of `grounding_examples`' layout (with visibility flags)."""
    batch = {key: np.stack([frame[key] for frame in frames]) for key in frames[0] if key != "task"}
    batch["task"] = [frame["task"] for frame in frames]
    for key in ("observation.state", "target", "target_pixel.primary", "target_pixel.wrist"):
        batch[key] = batch[key].astype(np.float32)
    for camera in CAMERAS:
        pixel = batch[f"target_pixel.{camera}"]
        height, width = batch[f"observation.images.{camera}"].shape[1:3]
        batch[f"target_visible.{camera}"] = np.all((pixel >= 0) & (pixel < (width, height)), axis=1)
    return batch


def _move_open(env, translation: np.ndarray) -> dict:
    """One step of `env` by `translation` (clipped to a step's reach) with the gripper open."""
    from lerobot_fuse.sim.env import MAX_TRANSLATION

    action = np.zeros(7, np.float32)
    action[:3] = np.clip(translation, -MAX_TRANSLATION, MAX_TRANSLATION)
    action[6] = 1.0  # open: the gripper only travels above the table
    observation, *_ = env.step(action)
    return observation


class ExpertReadHead(nn.Module):
    """Finds the target the way SmolVLA's action expert reads the VLM: one fixed query per key/value head.

    The expert's cross-attention layers read each VLM layer's keys and values (after RoPE, as the
    prefix cache stores them) through its own projections. This head reads the last VLM layer's keys
    and values of one camera's tokens in the same way: a learned query per key/value head
    scores every image token (pointing: a cross-entropy asks for the target's token), and the values
    pooled by those scores must give the target's pixel position (regression). The VLM therefore
    learns to make the target findable by a fixed query *and* its position readable from what the
    attention returns, the two things the expert needs.

    Two heads tried before it pointed as well (84-89%) but left the expert at 4-16% success: a query
    built from the pooled command (it left the matching to the head) and a per-token linear score on
    the last layer's input (the target was marked, but nothing asked that its position be readable).
    """

    def __init__(self, num_heads: int, head_dim: int, dot_product: bool = False) -> None:
        super().__init__()
        self.dot_product = dot_product
        self.query = nn.Parameter(torch.randn(num_heads, head_dim))
        # Cosine scores times a learned sharpness: raw dot products of a fresh query start so small
        # that the softmax over 64 tokens stays flat for hundreds of steps (measured: the cross-entropy
        # stayed near log 64 while the argmax already pointed right).
        # (Dot-product heads have no sharpness: only the keys can make them sharp.)
        self.log_sharpness = None if dot_product else nn.Parameter(torch.tensor(math.log(10.0)))
        self.position = nn.Linear(num_heads * head_dim, 2)
        self.token_position = nn.Linear(num_heads * head_dim, 2)

    def token_positions(self, values: Tensor) -> Tensor:
        """Each image token's own position (B, tokens, 2), read from its value alone."""
        return self.token_position(values.transpose(1, 2).flatten(2))

    def forward(self, keys: Tensor, values: Tensor) -> tuple[Tensor, Tensor]:
        """Scores (B, heads, tokens) and the pooled position (B, 2) in [-1, 1] image coordinates.

        Args:
            keys: (B, heads, tokens, head_dim) post-RoPE keys of the image tokens.
            values: (B, heads, tokens, head_dim).
        """
        query = nn.functional.normalize(self.query, dim=-1)
        if self.dot_product:
            # A unit query against raw keys: only keys made loud at the target make the softmax sharp, so
            # any expert query near this direction finds the target as sharply.
            scores = torch.einsum("bhtd,hd->bht", keys, query)
        else:
            cosine = torch.einsum("bhtd,hd->bht", nn.functional.normalize(keys, dim=-1), query)
            scores = self.log_sharpness.exp() * cosine
        # Detached: the position loss shapes what the values say, never where the query looks (early
        # on, with the attention still spread, its gradient would only blur the pointing).
        pooled = torch.einsum("bht,bhtd->bhd", scores.detach().softmax(-1), values)
        return scores, self.position(pooled.flatten(1))


def prefix_keys_values(policy, batch: dict) -> tuple[list[tuple[Tensor, Tensor]], int, int]:
    """SmolVLA's prefix (cameras, command, state) through its VLM, as the inference prefill runs it.

    Returns:
        Every VLM layer's cached (keys, values), each (B, heads, prefix tokens, head_dim), what the
        expert's layer of that index attends to; the number of image tokens per camera; and the number of
        cameras (SmolVLA's `prepare_images` images, empty cameras included). The prefix
        is [camera 1 tokens, camera 2 tokens, ..., command tokens, state] (SmolVLA's `embed_prefix`
        without image special tokens, its default), cameras in `policy.config.image_features` order.
    """
    images, img_masks = policy.prepare_images(batch)
    state = policy.prepare_state(batch)
    layers = prefix_cache(policy, images, img_masks, batch["tokens"], batch["token_mask"], state)
    per_camera = policy.model.vlm_with_expert.embed_image(images[0][:1]).shape[1]
    return layers, per_camera, len(images)


def prefix_cache(
    policy, images: list[Tensor], img_masks: list[Tensor], tokens: Tensor, token_mask: Tensor, state: Tensor
) -> list[tuple[Tensor, Tensor]]:
    """Every VLM layer's cached (keys, values) of SmolVLA's prefix, from already prepared inputs.

    The prefill of `prefix_keys_values` for callers that prepare the images and state themselves (the
    experiment wrapper `examples/grounding_estimate_in_state.py` runs it inside `prepare_state`).
    """
    from lerobot.policies.smolvla.modeling_smolvla import make_att_2d_masks

    model = policy.model
    prefix, pad_masks, att_masks = model.embed_prefix(images, img_masks, tokens, token_mask, state=state)
    _, cache = model.vlm_with_expert.forward(
        attention_mask=make_att_2d_masks(pad_masks, att_masks),
        position_ids=torch.cumsum(pad_masks, dim=1) - 1,
        past_key_values=None,
        inputs_embeds=[prefix, None],
        use_cache=True,
    )
    return [(layer.keys, layer.values) for layer in cache.layers]


def _last_layer_keys_values(policy, batch: dict) -> tuple[Tensor, Tensor, Tensor]:
    """The last VLM layer's cache of the prefix (`prefix_keys_values`) where grounding reads it.

    Returns:
        The last layer's cached keys and values (B, heads, cameras * tokens, head_dim) at the image
        tokens, camera after camera: exactly what the expert's last cross-attention layer reads there;
        and the state token's key and value there, concatenated over heads (B, 2 * heads * head_dim).
    """
    layers, per_camera, cameras = prefix_keys_values(policy, batch)
    keys, values = layers[-1]
    image_tokens = cameras * per_camera
    # The state is the prefix's last token.
    state_key_value = torch.cat([keys[:, :, -1].flatten(1), values[:, :, -1].flatten(1)], dim=1)
    return keys[:, :, :image_tokens], values[:, :, :image_tokens], state_key_value


def _to_policy_batch(
    examples: dict, tokenizer, state_dim: int, max_length: int, state_stats: tuple[Tensor, Tensor] | None
) -> dict:
    """The policy's input batch; the state standardised with `state_stats` (mean, std), or zero if None."""
    batch = {
        key: torch.from_numpy(value).permute(0, 3, 1, 2).float() / 255.0
        for key, value in examples.items()
        if key.startswith("observation.images.")
    }
    size = len(examples["task"])
    if state_stats is None:
        batch["observation.state"] = torch.zeros(size, state_dim)
    else:
        # As the policy's MEAN_STD normaliser would give it (SmolVLA pads it to `max_state_dim`).
        mean, std = state_stats
        batch["observation.state"] = (torch.from_numpy(examples["observation.state"]) - mean) / std
    # As SmolVLA's processor: a newline ends the instruction; right padding to the longest.
    encoded = tokenizer(
        [t + "\n" for t in examples["task"]],
        padding="longest",
        truncation=True,
        max_length=max_length,
        return_tensors="pt",
    )
    batch["tokens"] = encoded["input_ids"]
    batch["token_mask"] = encoded["attention_mask"].bool()
    for key, value in examples.items():
        if key == "target" or key.startswith(("target_pixel.", "target_visible.")):
            batch[key] = torch.from_numpy(value)
    return batch


def _cell_centres(grid: int) -> Tensor:
    """(1, grid * grid, 2) column, row centres of the image token cells in [-1, 1], row-major."""
    centres = (torch.arange(grid) + 0.5) / grid * 2 - 1
    rows, columns = torch.meshgrid(centres, centres, indexing="ij")
    return torch.stack([columns.flatten(), rows.flatten()], dim=-1)[None]


def target_token(target_pixel: Tensor, image_size: int, grid: int) -> Tensor:
    """Index (row-major) of the image token whose patch holds each target pixel (column, row)."""
    cell = (target_pixel / image_size * grid).long().clamp(0, grid - 1)
    return cell[:, 1] * grid + cell[:, 0]


def _load_with_both_cameras(backbone_dir: Path, **overrides):
    """The backbone's SmolVLA policy reading both simulator cameras, whichever the checkpoint declares.

    Declared cameras keep their place, the others follow: the order in which grounding reads them.
    """
    from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    from lerobot_fuse.backbones.tiny_backbone import VLM_SUBDIR

    config = PreTrainedConfig.from_pretrained(backbone_dir)
    config.vlm_model_name = str((Path(backbone_dir) / VLM_SUBDIR).resolve())
    for name, value in overrides.items():
        setattr(config, name, value)
    camera_size = config.resize_imgs_with_padding[0]
    for camera in CAMERAS:
        key = f"observation.images.{camera}"
        config.input_features[key] = PolicyFeature(FeatureType.VISUAL, (3, camera_size, camera_size))
    return SmolVLAPolicy.from_pretrained(backbone_dir, config=config)


def pretrain_grounding(
    backbone_dir: str | Path,
    steps: int = 1500,
    batch_size: int = 32,
    lr: float = 1e-3,
    seed: int = 0,
    eval_examples: int = 256,
    progress: bool = True,
    dot_product: bool = False,
    real_state: bool = True,
    state_readout_weight: float = 1.0,
    target_readout_weight: float = 0.0,
    commands: str = "visual",
    rephrase_prob: float = 0.0,
    ambiguous_share: float = 0.0,
) -> dict[str, float]:
    """Grounding-pretrains the VLM of a `make-tiny-backbone` checkpoint in place.

    Args:
        backbone_dir: A directory written by `make_tiny_backbone` (SmolVLA checkpoint + `vlm/`).
        steps: Optimiser steps (each on freshly rendered scenes: no example is seen twice).
        batch_size: Examples per step.
        lr: AdamW learning rate (cosine decay to zero, 5% warmup).
        seed: Seed of the scenes and the head's initialisation.
        eval_examples: Held-out examples for the before/after error report.
        progress: Show a tqdm progress bar.
        dot_product: Heads score raw keys against a unit query (`ExpertReadHead`) instead of cosines
            with a learned sharpness.
        real_state: Feed each scene's robot state (standardised with the grounding scenes' own mean
            and std) instead of a zero state. The state token goes through the VLM in SmolVLA's
            prefix, and the expert acts on what the VLM's layers make of it. Measured (docs/reproduce.md
            rows 33-36): with the target's exact position in the state, a policy on a random `cpu`
            backbone succeeds in 82%, on one grounded with zero states in 20%, on one grounded with real
            states and the read-out below in 64%.
        state_readout_weight: Weight of a regression asking that the gripper's x, y, z be linearly
            readable from the state token's last-layer key and value, where the expert reads it (0: off;
            not measured apart from `real_state`).
        target_readout_weight: Weight of a regression asking that the target's table x, y be linearly
            readable from the same state token key and value (0: off). SmolVLA's state token attends to
            the cameras and the command before it, so the VLM can pool the target's position there, one
            token the expert already reads (an expert that steered by the wrist camera alone stayed at
            chance whenever that camera did not see the target: docs/reproduce.md row 50). Measured at
            weight 1 on one backbone seed (row 54): read to 7.5 cm on held-out scenes, and the policy on
            it did worse (24% against 34%), so it stays off.
        commands: Which commands name the target besides the simple instruction (`grounding_examples`):
            "visual" (the default, as in most of docs/reproduce.md) or "visual_tactile" (also the
            material words; `--scale cpu`'s, with `rephrase_prob` 0.5: docs/reproduce.md, "`--scale cpu`,
            a second run").
        rephrase_prob: Share of the grounding commands replaced by one of their rephrasings (0: none).
        ambiguous_share: Share of the grounding examples drawn from ambiguous tabletop scenes and named
            by a material word (`grounding_examples`; 0: none).

    The VLM and the backbone checkpoint are rewritten in place; the heads, the state read-out and the
    grounding scenes' state statistics are written to `HEADS_FILE` beside them.

    Returns:
        {"accuracy_before", "accuracy_after", "pixel_error_before", "pixel_error_after", the same four
        prefixed "wrist_", "seconds"}: on held-out scenes where the camera sees the target, the share in
        which its head's query scores the target's image token highest, and the mean distance in pixels
        between the pooled position and the target, before and after (unprefixed: third-person camera);
        with `target_readout_weight` > 0 also "target_readout_cm_before" / "_after", the mean distance
        between the target and its position read at the state token, on all held-out scenes.
    """
    from lerobot.configs import PreTrainedConfig
    from tqdm import tqdm
    from transformers import AutoTokenizer

    from lerobot_fuse.backbones.tiny_backbone import VLM_SUBDIR

    if target_readout_weight < 0 or state_readout_weight < 0:
        raise ValueError(
            "pretrain_grounding: read-out weights must be >= 0, found "
            f"state_readout_weight={state_readout_weight}, target_readout_weight={target_readout_weight}"
        )
    if state_readout_weight > 0 and not real_state:
        raise ValueError(
            "pretrain_grounding: state_readout_weight > 0 needs real_state=True (a zero state has nothing "
            f"to read out), found state_readout_weight={state_readout_weight}, real_state=False"
        )
    start = time.perf_counter()
    backbone_dir = Path(backbone_dir)
    vlm_dir = backbone_dir / VLM_SUBDIR
    torch.manual_seed(seed)
    declared = dict(PreTrainedConfig.from_pretrained(backbone_dir).input_features)
    # The whole VLM learns, vision tower included.
    policy = _load_with_both_cameras(backbone_dir, freeze_vision_encoder=False, train_expert_only=False)
    config = policy.config
    camera_size = config.resize_imgs_with_padding[0]
    tokenizer = AutoTokenizer.from_pretrained(vlm_dir)
    vlm = policy.model.vlm_with_expert.vlm
    text_config = vlm.config.text_config
    cameras = [key.removeprefix("observation.images.") for key in config.image_features]
    # One head per camera: what is the target, and where, is asked of each camera's tokens on its own
    # (a third-person position is absolute, a wrist position is relative to the gripper).
    heads = nn.ModuleDict(
        {
            camera: ExpertReadHead(text_config.num_key_value_heads, text_config.head_dim, dot_product)
            for camera in cameras
        }
    )
    if config.add_image_special_tokens:
        raise ValueError("pretrain_grounding: expected SmolVLA's default add_image_special_tokens=False")
    state_width = 2 * text_config.num_key_value_heads * text_config.head_dim
    state_readout = nn.Linear(state_width, STATE_READ_DIMS)
    target_readout = nn.Linear(state_width, TARGET_READ_DIMS)
    trained = list(vlm.parameters()) + list(heads.parameters())
    if state_readout_weight > 0:
        trained += list(state_readout.parameters())
    if target_readout_weight > 0:
        trained += list(target_readout.parameters())
    optimizer = torch.optim.AdamW(trained, lr=lr, weight_decay=0.01)
    warmup = max(1, steps // 20)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (1 + np.cos(np.pi * min(1.0, s / max(1, steps)))),
    )
    rng = np.random.default_rng(seed)
    held_out = grounding_examples(
        np.random.default_rng(seed + 1), eval_examples, camera_size, commands, rephrase_prob
    )
    state_stats = None
    if real_state:
        states = torch.from_numpy(held_out["observation.state"])
        state_stats = (states.mean(0), states.std(0).clamp_min(1e-3))
    eval_batch = _to_policy_batch(
        held_out, tokenizer, config.max_state_dim, config.tokenizer_max_length, state_stats
    )

    def read(batch: dict) -> dict[str, dict[str, Tensor]]:
        """Per camera: scores, target token, pooled position, target position, visibility, own error."""
        keys, values, state_key_value = _last_layer_keys_values(policy, batch)
        per_camera = keys.shape[2] // len(cameras)
        grid = round(per_camera**0.5)
        out = {"state": state_key_value}
        for i, camera in enumerate(cameras):
            tokens = slice(i * per_camera, (i + 1) * per_camera)
            camera_keys, camera_values = keys[:, :, tokens], values[:, :, tokens]
            pixel, visible = batch[f"target_pixel.{camera}"], batch[f"target_visible.{camera}"]
            scores, position = heads[camera](camera_keys, camera_values)
            # Dense supervision that values carry where their token is: the centre of every token's cell.
            own_error = nn.functional.mse_loss(
                heads[camera].token_positions(camera_values), _cell_centres(grid).expand(len(keys), -1, -1)
            )
            out[camera] = {
                "scores": scores,
                "labels": target_token(pixel.clamp(0, camera_size - 1), camera_size, grid),
                "position": position,
                "target": pixel / camera_size * 2 - 1,
                "visible": visible,
                "own_error": own_error,
            }
        return out

    def losses(camera_out: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """(pointing, position) losses over the examples whose target the camera sees."""
        visible = camera_out["visible"]
        if not visible.any():
            zero = camera_out["own_error"] * 0
            return zero, camera_out["own_error"]
        scores = camera_out["scores"][visible]
        pointing = nn.functional.cross_entropy(
            scores.flatten(0, 1), camera_out["labels"][visible].repeat_interleave(scores.shape[1])
        )
        position = nn.functional.mse_loss(camera_out["position"][visible], camera_out["target"][visible])
        return pointing, position + camera_out["own_error"]

    def evaluate() -> dict[str, tuple[float, float] | float]:
        """Per camera: pointing accuracy and pooled-position error in pixels, where the target is seen."""
        policy.eval()
        with torch.no_grad():
            out = read(eval_batch)
        policy.train()
        metrics = {}
        for camera in cameras:
            camera_out = out[camera]
            visible = camera_out["visible"]
            found = camera_out["scores"].mean(1).argmax(1) == camera_out["labels"]
            error = ((camera_out["position"] - camera_out["target"]) * camera_size / 2).norm(dim=1)
            metrics[camera] = (float(found[visible].float().mean()), float(error[visible].mean()))
        if target_readout_weight > 0:
            with torch.no_grad():
                target_error = (target_readout(out["state"]) - eval_batch["target"]).norm(dim=1)
            metrics["target_readout_cm"] = float(target_error.mean()) * TABLE_HALF * 100
        return metrics

    before = evaluate()
    policy.train()
    bar = tqdm(range(steps), desc="grounding pretraining", disable=not progress)
    for _ in bar:
        batch = _to_policy_batch(
            grounding_examples(rng, batch_size, camera_size, commands, rephrase_prob, ambiguous_share),
            tokenizer,
            config.max_state_dim,
            config.tokenizer_max_length,
            state_stats,
        )
        out = read(batch)
        per_camera = {camera: losses(out[camera]) for camera in cameras}
        pointing = sum(p for p, _ in per_camera.values())
        loss = pointing + POSITION_WEIGHT * sum(q for _, q in per_camera.values())
        if state_readout_weight > 0:
            read_state = state_readout(out["state"])
            loss = loss + state_readout_weight * nn.functional.mse_loss(
                read_state, batch["observation.state"][:, :STATE_READ_DIMS]
            )
        if target_readout_weight > 0:
            loss = loss + target_readout_weight * nn.functional.mse_loss(
                target_readout(out["state"]), batch["target"]
            )
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trained, 1.0)
        optimizer.step()
        scheduler.step()
        bar.set_postfix(pointing=f"{pointing.item():.3f}", loss=f"{loss.item():.3f}")
    after = evaluate()
    vlm.save_pretrained(vlm_dir)
    config.input_features = declared
    # Written as `make_tiny_backbone` writes it (relative VLM folder, SmolVLA's default freezing).
    config.vlm_model_name = VLM_SUBDIR
    config.freeze_vision_encoder = True
    config.train_expert_only = True
    policy.save_pretrained(backbone_dir)
    from safetensors.torch import save_file

    kept = {f"heads.{k}": v for k, v in heads.state_dict().items()}
    kept.update({f"state_readout.{k}": v for k, v in state_readout.state_dict().items()})
    if target_readout_weight > 0:
        kept.update({f"target_readout.{k}": v for k, v in target_readout.state_dict().items()})
    if state_stats is not None:
        kept["state_mean"], kept["state_std"] = state_stats
    save_file({k: v.detach().contiguous() for k, v in kept.items()}, str(backbone_dir / HEADS_FILE))
    result = {"seconds": time.perf_counter() - start}
    if target_readout_weight > 0:
        result["target_readout_cm_before"] = before["target_readout_cm"]
        result["target_readout_cm_after"] = after["target_readout_cm"]
    for camera in cameras:
        # The third-person camera keeps the unprefixed names (the first grounding runs had only it).
        prefix = "" if camera == "primary" else f"{camera}_"
        result[f"{prefix}accuracy_before"], result[f"{prefix}pixel_error_before"] = before[camera]
        result[f"{prefix}accuracy_after"], result[f"{prefix}pixel_error_after"] = after[camera]
        logger.info(
            "Grounding pretraining of %s, %s camera: target token found in %.0f%% -> %.0f%% of new scenes "
            "(where it is in view), position error %.1f -> %.1f pixels",
            backbone_dir,
            camera,
            100 * before[camera][0],
            100 * after[camera][0],
            before[camera][1],
            after[camera][1],
        )
    return result


def pointing(backbone_dir: str | Path, examples: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Where a grounded backbone's VLM points, read with the heads `pretrain_grounding` kept beside it.

    Args:
        backbone_dir: A directory grounded by `pretrain_grounding` (it holds `HEADS_FILE`).
        examples: Scenes in `grounding_examples`' layout: both cameras' images, "task",
            "observation.state" (raw; standardised with the grounding's own statistics) and
            "target_pixel.<camera>" / "target_visible.<camera>".

    Returns:
        Per camera: (found, visible), bool arrays (examples,): whether the head's best-scored image token
        is the target's, and whether the target lies inside that camera's image.
    """
    from safetensors.torch import load_file
    from transformers import AutoTokenizer

    from lerobot_fuse.backbones.tiny_backbone import VLM_SUBDIR

    backbone_dir = Path(backbone_dir)
    heads_path = backbone_dir / HEADS_FILE
    if not heads_path.is_file():
        raise FileNotFoundError(
            f"pointing: expected the grounding heads at {heads_path} (written by pretrain_grounding, i.e. "
            "`make-tiny-backbone --grounding-steps N`), found no such file"
        )
    saved = load_file(str(heads_path))
    policy = _load_with_both_cameras(backbone_dir).eval()
    config = policy.config
    camera_size = config.resize_imgs_with_padding[0]
    text_config = policy.model.vlm_with_expert.vlm.config.text_config
    cameras = [key.removeprefix("observation.images.") for key in config.image_features]
    state_stats = (saved["state_mean"], saved["state_std"]) if "state_mean" in saved else None
    batch = _to_policy_batch(
        examples,
        AutoTokenizer.from_pretrained(backbone_dir / VLM_SUBDIR),
        config.max_state_dim,
        config.tokenizer_max_length,
        state_stats,
    )
    with torch.no_grad():
        keys, values, _ = _last_layer_keys_values(policy, batch)
    per_camera = keys.shape[2] // len(cameras)
    grid = round(per_camera**0.5)
    out = {}
    for i, camera in enumerate(cameras):
        dot_product = f"heads.{camera}.log_sharpness" not in saved
        head = ExpertReadHead(text_config.num_key_value_heads, text_config.head_dim, dot_product)
        prefix = f"heads.{camera}."
        head.load_state_dict({k.removeprefix(prefix): v for k, v in saved.items() if k.startswith(prefix)})
        tokens = slice(i * per_camera, (i + 1) * per_camera)
        with torch.no_grad():
            scores, _ = head(keys[:, :, tokens], values[:, :, tokens])
        pixel = batch[f"target_pixel.{camera}"]
        found = scores.mean(1).argmax(1) == target_token(pixel.clamp(0, camera_size - 1), camera_size, grid)
        out[camera] = (found.numpy(), batch[f"target_visible.{camera}"].numpy())
    return out
