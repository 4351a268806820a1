"""What `make-tiny-backbone` promises per size, and the VLM grounding pretraining that goes with it."""

import numpy as np
import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from safetensors.torch import load_file

from lerobot_fuse.backbones.tiny_backbone import VLM_SUBDIR, make_tiny_backbone
from lerobot_fuse.vlm_grounding import (
    HEADS_FILE,
    TABLE_HALF,
    grounding_examples,
    pointing,
    pretrain_grounding,
)


def _load(directory, **overrides) -> SmolVLAPolicy:
    config = PreTrainedConfig.from_pretrained(directory)
    config.vlm_model_name = str((directory / VLM_SUBDIR).resolve())
    for key, value in overrides.items():
        setattr(config, key, value)
    return SmolVLAPolicy.from_pretrained(directory, config=config)


@pytest.fixture(scope="module")
def cpu_backbone(tmp_path_factory):
    return make_tiny_backbone(tmp_path_factory.mktemp("cpu_backbone"), size="cpu")


@pytest.mark.parametrize(
    ("size", "tokens", "low", "high", "replan"),
    [("tiny", 4, 0.2e6, 0.8e6, 4), ("cpu", 64, 1.0e6, 2.0e6, 1)],
)
def test_size_gives_its_image_tokens_per_camera_and_parameter_count(
    size, tokens, low, high, replan, tmp_path
):
    directory = make_tiny_backbone(tmp_path / size, size=size)
    policy = _load(directory)
    image = torch.rand(1, 3, 64, 64) * 2 - 1
    assert policy.model.vlm_with_expert.embed_image(image).shape[1] == tokens
    assert low < sum(p.numel() for p in policy.parameters()) < high
    # Both learn 4-action chunks; the `cpu` size draws a new one every step (docs/reproduce.md row 65).
    assert (policy.config.chunk_size, policy.config.n_action_steps) == (4, replan)


def test_grounding_examples_name_a_visible_target_and_its_position():
    examples = grounding_examples(np.random.default_rng(0), 12)
    assert examples["observation.images.primary"].shape == (12, 64, 64, 3)
    assert examples["observation.images.wrist"].dtype == np.uint8
    assert all(t.startswith(("Grab the", "Push the")) for t in examples["task"])
    # Targets lie on the table, in half-widths; the scenes differ.
    assert np.all(np.abs(examples["target"]) <= 1.0)
    assert len({tuple(t) for t in examples["target"].round(3)}) == 12
    # The third-person camera sees the whole table, so every target is in its view.
    assert examples["target_visible.primary"].all()
    assert TABLE_HALF == 0.25


def test_grounding_examples_name_targets_by_material_only_when_asked():
    visual = grounding_examples(np.random.default_rng(3), 60)["task"]
    both = grounding_examples(np.random.default_rng(3), 60, commands="visual_tactile")["task"]
    assert not any("feels" in t for t in visual) and any("looks" in t for t in visual)
    assert any("feels" in t for t in both) and not any("sounds" in t or "plays" in t for t in both)
    with pytest.raises(ValueError, match="'commands' must be one of .* found 'audio'"):
        grounding_examples(np.random.default_rng(3), 2, commands="audio")


def test_grounding_examples_rephrase_only_when_asked():
    from lerobot_fuse.language import rephrase

    plain = grounding_examples(np.random.default_rng(4), 40)["task"]
    assert plain == grounding_examples(np.random.default_rng(4), 40, rephrase_prob=0.0)["task"]
    assert all(t.startswith(("Grab the ", "Push the ")) for t in plain)
    varied = grounding_examples(np.random.default_rng(4), 40, rephrase_prob=1.0)["task"]
    # They are rephrasings FuSe's language table holds (most found among those of 400 other scenes' commands).
    templates = set(grounding_examples(np.random.default_rng(5), 400)["task"])
    known = {r for t in templates for r in rephrase(t)}
    assert not any(t.startswith(("Grab the ", "Push the ")) for t in varied)
    assert sum(t in known for t in varied) >= 30
    with pytest.raises(ValueError, match="'rephrase_prob' must lie in \\[0, 1\\], found 1.5"):
        grounding_examples(np.random.default_rng(4), 2, rephrase_prob=1.5)


