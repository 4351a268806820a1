"""Per-layer measurements of grounded `cpu` backbones before behaviour cloning (docs/reproduce.md row 47).

Usage: HF_HUB_OFFLINE=1 python examples/backbone_layer_probe.py BACKBONE [BACKBONE ...]

For 600 grounding scenes (`vlm_grounding.grounding_examples`, seed 4242, not those of any grounding run),
each backbone's prefix (both cameras, command, state) goes through its VLM as the inference prefill runs
it, and for every layer's cached keys and values, what SmolVLA's action expert attends to, it prints:

- ``rms_k``, ``rms_v``: their root mean square at the image tokens;
- ``instr_<camera>``: how far the image tokens' values move when each scene gets another scene's
  command, divided by how far they move when it gets another scene's images (0 at layer 0, whose keys
  and values come from the image alone); ``instrK_<camera>`` the same for the keys;
- ``probe_<camera>``: held-out R^2 (200 scenes) of a ridge regression from that camera's image-token
  values, all tokens flattened, to the target's table x, y (the best of five ridge strengths);
- ``probe_state``: the same from the state token's key and value to the gripper's x, y, z.

The rows are also written to ``backbone_layer_probe.json`` in the working directory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from transformers import AutoTokenizer

from lerobot_fuse.backbones.tiny_backbone import VLM_SUBDIR
from lerobot_fuse.vlm_grounding import (
    CAMERAS,
    _load_with_both_cameras,
    _to_policy_batch,
    grounding_examples,
    prefix_keys_values,
)

SCENES, FIT = 600, 400
CHUNK = 100


def ridge_r2(features: np.ndarray, targets: np.ndarray) -> float:
    """Held-out R^2 of a ridge fit on the first `FIT` rows, best over five strengths (dual form)."""
    features = (features - features[:FIT].mean(0)) / (features[:FIT].std(0) + 1e-6)
    offset = targets[:FIT].mean(0)
    fit, held_out = features[:FIT], features[FIT:]
    gram = fit @ fit.T
    best = -np.inf
    for strength in (1.0, 10.0, 100.0, 1000.0, 10000.0):
        coefficients = np.linalg.solve(gram + strength * np.eye(FIT), targets[:FIT] - offset)
        predicted = held_out @ (fit.T @ coefficients) + offset
        residual = ((predicted - targets[FIT:]) ** 2).sum()
        best = max(best, 1 - residual / ((targets[FIT:] - offset) ** 2).sum())
    return float(best)


def layer_arrays(policy, tokenizer, examples: dict, state_stats) -> tuple[list, int]:
    """Per layer: image-token keys, values (scenes, heads, tokens, dim) and state key+value (scenes, d)."""
    layers = []
    for start in range(0, SCENES, CHUNK):
        part = {key: value[start : start + CHUNK] for key, value in examples.items()}
        batch = _to_policy_batch(
            part, tokenizer, policy.config.max_state_dim, policy.config.tokenizer_max_length, state_stats
        )
        cache, per_camera, cameras = prefix_keys_values(policy, batch)
        image_tokens = cameras * per_camera
        layers.append(
            [
                (
                    keys[:, :, :image_tokens].numpy(),
                    values[:, :, :image_tokens].numpy(),
                    torch.cat([keys[:, :, -1].flatten(1), values[:, :, -1].flatten(1)], 1).numpy(),
                )
                for keys, values in cache
            ]
        )
    merged = [
        tuple(np.concatenate(parts) for parts in zip(*per_layer, strict=True))
        for per_layer in zip(*layers, strict=True)
    ]
    return merged, per_camera


def main(backbones: list[str]) -> None:
    torch.set_grad_enabled(False)
    examples = grounding_examples(np.random.default_rng(4242), SCENES, 64)
    other = np.random.default_rng(7).permutation(SCENES)
    states = torch.from_numpy(examples["observation.state"])
    state_stats = (states.mean(0), states.std(0).clamp_min(1e-3))
    other_command = dict(examples, task=[examples["task"][j] for j in other])
    other_images = dict(examples)
    for camera in CAMERAS:
        other_images[f"observation.images.{camera}"] = examples[f"observation.images.{camera}"][other]
    report = {}
    for backbone in backbones:
        policy = _load_with_both_cameras(Path(backbone)).eval()
        tokenizer = AutoTokenizer.from_pretrained(Path(backbone) / VLM_SUBDIR)
        recorded, per_camera = layer_arrays(policy, tokenizer, examples, state_stats)
        commands_swapped, _ = layer_arrays(policy, tokenizer, other_command, state_stats)
        images_swapped, _ = layer_arrays(policy, tokenizer, other_images, state_stats)
        rows = []
        for layer, (keys, values, state) in enumerate(recorded):
            row = {
                "layer": layer,
                "rms_k": float(np.sqrt((keys**2).mean())),
                "rms_v": float(np.sqrt((values**2).mean())),
            }
            for index, camera in enumerate(CAMERAS):
                tokens = slice(index * per_camera, (index + 1) * per_camera)
                for name, kind in (("instr", 1), ("instrK", 0)):
                    here = recorded[layer][kind][:, :, tokens]
                    moved_by_command = np.linalg.norm(
                        (commands_swapped[layer][kind][:, :, tokens] - here).reshape(SCENES, -1), axis=1
                    )
                    moved_by_images = np.linalg.norm(
                        (images_swapped[layer][kind][:, :, tokens] - here).reshape(SCENES, -1), axis=1
                    )
                    row[f"{name}_{camera}"] = float(moved_by_command.mean() / moved_by_images.mean())
                flattened = values[:, :, tokens].transpose(0, 2, 1, 3).reshape(SCENES, -1)
                row[f"probe_{camera}"] = ridge_r2(flattened, examples["target"])
            row["probe_state"] = ridge_r2(state, examples["observation.state"][:, :3])
            rows.append(row)
        report[backbone] = rows
        print(backbone)
        for row in rows:
            print(
                "  "
                + "  ".join(
                    f"{key}={value:.3f}" if isinstance(value, float) else f"{key}={value}"
                    for key, value in row.items()
                )
            )
    Path("backbone_layer_probe.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
