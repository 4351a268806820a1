"""Experiment only (docs/reproduce.md rows 53 and 56): the grounding's own target estimate in SmolVLA's state.

A backbone grounded by `lerobot-fuse make-tiny-backbone --grounding-steps N` keeps, beside its VLM, one
`ExpertReadHead` per camera (`grounding_heads.safetensors`): a fixed query over the last VLM layer's
image-token keys that points at the named object, and a linear map of the values it pools that gives the
object's pixel position. This script runs those heads on the policy's own frozen VLM and writes, per camera,
the pooled position (2 numbers) and the peak attention weight (1) into the padding of the normalised state
(SmolVLA pads the state to `max_state_dim`, so the checkpoint's features are unchanged), in training and in
evaluation alike. It is the non-privileged counterpart of the `privileged_target` probe and is kept out of
the recipes: it patches `SmolVLAPolicy.prepare_state` for the process it runs in.

`--hold first` gives every frame the estimate of its episode's first frame (data set batches: looked up by
`episode_index`, computed once per episode before the first step; evaluation: computed at the first chunk
after `reset` and kept), the test of whether an estimate that stays put is read where a jittering one was not.

Usage (the flags after `--` are lerobot-train's or lerobot-eval's own; the VLM must stay frozen):
    python examples/grounding_estimate_in_state.py train --backbone bb --hold first -- \\
        --policy.path=bb --policy.vlm_model_name=$PWD/bb/vlm --policy.train_expert_only=true ...
    python examples/grounding_estimate_in_state.py eval --backbone bb --hold first -- \\
        --policy.path=runs/x/checkpoints/002000/pretrained_model --env.type=fuse_sim ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch import Tensor

ESTIMATE_OFFSET = 7  # the estimate follows fuse_sim's 7 state entries (fingertip pose and opening)
PER_CAMERA = 3  # pooled x, y in [-1, 1] image coordinates and the peak attention weight


class GroundingEstimator:
    """Runs a grounded backbone's heads on a SmolVLA policy's prefix (last VLM layer, image tokens)."""

    def __init__(self, backbone_dir: Path, cameras: list[str]) -> None:
        from safetensors.torch import load_file

        from lerobot_fuse.vlm_grounding import HEADS_FILE

        self.saved = load_file(str(backbone_dir / HEADS_FILE))
        self.cameras = cameras
        self.heads: dict | None = None
        self.per_camera: int | None = None

    def _build_heads(self, policy) -> None:
        from lerobot_fuse.vlm_grounding import ExpertReadHead

        text_config = policy.model.vlm_with_expert.vlm.config.text_config
        self.heads = {}
        for camera in self.cameras:
            prefix = f"heads.{camera}."
            weights = {k.removeprefix(prefix): v for k, v in self.saved.items() if k.startswith(prefix)}
            if not weights:
                raise KeyError(f"grounding heads: no '{prefix}*' in {sorted(self.saved)[:6]}...")
            head = ExpertReadHead(
                text_config.num_key_value_heads, text_config.head_dim, "log_sharpness" not in weights
            )
            head.load_state_dict(weights)
            self.heads[camera] = head.eval()

    @torch.no_grad()
    def __call__(self, policy, batch: dict, state: Tensor) -> Tensor:
        """(B, cameras * 3): each camera's pooled target position and peak attention weight."""
        from lerobot_fuse.vlm_grounding import prefix_cache

        if self.heads is None:
            self._build_heads(policy)
        images, img_masks = policy.prepare_images(batch)
        tokens, token_mask = (
            batch["observation.language.tokens"],
            batch["observation.language.attention_mask"],
        )
        keys, values = prefix_cache(policy, images, img_masks, tokens, token_mask, state)[-1]
        if self.per_camera is None:  # image tokens per camera: fixed by the checkpoint, found once
            self.per_camera = policy.model.vlm_with_expert.embed_image(images[0][:1]).shape[1]
        per_camera = self.per_camera
        declared = [key.removeprefix("observation.images.") for key in policy.config.image_features]
        parts = []
        for camera in self.cameras:
            i = declared.index(camera)
            span = slice(i * per_camera, (i + 1) * per_camera)
            scores, position = self.heads[camera](keys[:, :, span], values[:, :, span])
            peak = scores.softmax(-1).mean(1).max(-1).values
            parts.append(torch.cat([position, peak[:, None]], dim=1))
        return torch.cat(parts, dim=1).float()


