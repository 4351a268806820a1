"""The contrastive loss against a hand computation; the generative head memorising descriptions."""

import math

import torch

from lerobot_fuse.contrastive import clip_loss
from lerobot_fuse.generative import COMBINATIONS, DescriptionDecoder, combination_index


def _hand_clip(obs, lang, temperature):
    def normalise(v):
        norm = math.sqrt(sum(x * x for x in v))
        return [x / (norm + 0.1) for x in v]

    o = [normalise(v) for v in obs]
    la = [normalise(v) for v in lang]
    n = len(o)
    logits = [
        [temperature * sum(a * b for a, b in zip(o[i], la[j], strict=True)) for j in range(n)]
        for i in range(n)
    ]

    def cross_entropy(row, target):
        return math.log(sum(math.exp(x) for x in row)) - row[target]

    o2l = [cross_entropy(logits[i], i) for i in range(n)]
    l2o = [cross_entropy([logits[j][i] for j in range(n)], i) for i in range(n)]
    return sum(0.5 * (a + b) for a, b in zip(o2l, l2o, strict=True)) / n


def test_clip_loss_matches_a_hand_computation():
    obs = [[1.0, 0.0, 0.5], [0.0, 2.0, -1.0], [0.3, 0.3, 0.3]]
    lang = [[1.0, 0.1, 0.0], [1.0, 1.0, 0.0], [-0.5, 0.2, 0.9]]
    got = clip_loss(torch.tensor(obs), torch.tensor(lang), torch.ones(3, dtype=torch.bool), torch.tensor(2.0))
    assert abs(got.item() - _hand_clip(obs, lang, 2.0)) < 1e-6


def test_invalid_rows_are_neither_positives_nor_negatives():
    obs = [[1.0, 0.0, 0.5], [0.0, 2.0, -1.0], [0.3, 0.3, 0.3]]
    lang = [[1.0, 0.1, 0.0], [1.0, 1.0, 0.0], [-0.5, 0.2, 0.9]]
    valid = torch.tensor([True, False, True])
    got = clip_loss(torch.tensor(obs), torch.tensor(lang), valid, torch.tensor(1.5))
    keep = [0, 2]
    expected = _hand_clip([obs[i] for i in keep], [lang[i] for i in keep], 1.5)
    assert abs(got.item() - expected) < 1e-6


def test_combinations_follow_the_command_order():
    assert [sorted(c) for c in COMBINATIONS] == [
        ["visual"],
        ["tactile"],
        ["audio"],
        ["tactile", "visual"],
        ["audio", "visual"],
        ["audio", "tactile"],
        ["audio", "tactile", "visual"],
    ]
    assert combination_index(("tactile", "audio")) == 5


def test_decoder_memorises_and_greedy_decoding_reproduces():
    torch.manual_seed(0)
    decoder = DescriptionDecoder(
        vocab_size=50, context_dim=8, width=32, num_layers=1, num_heads=2, max_length=8, eos_token_id=1
    )
    context = torch.randn(3, 4, 8)
    modality = torch.tensor([0, 1, 2])
    targets = [[5, 6, 7, 8], [9, 10], [11, 12, 13, 14, 15, 16]]
    tokens = torch.zeros(3, 8, dtype=torch.long)
    mask = torch.zeros(3, 8, dtype=torch.bool)
    for i, row in enumerate(targets):
        tokens[i, : len(row)] = torch.tensor(row)
        mask[i, : len(row)] = True
    optimizer = torch.optim.Adam(decoder.parameters(), lr=3e-3)
    valid = torch.ones(3, dtype=torch.bool)
    first = decoder.loss(context, modality, tokens, mask, valid).item()
    for _ in range(150):
        optimizer.zero_grad()
        loss = decoder.loss(context, modality, tokens, mask, valid)
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.05 * first
    assert decoder.generate(context, modality) == targets