def test_grounding_examples_name_ambiguous_targets_by_material_only_when_asked():
    default = grounding_examples(np.random.default_rng(6), 30, commands="visual_tactile")
    unchanged = grounding_examples(
        np.random.default_rng(6), 30, commands="visual_tactile", ambiguous_share=0.0
    )
    assert default["task"] == unchanged["task"]
    assert np.array_equal(default["target"], unchanged["target"])
    ambiguous = grounding_examples(
        np.random.default_rng(6), 30, commands="visual_tactile", ambiguous_share=1.0
    )
    # Every scene has a twin of the target's colour, so neither the name nor the colour alone is used.
    assert all("feels" in t for t in ambiguous["task"])
    assert not any(t.startswith("Grab the ") and "object" not in t for t in ambiguous["task"])
    mixed = grounding_examples(np.random.default_rng(6), 60, commands="visual_tactile", ambiguous_share=0.5)
    assert 10 <= sum("feels" in t for t in mixed["task"]) < 60
    with pytest.raises(ValueError, match="'ambiguous_share' > 0 needs commands='visual_tactile'"):
        grounding_examples(np.random.default_rng(6), 2, ambiguous_share=0.5)
    with pytest.raises(ValueError, match="'ambiguous_share' must lie in \\[0, 1\\], found -0.1"):
        grounding_examples(np.random.default_rng(6), 2, commands="visual_tactile", ambiguous_share=-0.1)


def test_grounding_examples_show_the_target_up_close_to_the_wrist_camera():
    from lerobot_fuse.sim.rendering import TABLE_RGB, TRAY_RGB

    examples = grounding_examples(np.random.default_rng(1), 40)
    visible = examples["target_visible.wrist"]
    pixels = examples["target_pixel.wrist"]
    assert visible.dtype == bool and np.array_equal(visible, np.all((pixels >= 0) & (pixels < 64), axis=1))
    # About half the examples approach the target (APPROACH_SHARE); from home it is mostly out of view.
    assert 0.3 * 40 <= visible.sum() <= 0.9 * 40
    # Where the target is said to be in view, the wrist image shows an object there, not bare table or
    # tray (the colour match itself is tested on the renderer, test_sim.py).
    background = np.array([TABLE_RGB, TRAY_RGB])
    hits = [
        np.abs(examples["observation.images.wrist"][i, int(r), int(c)].astype(int) - background).sum(1).min()
        > 40
        for i, (c, r) in enumerate(pixels)
        if visible[i]
    ]
    assert np.mean(hits) >= 0.7


def test_grounding_batch_feeds_the_scenes_standardised_state_or_a_zero_state(cpu_backbone):
    from transformers import AutoTokenizer

    from lerobot_fuse.vlm_grounding import _to_policy_batch

    examples = grounding_examples(np.random.default_rng(2), 16)
    states = torch.from_numpy(examples["observation.state"])
    assert states.shape == (16, 7) and len({tuple(s) for s in states.numpy().round(4)}) == 16
    tokenizer = AutoTokenizer.from_pretrained(cpu_backbone / VLM_SUBDIR)
    # Gripper x, y, z vary; the grounding scenes keep rotation and the open gripper fixed.
    assert (states[:, :3].std(0) > 0.02).all() and (states[:, 3:].std(0) == 0).all()
    stats = (states.mean(0), states.std(0).clamp_min(1e-3))
    fed = _to_policy_batch(examples, tokenizer, 32, 48, stats)["observation.state"]
    assert torch.allclose(fed * stats[1] + stats[0], states, atol=1e-5)
    assert torch.allclose(fed.mean(0), torch.zeros(7), atol=1e-5)
    assert torch.equal(
        _to_policy_batch(examples, tokenizer, 32, 48, None)["observation.state"], torch.zeros(16, 32)
    )


def test_state_readout_without_real_state_is_refused(cpu_backbone):
    with pytest.raises(ValueError, match="state_readout_weight > 0 needs real_state=True"):
        pretrain_grounding(cpu_backbone, steps=1, real_state=False, state_readout_weight=1.0, progress=False)