def _first_frame_estimates(estimator: GroundingEstimator, policy, dataset_root: str, repo_id: str) -> dict:
    """{episode_index: estimate of its first frame}, from the data set's frames and the policy's VLM."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from transformers import AutoTokenizer

    dataset = LeRobotDataset(repo_id, root=dataset_root)
    tokenizer = AutoTokenizer.from_pretrained(policy.config.vlm_model_name)
    starts = [int(i) for i in dataset.meta.episodes["dataset_from_index"]]
    estimates = {}
    for chunk in range(0, len(starts), 32):
        items = [dataset[i] for i in starts[chunk : chunk + 32]]
        batch = {k: torch.stack([item[k] for item in items]) for k in policy.config.image_features}
        # As SmolVLA's processor: the instruction ends with a newline, padded to the longest.
        encoded = tokenizer(
            [item["task"] + "\n" for item in items],
            padding="longest",
            truncation=True,
            max_length=policy.config.tokenizer_max_length,
            return_tensors="pt",
        )
        batch["observation.language.tokens"] = encoded["input_ids"]
        batch["observation.language.attention_mask"] = encoded["attention_mask"].bool()
        # The image tokens attend to images and command only, so the state does not change the estimate.
        state = torch.zeros(len(items), policy.config.max_state_dim)
        for item, estimate in zip(items, estimator(policy, batch, state), strict=True):
            estimates[int(item["episode_index"])] = estimate
    return estimates


def install(
    backbone_dir: Path,
    cameras: list[str],
    hold: str,
    dataset: tuple[str, str] | None,
    stats_path: Path | None = None,
) -> None:
    """Patches `SmolVLAPolicy.prepare_state` (and `reset`) to write the estimate into the state.

    With `stats_path`, the estimate is standardised like the rest of the state: with the mean and std
    stored there, or, where the file does not exist yet, with those of the data set's first-frame
    estimates, which are then written to it (train first, evaluate with the same file).
    """
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    estimator = GroundingEstimator(backbone_dir, cameras)
    original_prepare_state = SmolVLAPolicy.prepare_state
    original_reset = SmolVLAPolicy.reset
    first_frames: dict = {}
    stats: dict = {}

    def standardise(estimate: Tensor) -> Tensor:
        if stats_path is None:
            return estimate
        if not stats:
            if stats_path.is_file():
                stats.update(torch.load(stats_path))
            else:
                if not first_frames:
                    raise FileNotFoundError(f"--stats: {stats_path} does not exist; train with it first")
                values = torch.stack(list(first_frames.values()))
                stats.update(mean=values.mean(0), std=values.std(0).clamp_min(1e-3))
                stats_path.parent.mkdir(parents=True, exist_ok=True)
                torch.save(stats, stats_path)
        return (estimate - stats["mean"]) / stats["std"]

    def prepare_state(self, batch):
        state = original_prepare_state(self, batch).clone()
        width = PER_CAMERA * len(cameras)
        if ESTIMATE_OFFSET + width > state.shape[1]:
            raise ValueError(
                f"the estimate needs {ESTIMATE_OFFSET + width} state entries, has {state.shape[1]}"
            )
        # Data set batches (training, `input-probe`) name their episode; simulator observations do not.
        if hold == "first" and "episode_index" in batch:
            if not first_frames:
                if dataset is None:
                    raise ValueError("--hold first in training needs the data set (--dataset.root/repo_id)")
                first_frames.update(_first_frame_estimates(estimator, self, *dataset))
            episodes = batch["episode_index"].reshape(-1).tolist()
            estimate = torch.stack([first_frames[int(e)] for e in episodes])
        elif hold == "first":
            if getattr(self, "_held_estimate", None) is None:
                self._held_estimate = estimator(self, batch, state)
            estimate = self._held_estimate
        else:
            estimate = estimator(self, batch, state)
        state[:, ESTIMATE_OFFSET : ESTIMATE_OFFSET + width] = standardise(estimate).to(state)
        return state

    def reset(self):
        original_reset(self)
        self._held_estimate = None

    SmolVLAPolicy.prepare_state = prepare_state
    SmolVLAPolicy.reset = reset


def _flag(arguments: list[str], name: str) -> str | None:
    for argument in arguments:
        if argument.startswith(f"{name}="):
            return argument.split("=", 1)[1]
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=["train", "eval"])
    parser.add_argument("--backbone", required=True, type=Path, help="grounded make-tiny-backbone dir")
    parser.add_argument("--hold", choices=["none", "first"], default="none")
    parser.add_argument("--cameras", nargs="+", default=["primary", "wrist"])
    parser.add_argument("--stats", type=Path, default=None, help="standardise the estimate (see install)")
    if "--" not in sys.argv:
        parser.error("expected '--' before lerobot-train's or lerobot-eval's own flags")
    split = sys.argv.index("--")
    args = parser.parse_args(sys.argv[1:split])
    forwarded = sys.argv[split + 1 :]
    root, repo_id = _flag(forwarded, "--dataset.root"), _flag(forwarded, "--dataset.repo_id")
    install(args.backbone, args.cameras, args.hold, (root, repo_id) if root and repo_id else None, args.stats)
    sys.argv = [f"lerobot-{args.mode}", *forwarded]
    if args.mode == "train":
        from lerobot.scripts.lerobot_train import main as run
    else:
        from lerobot.scripts.lerobot_eval import main as run
    run()


if __name__ == "__main__":
    main()
