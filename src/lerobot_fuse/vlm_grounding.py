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
command that picks out one object or button by name or colour, the VLM must point at the target: a
linear head scores every token of the third-person camera from its own state, and a cross-entropy
asks for the token whose patch holds the target (a dense, easy signal; regressing x, y from the
command's tokens was tried first and stayed at chance after 400 steps). It runs
through SmolVLA's own prefix embedding and VLM forward, so what it learns is what the action expert
reads; afterwards the head is dropped and the VLM's weights are saved with `save_pretrained` into the
backbone's `vlm/` folder, from where SmolVLA loads them (`load_vlm_weights=true`), and the SmolVLA
checkpoint at the backbone's top level is rewritten with them.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

logger = logging.getLogger(__name__)

TABLE_HALF = 0.25  # metres: target x, y are regressed in units of the table's half-width
GROUNDING_TASKS = ("tabletop", "buttons")
CAMERAS = ("primary", "wrist")


def grounding_examples(rng: np.random.Generator, count: int, camera_size: int = 64) -> dict:
    """`count` (camera images, command, target x, y) examples from random `fuse_sim` scenes.

    Commands are the scene's simple instruction, or its visual one where that alone singles out the
    target (both name what a camera can see); the gripper starts from a random place above the table
    so the wrist camera sees different parts of the scene (up to three random moves from home).

    Returns:
        {"observation.images.<camera>": uint8 (count, H, W, 3), "task": list of str, "target": float32
        (count, 2) in table half-widths, "target_pixel": float32 (count, 2) column and row of the
        target's centre in the third-person image}.
    """
    from lerobot_fuse.language import COMMAND_ORDER
    from lerobot_fuse.sim.env import FuseSimEnv

    envs = {
        task: FuseSimEnv(
            task=task, sensors="vision", objects="all", camera_height=camera_size, camera_width=camera_size
        )
        for task in GROUNDING_TASKS
    }
    visual = COMMAND_ORDER.index("visual")
    images = {camera: [] for camera in CAMERAS}
    tasks, targets, pixels = [], [], []
    for _ in range(count):
        env = envs[GROUNDING_TASKS[int(rng.integers(len(GROUNDING_TASKS)))]]
        observation, _ = env.reset(seed=int(rng.integers(2**31)))
        for _ in range(int(rng.integers(4))):
            move = np.zeros(7, np.float32)
            move[:2] = rng.uniform(-0.05, 0.05, 2)
            move[6] = 1.0  # open: the gripper only travels above the table
            observation, *_ = env.step(move)
        scene = env.scene
        command = scene.simple_instruction
        if scene.unique_commands and scene.unique_commands[visual] and rng.random() < 0.5:
            command = scene.commands[visual]
        for camera in CAMERAS:
            images[camera].append(observation["pixels"][camera])
        tasks.append(command)
        target = env.target_position()
        targets.append(target[:2] / TABLE_HALF)
        pixels.append(env.cameras.world_to_pixel(target[:2], camera_size, camera_size, float(target[2])))
    batch = {f"observation.images.{camera}": np.stack(images[camera]) for camera in CAMERAS}
    batch["task"] = tasks
    batch["target"] = np.stack(targets).astype(np.float32)
    batch["target_pixel"] = np.stack(pixels).astype(np.float32)
    return batch


class PointingHead(nn.Module):
    """A score per image token from that token's own state (one linear readout, no query).

    The VLM must therefore mark the target *on the image token itself*, attending to the command inside
    its bidirectional prefix; the action expert then finds the mark with one fixed query. A head that
    matched a pooled-command query against the image tokens was tried first: it pointed as well (87%),
    but left the matching to the head, and the expert, which would have to redo it, did not (loss gap
    0.006 when instructions were swapped, 4% success, after 1000 steps).
    """

    def __init__(self, width: int) -> None:
        super().__init__()
        self.score = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 1))

    def forward(self, image_outputs: Tensor) -> Tensor:
        return self.score(image_outputs).squeeze(-1)


@contextmanager
def _without_last_vlm_layer(policy) -> Iterator[None]:
    """Runs the VLM without its last layer: the grounding must be readable where the expert reads.

    SmolVLA's action expert attends to the keys and values of every VLM layer, computed from each
    layer's *input*; the last layer's output reaches nobody. A head on the full VLM's outputs was
    measured to leave the expert blind to the instruction (loss gap 0.001 when instructions were
    swapped, after 1000 steps), so the head reads the input of the last layer instead.
    """
    with_expert = policy.model.vlm_with_expert
    text_model = with_expert.get_vlm_model().text_model
    layers = text_model.layers
    text_model.layers = layers[:-1]
    with_expert.num_vlm_layers = len(layers) - 1
    try:
        yield
    finally:
        text_model.layers = layers
        with_expert.num_vlm_layers = len(layers)


def _image_outputs(policy, batch: dict) -> Tensor:
    """SmolVLA's prefix (cameras, command, zero state) through its VLM, up to the last layer's input.

    Returns:
        The outputs at the first (third-person) camera's tokens.
    """
    from lerobot.policies.smolvla.modeling_smolvla import make_att_2d_masks

    model = policy.model
    images, img_masks = policy.prepare_images(batch)
    state = policy.prepare_state(batch)
    tokens, token_mask = batch["tokens"], batch["token_mask"]
    prefix, pad_masks, att_masks = model.embed_prefix(images, img_masks, tokens, token_mask, state=state)
    with _without_last_vlm_layer(policy):
        outputs, _ = model.vlm_with_expert.forward(
            attention_mask=make_att_2d_masks(pad_masks, att_masks),
            position_ids=torch.cumsum(pad_masks, dim=1) - 1,
            past_key_values=None,
            inputs_embeds=[prefix, None],
            use_cache=True,  # a prefix-only pass, as SmolVLA's inference prefill (every layer self-attends)
        )
    # The prefix is [camera 1 tokens, camera 2 tokens, command tokens, state] (SmolVLA's `embed_prefix`
    # without image special tokens, its default).
    per_camera = model.vlm_with_expert.embed_image(images[0][:1]).shape[1]
    return outputs[0][:, :per_camera]