@pytest.mark.parametrize(
    "options", [{}, {"dot_product": True}, {"real_state": False, "state_readout_weight": 0.0}]
)
def test_grounding_pretraining_changes_the_vlm_and_smolvla_loads_it(cpu_backbone, tmp_path, options):
    import shutil

    directory = tmp_path / "grounded"
    shutil.copytree(cpu_backbone, directory)
    before = load_file(directory / VLM_SUBDIR / "model.safetensors")
    result = pretrain_grounding(
        directory,
        steps=3,
        batch_size=4,
        eval_examples=8,
        progress=False,
        **options,
    )
    after = load_file(directory / VLM_SUBDIR / "model.safetensors")
    metrics = {"accuracy_before", "accuracy_after", "pixel_error_before", "pixel_error_after"}
    assert set(result) == metrics | {f"wrist_{m}" for m in metrics} | {"seconds"}
    assert 0.0 <= result["accuracy_after"] <= 1.0 and 0.0 <= result["wrist_accuracy_after"] <= 1.0
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed, "grounding pretraining did not change the VLM"
    # SmolVLA's own loader (load_vlm_weights) reads the grounded VLM, tensor for tensor (it loads a
    # VLM in bfloat16)...
    loaded = _load(directory, load_vlm_weights=True).model.vlm_with_expert.vlm.state_dict()
    key = next(k for k in changed if "vision" in k or "text" in k)
    name = next(n for n in loaded if n.endswith(key.split("model.", 1)[-1]))
    assert torch.equal(loaded[name], after[key].to(loaded[name].dtype))
    # ...and the backbone checkpoint itself was rewritten with it, in float32, with its features kept.
    policy = _load(directory)
    checkpoint = policy.model.vlm_with_expert.vlm.state_dict()
    assert torch.equal(checkpoint[name], after[key])
    assert set(policy.config.image_features) == {"observation.images.primary"}
    # The heads are kept beside it (pointing can be checked later on other scenes).
    heads = load_file(directory / HEADS_FILE)
    assert {"heads.primary.query", "heads.wrist.query", "state_readout.weight"} <= set(heads)
    assert ("state_mean" in heads) == options.get("real_state", True)
    assert "target_readout.weight" not in heads  # off by default
    # Reloaded, they point as pretrain_grounding measured on its own held-out scenes (seed + 1).
    found = pointing(directory, grounding_examples(np.random.default_rng(1), 8, 64))
    hits, visible = found["primary"]
    assert visible.any() and hits[visible].mean() == pytest.approx(result["accuracy_after"])
    hits, visible = found["wrist"]
    if visible.any():  # the wrist camera may see none of 8 targets
        assert hits[visible].mean() == pytest.approx(result["wrist_accuracy_after"])


def test_target_readout_is_saved_as_measured_and_negative_weights_are_refused(cpu_backbone, tmp_path):
    import shutil

    from transformers import AutoTokenizer

    from lerobot_fuse.vlm_grounding import _last_layer_keys_values, _load_with_both_cameras, _to_policy_batch

    with pytest.raises(ValueError, match="target_readout_weight=-1"):
        pretrain_grounding(cpu_backbone, steps=1, target_readout_weight=-1.0, progress=False)
    directory = tmp_path / "grounded"
    shutil.copytree(cpu_backbone, directory)
    result = pretrain_grounding(
        directory, steps=2, batch_size=4, eval_examples=8, progress=False, target_readout_weight=1.0
    )
    assert {"target_readout_cm_before", "target_readout_cm_after"} <= set(result)
    # The saved read-out on the saved VLM gives the error measured on the held-out scenes (seed + 1).
    heads = load_file(directory / HEADS_FILE)
    # As grounding reads them: both cameras, the declared one first.
    policy = _load_with_both_cameras(directory).eval()
    examples = grounding_examples(np.random.default_rng(1), 8, 64)
    batch = _to_policy_batch(
        examples,
        AutoTokenizer.from_pretrained(directory / VLM_SUBDIR),
        policy.config.max_state_dim,
        policy.config.tokenizer_max_length,
        (heads["state_mean"], heads["state_std"]),
    )
    with torch.no_grad():
        _, _, state_key_value = _last_layer_keys_values(policy, batch)
    read = state_key_value @ heads["target_readout.weight"].T + heads["target_readout.bias"]
    error_cm = float((read - torch.from_numpy(examples["target"])).norm(dim=1).mean()) * TABLE_HALF * 100
    assert error_cm == pytest.approx(result["target_readout_cm_after"], rel=1e-4)
    assert result["target_readout_cm_before"] != pytest.approx(result["target_readout_cm_after"])


