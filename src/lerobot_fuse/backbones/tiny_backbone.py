"""`lerobot-fuse make-tiny-backbone`: a randomly initialised backbone checkpoint that loads with no network.

``--backbone smolvla`` (the default, described below), ``pi0`` or ``pi05`` (a PI0/PI05 checkpoint written by
`save_pretrained` of LeRobot's policy class, with a byte-level BPE tokenizer in ``tokenizer/``; see
`lerobot_fuse.backbones.paligemma` for the sizes LeRobot's configs cannot name), or ``multi_task_dit`` (a
`MultiTaskDiTPolicy` checkpoint with its CLIP and tokenizer in ``clip/``; ``--size tiny`` or ``base``, see
`lerobot_fuse.backbones.multi_task_dit.make_tiny_multi_task_dit`).

The directory holds a LeRobot SmolVLA policy checkpoint (``config.json``, ``model.safetensors``) and, in
``vlm/``, the SmolVLM it points at (config, a byte-level BPE tokenizer trained here with `tokenizers`, the
image and video processors), everything written by the libraries' own ``save_pretrained``. ``--size tiny``
trains and acts on a CPU (the tests); ``--size cpu`` is the CPU reproduction's, with image tokens fine
enough to tell `fuse_sim` objects apart; ``--size base`` has the architecture of ``lerobot/smolvla_base``
(its published config values, random weights) for realistic benchmarks. ``--grounding-steps N`` then
pretrains the VLM on simulator images (``lerobot_fuse.vlm_grounding``), so that, like a real VLM, it
knows what the instructions' words look like.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
from pathlib import Path

from lerobot_fuse.language import COMMAND_ORDER, button_commands, rephrase, template_commands
from lerobot_fuse.resources import cpu_preset

VLM_SUBDIR = "vlm"
GROUNDING_RESULT = "grounding.json"  # what `--grounding-steps` measured, beside the checkpoint
# Builders of the backbones other than SmolVLA: (out_dir, size, seed, cameras, state_dim) -> directory.
BACKBONE_BUILDERS = {
    "pi0": "lerobot_fuse.backbones.pi0:make_tiny_pi0",
    "pi05": "lerobot_fuse.backbones.pi05:make_tiny_pi05",
    "multi_task_dit": "lerobot_fuse.backbones.multi_task_dit:make_tiny_multi_task_dit",
}
BACKBONE_CHOICES = ["smolvla", *BACKBONE_BUILDERS]

# FuSe settings that pair with the tiny backbone: small tactile/audio encoders and heads, so a training
# step takes a fraction of a second on a CPU (the paper's ViT-S/16 and ResNet-26 dominate otherwise).
# Defined once, in configs/model_size/tiny.yaml (the recipes' `model_size=tiny`); see `resources.cpu_preset`.
# Give them as `--policy.<name>=<value>` to lerobot-train (see `cpu_policy_flags`).
CPU_FUSE_OVERRIDES: dict = cpu_preset()


def cpu_policy_flags(**extra) -> list[str]:
    """`CPU_FUSE_OVERRIDES` (updated with `extra`) as lerobot-train command-line flags."""
    flags = []
    for key, value in {**CPU_FUSE_OVERRIDES, **extra}.items():
        if isinstance(value, tuple | list):
            value = "[" + ",".join(map(str, value)) + "]"
        flags.append(f"--policy.{key}={value}")
    return flags


IMAGE_SPECIAL_TOKENS = {
    "fake_image_token": "<fake_token_around_image>",
    "image_token": "<image>",
    "global_image_token": "<global-img>",
    "end_of_utterance_token": "<end_of_utterance>",
}
PAD_TOKEN = "<|pad|>"

# Architecture values. `base` follows lerobot/smolvla_base (SmolVLM2-500M-Video-Instruct, 16 VLM layers).
SIZES: dict[str, dict] = {
    "tiny": {
        "text": dict(
            hidden_size=64,
            intermediate_size=128,
            num_hidden_layers=4,
            num_attention_heads=4,
            num_key_value_heads=2,
            head_dim=16,
            max_position_embeddings=512,
        ),
        "vision": dict(
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            image_size=64,
            patch_size=16,
        ),
        "scale_factor": 2,
        "vocab_size": 1024,
        "smolvla": dict(num_vlm_layers=4, resize_imgs_with_padding=(64, 64), chunk_size=4, n_action_steps=4),
    },
    # The reproduction's CPU size: 64 image tokens per camera (patch 8, no pixel shuffle) so that a
    # fuse_sim object, a few pixels wide, falls in a token of its own; a 4x wider language model.
    "cpu": {
        "text": dict(
            hidden_size=128,
            intermediate_size=256,
            num_hidden_layers=4,
            num_attention_heads=4,
            num_key_value_heads=2,
            head_dim=32,
            max_position_embeddings=1024,
        ),
        "vision": dict(
            hidden_size=64,
            intermediate_size=128,
            num_hidden_layers=2,
            num_attention_heads=2,
            image_size=64,
            patch_size=8,
        ),
        "scale_factor": 1,
        "vocab_size": 1024,
        # A chunk of 4 is learned, but a new one is drawn every step: on fuse_sim tabletop that took five
        # policies on two backbone seeds from 96/250 to 139/250 successes (seed 0 gained nothing; see
        # docs/reproduce.md row 65). `--policy.n_action_steps=4` in lerobot-train/eval restores chunks.
        "smolvla": dict(num_vlm_layers=4, resize_imgs_with_padding=(64, 64), chunk_size=4, n_action_steps=1),
    },
    "base": {
        "text": dict(
            hidden_size=960,
            intermediate_size=2560,
            num_hidden_layers=32,
            num_attention_heads=15,
            num_key_value_heads=5,
            head_dim=64,
            max_position_embeddings=8192,
            rope_theta=100000.0,
        ),
        "vision": dict(
            hidden_size=768,
            intermediate_size=3072,
            num_hidden_layers=12,
            num_attention_heads=12,
            image_size=512,
            patch_size=16,
        ),
        "scale_factor": 4,
        "vocab_size": 49280,
        "smolvla": dict(
            num_vlm_layers=16, resize_imgs_with_padding=(512, 512), chunk_size=50, n_action_steps=50
        ),
    },
}


def _tokenizer_corpus() -> list[str]:
    """Sentences covering the project's instruction vocabulary, so the tiny tokenizer splits them sensibly."""
    objects = [
        ("silver keys", "silver, large", "metallic, sharp", "jangly"),
        ("yellow block", "yellow, rectangle", "wooden, matte", "solid"),
        ("rubber duck", "rubbery, irregular", "rubbery", "squeaky"),
        ("foam ball", "foam, pocked", "squishy", "quiet"),
        ("green cloth", "green", "fibrous", None),
        ("blue paper", "blue", "crinkly", "crinkly"),
        ("brown shell", "brown", "spiky", None),
        ("white rope", "white", "corded", None),
        ("green pepper", "green", "slick", None),
        ("green sponge", "green", "spongey", None),
    ]
    sentences = []
    for name, visual, tactile, audio in objects:
        for command in template_commands(name, visual, tactile, audio):
            sentences += [command, *rephrase(command, 5)]
    for color, sound in [
        ("red", "whistling"),
        ("orange", "rap"),
        ("yellow", "barking"),
        ("pink", "piano"),
        ("green", "metal"),
        ("purple", "squeaking"),
        ("blue", None),
    ]:
        sentences += [c for c in button_commands(color, sound) if c]
    sentences.append("Grab the object that has the same color as the button that plays whistling.")
    sentences += [name.replace(",", " ") for name in COMMAND_ORDER if name]
    return sentences