def _to_policy_batch(examples: dict, tokenizer, state_dim: int, max_length: int) -> dict:
    batch = {
        key: torch.from_numpy(value).permute(0, 3, 1, 2).float() / 255.0
        for key, value in examples.items()
        if key.startswith("observation.images.")
    }
    size = len(examples["task"])
    batch["observation.state"] = torch.zeros(size, state_dim)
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
    batch["target_pixel"] = torch.from_numpy(examples["target_pixel"])
    return batch


def target_token(target_pixel: Tensor, image_size: int, grid: int) -> Tensor:
    """Index (row-major) of the image token whose patch holds each target pixel (column, row)."""
    cell = (target_pixel / image_size * grid).long().clamp(0, grid - 1)
    return cell[:, 1] * grid + cell[:, 0]


def pretrain_grounding(
    backbone_dir: str | Path,
    steps: int = 1500,
    batch_size: int = 32,
    lr: float = 1e-3,
    seed: int = 0,
    eval_examples: int = 256,
    progress: bool = True,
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

    Returns:
        {"accuracy_before", "accuracy_after", "seconds"}: the share of held-out scenes in which the
        highest-scoring image token is the target's, before and after.
    """
    from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from tqdm import tqdm
    from transformers import AutoTokenizer

    from lerobot_fuse.backbones.tiny_backbone import VLM_SUBDIR

    start = time.perf_counter()
    backbone_dir = Path(backbone_dir)
    vlm_dir = backbone_dir / VLM_SUBDIR
    torch.manual_seed(seed)
    config = PreTrainedConfig.from_pretrained(backbone_dir)
    config.vlm_model_name = str(vlm_dir.resolve())
    config.freeze_vision_encoder = False  # the whole VLM learns, vision tower included
    config.train_expert_only = False
    camera_size = config.resize_imgs_with_padding[0]
    # Grounding sees both simulator cameras, whichever the checkpoint declares (restored when saving).
    declared = dict(config.input_features)
    for camera in CAMERAS:
        key = f"observation.images.{camera}"
        config.input_features[key] = PolicyFeature(FeatureType.VISUAL, (3, camera_size, camera_size))
    policy = SmolVLAPolicy.from_pretrained(backbone_dir, config=config)
    tokenizer = AutoTokenizer.from_pretrained(vlm_dir)
    vlm = policy.model.vlm_with_expert.vlm
    head = PointingHead(vlm.config.text_config.hidden_size)
    if config.add_image_special_tokens:
        raise ValueError("pretrain_grounding: expected SmolVLA's default add_image_special_tokens=False")
    trained = list(vlm.parameters()) + list(head.parameters())
    optimizer = torch.optim.AdamW(trained, lr=lr, weight_decay=0.01)
    warmup = max(1, steps // 20)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (1 + np.cos(np.pi * min(1.0, s / max(1, steps)))),
    )
    rng = np.random.default_rng(seed)
    eval_batch = _to_policy_batch(
        grounding_examples(np.random.default_rng(seed + 1), eval_examples, camera_size),
        tokenizer,
        config.max_state_dim,
        config.tokenizer_max_length,
    )

    def scores_and_labels(batch: dict) -> tuple[Tensor, Tensor]:
        image_outputs = _image_outputs(policy, batch)
        grid = round(image_outputs.shape[1] ** 0.5)
        labels = target_token(batch["target_pixel"], camera_size, grid)
        return head(image_outputs), labels

    def evaluate() -> float:
        policy.eval()
        with torch.no_grad():
            scores, labels = scores_and_labels(eval_batch)
        policy.train()
        return float((scores.argmax(1) == labels).float().mean())

    before = evaluate()
    policy.train()
    bar = tqdm(range(steps), desc="grounding pretraining", disable=not progress)
    for _ in bar:
        batch = _to_policy_batch(
            grounding_examples(rng, batch_size, camera_size),
            tokenizer,
            config.max_state_dim,
            config.tokenizer_max_length,
        )
        scores, labels = scores_and_labels(batch)
        loss = nn.functional.cross_entropy(scores, labels)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trained, 1.0)
        optimizer.step()
        scheduler.step()
        bar.set_postfix(loss=f"{loss.item():.4f}")
    after = evaluate()
    vlm.save_pretrained(vlm_dir)
    config.input_features = declared
    # Written as `make_tiny_backbone` writes it (relative VLM folder, SmolVLA's default freezing).
    config.vlm_model_name = VLM_SUBDIR
    config.freeze_vision_encoder = True
    config.train_expert_only = True
    policy.save_pretrained(backbone_dir)
    result = {"accuracy_before": before, "accuracy_after": after, "seconds": time.perf_counter() - start}
    logger.info(
        "Grounding pretraining of %s: the target's image token found in %.0f%% -> %.0f%% of new scenes (%.0f s)",
        backbone_dir,
        100 * before,
        100 * after,
        result["seconds"],
    )
    return result