def test_grounding_reads_the_keys_and_values_the_expert_reads_in_its_last_layer(cpu_backbone):
    """The head must see what SmolVLA's last cross-attention layer hands the expert, not a lookalike."""
    from lerobot_fuse.vlm_grounding import _last_layer_keys_values

    policy = _load(cpu_backbone).eval()
    inner = policy.model.vlm_with_expert
    last = inner.num_vlm_layers - 1
    assert "cross" in inner.attention_mode and last % inner.self_attn_every_n_layers != 0
    torch.manual_seed(0)
    batch = {
        "observation.images.primary": torch.rand(2, 3, 64, 64),
        "observation.state": torch.rand(2, policy.config.max_state_dim),
        "tokens": torch.randint(3, 100, (2, 6)),
        "token_mask": torch.ones(2, 6, dtype=torch.bool),
        "action": torch.rand(2, policy.config.chunk_size, policy.config.max_action_dim),
    }
    seen = {}
    expert_attention = inner.lm_expert.layers[last].self_attn
    hooks = [
        getattr(expert_attention, name).register_forward_hook(
            lambda _, inputs, __, name=name: seen.setdefault(name, inputs[0])
        )
        for name in ("k_proj", "v_proj")
    ]
    try:
        with torch.no_grad():
            # SmolVLA's own training forward (no cache: its cross-attention recomputes the prefix K/V).
            images, image_masks = policy.prepare_images(batch)
            state = policy.prepare_state(batch)
            policy.model.forward(
                images, image_masks, batch["tokens"], batch["token_mask"], state, batch["action"]
            )
            keys, values, state_key_value = _last_layer_keys_values(policy, batch)
    finally:
        for hook in hooks:
            hook.remove()
    heads, tokens, head_dim = keys.shape[1:]
    expert_keys = seen["k_proj"][:, :tokens].reshape(2, tokens, heads, head_dim).transpose(1, 2)
    expert_values = seen["v_proj"][:, :tokens].reshape(2, tokens, heads, head_dim).transpose(1, 2)
    assert torch.allclose(keys, expert_keys, atol=1e-5)
    assert torch.allclose(values, expert_values, atol=1e-5)
    # The prefix ends with the 6 command tokens and the state token; the state read-out reads the latter.
    assert seen["k_proj"].shape[1] == tokens + 6 + 1
    expert_state = torch.cat([seen["k_proj"][:, -1], seen["v_proj"][:, -1]], dim=1)
    assert torch.allclose(state_key_value, expert_state, atol=1e-5)


def test_expert_read_head_position_loss_never_moves_where_it_looks():
    from lerobot_fuse.vlm_grounding import ExpertReadHead

    head = ExpertReadHead(num_heads=2, head_dim=8)
    keys = torch.randn(3, 2, 16, 8, requires_grad=True)
    values = torch.randn(3, 2, 16, 8, requires_grad=True)
    scores, position = head(keys, values)
    assert scores.shape == (3, 2, 16) and position.shape == (3, 2)
    position.square().sum().backward()
    assert head.query.grad is None and keys.grad is None
    assert values.grad.abs().sum() > 0 and head.position.weight.grad.abs().sum() > 0


def test_expert_read_head_dot_product_scores_grow_with_the_keys_cosine_scores_do_not():
    from lerobot_fuse.vlm_grounding import ExpertReadHead

    keys, values = torch.randn(2, 2, 16, 8), torch.randn(2, 2, 16, 8)
    dot, cosine = ExpertReadHead(2, 8, dot_product=True), ExpertReadHead(2, 8)
    unit_query = torch.nn.functional.normalize(dot.query, dim=-1)
    torch.testing.assert_close(dot(keys, values)[0], torch.einsum("bhtd,hd->bht", keys, unit_query))
    # Only loud keys sharpen a dot-product head, which is what an expert query needs from the VLM.
    torch.testing.assert_close(dot(3 * keys, values)[0], 3 * dot(keys, values)[0])
    torch.testing.assert_close(cosine(3 * keys, values)[0], cosine(keys, values)[0])
    assert dot.log_sharpness is None and "log_sharpness" not in dict(dot.named_parameters())


