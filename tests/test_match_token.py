"""`--policy.match_token`: the contrastive score of the observation against the instruction as a token."""

import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES, TACTILE, open_fused_conditioning, raw_batch

from lerobot_fuse.match_token import MATCH
from lerobot_fuse.vocabulary import COMBINATIONS, COMMAND_MASK, COMMAND_ORDER, COMMAND_TOKENS, MODALITIES


def _acting(raw: dict) -> dict:
    return {k: v for k, v in raw.items() if not k.startswith("action")}


def test_the_token_embeds_the_contrastive_score_of_the_instruction(make_policy):
    policy, pre, _ = make_policy(match_token=True)
    policy.eval()
    model = policy.model
    with torch.no_grad():
        model.contrastive.temperature.fill_(3.0)
    batch = pre(_acting(raw_batch(3)))
    observation, sensors = model.observation_groups(batch)
    assert sensors[MATCH].tokens.shape == (3, 1, model.backbone.width)
    # The score recomputed by hand: the no-language all-sensor pass, soft-normalised, against the
    # instruction's token features pooled by the contrastive head.
    others = {k: g for k, g in sensors.items() if k != MATCH}
    with torch.no_grad():
        readouts = model.readout_outputs(observation, others, [frozenset(MODALITIES)])[0]
        obs = model.contrastive.embed_observation(readouts)
        text = model.backbone.text_features(batch["observation.language.tokens"])
        lang = model.contrastive.embed_language(text, batch["observation.language.attention_mask"].bool())
        score = obs / (obs.norm(dim=-1, keepdim=True) + 0.1) * lang / (lang.norm(dim=-1, keepdim=True) + 0.1)
        score = score.sum(-1) * 3.0
        expected = model.match_token.embed(score[:, None])[:, None]
    torch.testing.assert_close(sensors[MATCH].tokens, expected)
    # Another instruction, or another touch, changes the score.
    for key, value in (
        ("task", list(reversed(raw_batch(3)["task"]))),
        (TACTILE[0], raw_batch(3, seed=5)[TACTILE[0]]),
    ):
        changed = pre(_acting(dict(raw_batch(3), **{key: value})))
        assert (
            model.observation_groups(changed)[1][MATCH].tokens - sensors[MATCH].tokens
        ).abs().max() > 1e-6, key


def test_behaviour_cloning_trains_the_token_not_the_contrastive_head(make_policy):
    policy, pre, _ = make_policy(match_token=True)
    out = policy.model(pre(raw_batch(2)))
    out["action_losses"].mean().backward()
    head = policy.model.contrastive
    for name, parameter in [
        ("observation_out", head.observation_out.weight),
        ("language_out", head.language_out.weight),
        ("temperature", head.temperature),
    ]:
        assert parameter.grad is None or not parameter.grad.any(), name
    assert policy.model.match_token.embed.weight.grad.abs().sum() > 0


def test_the_option_is_off_by_default_and_needs_the_contrastive_loss(make_policy):
    policy, _, _ = make_policy()
    assert policy.model.match_token is None
    assert not [n for n, _ in policy.named_parameters() if "match_token" in n]
    with pytest.raises(ValueError, match="match_token needs the contrastive loss.*lambda_=0"):
        make_policy(match_token=True, lambda_=0.0)


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_the_actions_read_the_token(make_policy):
    """The token is in the action prefix of every backbone: its embedding changes the sampled actions."""
    policy, pre, _ = make_policy(match_token=True)
    open_fused_conditioning(policy)
    policy.eval()
    batch = pre(_acting(raw_batch(2)))
    noise = torch.randn(2, policy.config.chunk_size, 7, generator=torch.Generator().manual_seed(1))
    base = policy.predict_action_chunk(batch, noise=noise)
    with torch.no_grad():
        # Not a uniform shift: LayerNorm (multi_task_dit's fusion transformer) removes that exactly.
        bias = policy.model.match_token.embed.bias
        bias.add_(torch.linspace(-1.0, 1.0, bias.numel()))
    assert (policy.predict_action_chunk(batch, noise=noise) - base).abs().max() > 1e-4


def test_the_generative_source_scores_the_tactile_command_against_touch(make_policy, table_path):
    """match_source='generative': the token embeds the decoder's log-likelihood of the instruction's
    tactile command given the tactile-only pass, computed here by hand; no tactile command: masked."""
    policy, pre, _ = make_policy(match_token=True, match_source="generative", language_table_path=table_path)
    policy.eval()
    model = policy.model
    tasks = ["Grab the silver keys.", "Grab the yellow block.", "Push the red button."]
    raw = _acting(raw_batch(3, tasks=tasks))
    batch = pre(raw)  # acting: the language step still adds the commands for this source
    observation, sensors = model.observation_groups(batch)
    others = {k: g for k, g in sensors.items() if k != MATCH}
    tactile_command = COMMAND_ORDER.index("tactile")
    with torch.no_grad():
        readouts = model.readout_outputs(observation, others, [frozenset({"tactile"})])[0]
        tokens = batch[COMMAND_TOKENS][:, tactile_command]
        mask = batch[COMMAND_MASK][:, tactile_command].bool()
        modality = torch.full((3,), COMBINATIONS.index(frozenset({"tactile"})))
        log_probs = model.decoder._logits(readouts, modality, tokens).log_softmax(-1)
        expected = []
        for i in range(2):
            ids = tokens[i, mask[i]].tolist() + [model.decoder.eos_token_id]
            expected.append(sum(log_probs[i, t, token] for t, token in enumerate(ids)))
        expected = torch.stack(expected)
        embedded = model.match_token.embed(expected[:, None])[:, None]
    torch.testing.assert_close(sensors[MATCH].tokens[:2], embedded)
    # The button task has no tactile command: its token is masked, the others are shown.
    assert sensors[MATCH].mask[:, 0].tolist() == [True, True, False]
    # The texts differ between the two objects, so do their scores; other touch changes them too.
    assert (expected[0] - expected[1]).abs() > 1e-4
    touched = pre(dict(raw, **{TACTILE[0]: raw_batch(3, seed=5)[TACTILE[0]]}))
    changed = model.observation_groups(touched)[1][MATCH].tokens[:2]
    assert (changed - sensors[MATCH].tokens[:2]).abs().max() > 1e-6


def test_the_generative_source_leaves_the_instruction_and_needs_its_loss(make_policy, table_path):
    policy, pre, _ = make_policy(match_token=True, match_source="generative", language_table_path=table_path)
    acting = pre(_acting(raw_batch(2)))
    assert acting[COMMAND_TOKENS].shape[:2] == (2, len(COMMAND_ORDER))
    # Acting keeps the instruction as given (no sampling, no rephrasing); the contrastive source's
    # preprocessor adds no commands when acting.
    _, plain_pre, _ = make_policy(match_token=True, language_table_path=table_path)
    plain = plain_pre(_acting(raw_batch(2)))
    assert COMMAND_TOKENS not in plain
    torch.testing.assert_close(acting["observation.language.tokens"], plain["observation.language.tokens"])
    with pytest.raises(KeyError, match=COMMAND_TOKENS):
        policy.model.observation_groups(plain)
    with pytest.raises(ValueError, match="match_source='generative' needs the generative loss.*beta=0"):
        make_policy(match_token=True, match_source="generative", beta=0.0)
    with pytest.raises(ValueError, match="match_source: expected one of"):
        make_policy(match_token=True, match_source="clip")