def tiny_policy_features(cameras, image_side: int, state_dim: int) -> tuple[dict, dict]:
    """The (input, output) features of a tiny checkpoint: square cameras, a state vector, 7-D actions."""
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        f"observation.images.{camera}": PolicyFeature(FeatureType.VISUAL, (3, image_side, image_side))
        for camera in cameras
    }
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (state_dim,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (7,))}


def build_tokenizer(vocab_size: int):
    """Trains a byte-level BPE tokenizer locally and wraps it the way SmolVLA and SmolVLM expect."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    specials = [PAD_TOKEN, "<|bos|>", "<|eos|>", *IMAGE_SPECIAL_TOKENS.values(), "<video>"]
    backend = Tokenizer(models.BPE())
    backend.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    backend.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=specials,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    backend.train_from_iterator(_tokenizer_corpus(), trainer=trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=backend,
        pad_token=PAD_TOKEN,
        bos_token="<|bos|>",
        eos_token="<|eos|>",
        extra_special_tokens=dict(IMAGE_SPECIAL_TOKENS),
    )


def build_vlm_dir(out_dir: Path, size: str = "tiny") -> Path:
    """Writes a randomly initialised SmolVLM (config, tokenizer, processors) with `save_pretrained`."""
    from transformers import (
        SmolVLMConfig,
        SmolVLMForConditionalGeneration,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    spec = SIZES[size]
    out_dir.mkdir(parents=True, exist_ok=True)
    tokenizer = build_tokenizer(spec["vocab_size"])
    vocab_size = max(spec["vocab_size"], len(tokenizer))
    image_size = spec["vision"]["image_size"]
    config = SmolVLMConfig(
        text_config=dict(
            model_type="llama", vocab_size=vocab_size, pad_token_id=tokenizer.pad_token_id, **spec["text"]
        ),
        vision_config=spec["vision"],
        scale_factor=spec["scale_factor"],
        image_token_id=tokenizer.convert_tokens_to_ids(IMAGE_SPECIAL_TOKENS["image_token"]),
        pad_token_id=tokenizer.pad_token_id,
    )
    config.save_pretrained(out_dir)
    if size != "base":
        # Small enough to store; `base` writes only the config (SmolVLA builds random weights from it).
        SmolVLMForConditionalGeneration(config).save_pretrained(out_dir)
    image_seq_len = (image_size // spec["vision"]["patch_size"]) ** 2 // spec["scale_factor"] ** 2
    size_dict = {"longest_edge": image_size}
    processor = SmolVLMProcessor(
        image_processor=SmolVLMImageProcessor(
            size=size_dict, max_image_size=size_dict, do_image_splitting=False
        ),
        tokenizer=tokenizer,
        video_processor=SmolVLMVideoProcessor(size=size_dict, max_image_size=size_dict),
        image_seq_len=image_seq_len,
    )
    processor.save_pretrained(out_dir)
    return out_dir


def make_tiny_backbone(
    out_dir: str | Path,
    size: str = "tiny",
    seed: int = 0,
    cameras: tuple[str, ...] = ("primary",),
    state_dim: int = 8,
    backbone: str = "smolvla",
) -> Path:
    """Writes a SmolVLA policy checkpoint plus the SmolVLM directory it points at (or a pi0/pi05 one).

    Args:
        out_dir: Directory to create. The policy checkpoint goes at its top level, the VLM in `vlm/`.
        size: "tiny" (about 0.5M parameters, 4 image tokens per camera: the test suite's), "cpu" (1.4M
            parameters, 64 image tokens per camera: the CPU reproduction's) or "base" (the
            `lerobot/smolvla_base` architecture).
        seed: Seed of the random initialisation.
        cameras: Camera names of the checkpoint's input features (``observation.images.<name>``).
        state_dim: Size of its ``observation.state``. With the cameras, these make the checkpoint a
            complete LeRobot policy for a data set of that shape: `lerobot-train --policy.path=DIR`
            finetunes it (its processors are saved too; the data set's statistics replace theirs).
        backbone: "smolvla", "pi0"/"pi05" (sizes "tiny", "cpu", "small" and "base"; see
            `lerobot_fuse.backbones.paligemma.write_tiny_checkpoint`) or "multi_task_dit" (sizes "tiny"
            and "base").

    Returns:
        The checkpoint directory, usable as FuSe's `backbone_path` or SmolVLA's `pretrained_path`.
    """
    import torch
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

    if backbone in BACKBONE_BUILDERS:
        module, name = BACKBONE_BUILDERS[backbone].split(":")
        build = getattr(importlib.import_module(module), name)
        directory = build(out_dir, size, seed, tuple(cameras), state_dim)
        logging.info("Wrote a %s %s backbone to %s", size, backbone, directory)
        return directory
    if backbone != "smolvla":
        raise ValueError(f"--backbone must be one of {BACKBONE_CHOICES}, found {backbone!r}")
    if size not in SIZES:
        raise ValueError(f"--size must be one of {sorted(SIZES)}, found {size!r}")
    out_dir = Path(out_dir)
    vlm_dir = build_vlm_dir(out_dir / VLM_SUBDIR, size)
    torch.manual_seed(seed)
    image_size = SIZES[size]["vision"]["image_size"]
    inputs, outputs = tiny_policy_features(cameras, image_size, state_dim)
    config = SmolVLAConfig(
        vlm_model_name=str(vlm_dir.resolve()),
        load_vlm_weights=False,
        device="cpu",
        push_to_hub=False,
        input_features=inputs,
        output_features=outputs,
        **SIZES[size]["smolvla"],
    )
    policy = SmolVLAPolicy(config)
    # SmolVLA's own processors, so `lerobot-train --policy.path=DIR` can finetune the checkpoint. Their
    # tokenizer step names the VLM folder by its absolute path (LeRobot stores the name, not the files).
    for processor in make_smolvla_pre_post_processors(config, dataset_stats=None):
        processor.save_pretrained(out_dir)
    # The checkpoint names its VLM relative to itself so the directory can be moved or shared.
    policy.config.vlm_model_name = VLM_SUBDIR
    policy.save_pretrained(out_dir)
    n_params = sum(p.numel() for p in policy.parameters())
    logging.info("Wrote a %s SmolVLA backbone (%.2fM parameters) to %s", size, n_params / 1e6, out_dir)
    return out_dir


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "make-tiny-backbone",
        help="write a random SmolVLA, pi0, pi05 (tiny or published-size) or Multi-Task DiT (tiny or "
        "LeRobot's default size) checkpoint offline",
    )
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--backbone", choices=BACKBONE_CHOICES, default="smolvla")
    parser.add_argument(
        "--size",
        choices=["tiny", "cpu", "small", "base"],
        default="tiny",
        help="tiny (tests), cpu (the reproduction's; SmolVLA: 64 image tokens per camera, a new 4-action "
        "chunk every step), small (pi0/pi05 only: LeRobot's gemma_300m variant, config only) or base "
        "(published architecture; pi0/pi05 config only; multi_task_dit: LeRobot's default DiT over CLIP "
        "ViT-B/16, about 200M parameters); multi_task_dit has no cpu size",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--cameras", nargs="+", default=["primary"], help="camera names of the checkpoint's input features"
    )
    parser.add_argument("--state-dim", type=int, default=8, help="size of its observation.state")
    parser.add_argument(
        "--grounding-steps",
        type=int,
        default=0,
        help="then pretrain the VLM to point at named objects in fuse_sim scenes for this many steps "
        "(the stand-in for a VLM's image-text pretraining; see lerobot_fuse.vlm_grounding)",
    )
    parser.add_argument(
        "--grounding-commands",
        choices=["visual", "visual_tactile"],
        default="visual",
        help="commands the grounding names targets with besides the simple instruction: visual ones, or "
        "visual, tactile and visual+tactile ones (the material words too; --scale cpu's)",
    )
    parser.add_argument(
        "--grounding-rephrase-prob",
        type=float,
        default=0.0,
        help="share of the grounding commands replaced by one of their rephrasings, the ones FuSe's action "
        "loss draws (default 0: none; --scale cpu: 0.5)",
    )
    parser.add_argument(
        "--grounding-ambiguous-share",
        type=float,
        default=0.0,
        help="share of the grounding examples drawn from ambiguous tabletop scenes (a distractor of the "
        "target's colour) and named by a material word (default 0: none; needs --grounding-commands "
        "visual_tactile)",
    )
    parser.set_defaults(func=_run)


def save_grounding_result(
    directory: str | Path,
    result: dict[str, float],
    commands: str,
    rephrase_prob: float,
    ambiguous_share: float = 0.0,
) -> dict:
    """Writes `pretrain_grounding`'s measurements and the language it grounded on to `GROUNDING_RESULT`.

    Returns:
        What was written: `result` plus "commands", "rephrase_prob" and "ambiguous_share".
    """
    saved = {
        **result,
        "commands": commands,
        "rephrase_prob": rephrase_prob,
        "ambiguous_share": ambiguous_share,
    }
    (Path(directory) / GROUNDING_RESULT).write_text(json.dumps(saved, indent=2))
    return saved


def _run(args: argparse.Namespace) -> int:
    if args.grounding_steps > 0 and args.backbone != "smolvla":
        raise SystemExit("--grounding-steps: only the SmolVLA backbone has a grounding pretraining")
    make_tiny_backbone(
        args.out_dir, args.size, args.seed, tuple(args.cameras), args.state_dim, backbone=args.backbone
    )
    if args.grounding_steps > 0:
        from lerobot_fuse.vlm_grounding import pretrain_grounding

        result = pretrain_grounding(
            args.out_dir,
            steps=args.grounding_steps,
            seed=args.seed,
            commands=args.grounding_commands,
            rephrase_prob=args.grounding_rephrase_prob,
            ambiguous_share=args.grounding_ambiguous_share,
        )
        # Kept beside the checkpoint (as `reproduce` keeps it) and shown: the run is minutes long.
        saved = save_grounding_result(
            args.out_dir,
            result,
            args.grounding_commands,
            args.grounding_rephrase_prob,
            args.grounding_ambiguous_share,
        )
        print(json.dumps(saved, indent=2))
    return 0