@pytest.mark.parametrize("backbone_type", ["pi0", "pi05"])
def test_paligemma_checkpoints_load_with_lerobots_own_loader(backbone_type, tmp_path):
    from lerobot.policies.pi0.modeling_pi0 import PaliGemmaWithExpertModel, get_gemma_config

    from lerobot_fuse.backbones import backbone_spec
    from lerobot_fuse.backbones.paligemma import (
        SIZES_FILE,
        TOKENIZER_SUBDIR,
        PaliGemmaSizes,
        SizedPaliGemmaWithExpert,
    )
    from lerobot_fuse.cli import main

    tiny = tmp_path / "tiny"
    assert main(["make-tiny-backbone", str(tiny), "--backbone", backbone_type]) == 0
    assert PreTrainedConfig.from_pretrained(tiny).type == backbone_type
    assert (tiny / SIZES_FILE).is_file() and (tiny / TOKENIZER_SUBDIR / "tokenizer.json").is_file()
    adapter = backbone_spec(backbone_type).adapter_class()
    policy = adapter.load_bare_policy(tiny)
    saved = load_file(tiny / "model.safetensors")
    assert (
        set(policy.state_dict()) == set(saved) and 0.2e6 < sum(p.numel() for p in policy.parameters()) < 1e6
    )
    # LeRobot's two sizes: config only. "small" names gemma_300m and carries its sizes (LeRobot's own classes
    # cannot build that variant); "base" is LeRobot's default, built by its own classes.
    for size, variant in (("small", "gemma_300m"), ("base", "gemma_2b")):
        directory = tmp_path / size
        assert main(["make-tiny-backbone", str(directory), "--backbone", backbone_type, "--size", size]) == 0
        config = PreTrainedConfig.from_pretrained(directory)
        assert (config.paligemma_variant, config.image_resolution) == (variant, (224, 224))
        assert not (directory / "model.safetensors").exists()
    assert PaliGemmaSizes.load(tmp_path / "base") is None
    small = PaliGemmaSizes.load(tmp_path / "small")
    assert (small.width, small.expert_width, small.vision_width, small.patch_size) == (1024, 1024, 1152, 14)
    # Built on the meta device (no memory): SigLIP's projection matches the language model's width, where
    # LeRobot's own class leaves it at 2048 (so its image and text embeddings cannot be concatenated).
    with torch.device("meta"):
        trunk = SizedPaliGemmaWithExpert(small, (False, False), "float32", 224, True, True)
        upstream = PaliGemmaWithExpertModel(
            get_gemma_config("gemma_300m"), get_gemma_config("gemma_300m"), precision="float32"
        )
    for model, width in ((trunk, 1024), (upstream, 2048)):
        assert model.paligemma.model.multi_modal_projector.linear.out_features == width
        assert model.paligemma.config.text_config.hidden_size == 1024
    with pytest.raises(ValueError, match=r"--size must be one of \['base', 'cpu', 'tiny'\], found 'small'"):
        main(["make-tiny-backbone", str(tmp_path / "s"), "--size", "small"])  # SmolVLA has no such size
    with pytest.raises(SystemExit, match="only the SmolVLA backbone"):
        main(
            ["make-tiny-backbone", str(tmp_path / "g"), "--backbone", backbone_type, "--grounding-steps", "1"]
        )


def test_make_tiny_backbone_cli_keeps_and_prints_the_grounding_result(tmp_path, capsys):
    import json

    from lerobot_fuse.backbones.tiny_backbone import GROUNDING_RESULT
    from lerobot_fuse.cli import main

    directory = tmp_path / "grounded"
    assert main(["make-tiny-backbone", str(directory), "--size", "cpu", "--grounding-steps", "2"]) == 0
    saved = json.loads((directory / GROUNDING_RESULT).read_text())
    assert {"accuracy_after", "wrist_pixel_error_after"} <= set(saved) and saved["seconds"] > 0
    assert saved["commands"] == "visual" and saved["rephrase_prob"] == 0.0
    printed = capsys.readouterr().out
    assert json.loads(printed[printed.rindex("{\n") :]) == saved


def test_pointing_names_the_missing_heads_file(cpu_backbone):
    with pytest.raises(FileNotFoundError, match=HEADS_FILE):
        pointing(cpu_backbone, grounding_examples(np.random.default_rng(0), 2, 64))


def test_make_tiny_backbone_cli_grounds_on_ambiguous_scenes_when_asked(tmp_path):
    import json

    from lerobot_fuse.cli import build_parser

    out = tmp_path / "grounded"
    flags = ["--grounding-steps", "1", "--grounding-commands", "visual_tactile"]
    args = build_parser().parse_args(
        ["make-tiny-backbone", str(out), *flags, "--grounding-ambiguous-share", "0.5"]
    )
    assert args.func(args) == 0
    assert json.loads((out / "grounding.json").read_text())["ambiguous_share"] == 0.5
    # The share reaches the grounding, which refuses it by name without the material words.
    args = build_parser().parse_args(
        [
            "make-tiny-backbone",
            str(tmp_path / "visual"),
            "--grounding-steps",
            "1",
            "--grounding-ambiguous-share",
            "0.5",
        ]
    )
    with pytest.raises(ValueError, match="'ambiguous_share' > 0 needs commands='visual_tactile'"):
        args.func(args)
