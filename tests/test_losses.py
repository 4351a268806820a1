"""The contrastive loss against a hand computation; the generative head memorising descriptions."""

import math

import torch

from lerobot_fuse.contrastive import clip_loss, text_identity
from lerobot_fuse.generative import COMBINATIONS, DescriptionDecoder, combination_index


def _hand_clip(obs, lang, temperature, texts=None):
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

    def cross_entropy(row, target, keep):
        return math.log(sum(math.exp(x) for j, x in enumerate(row) if keep[j])) - row[target]

    def keep(i):
        # A batch-mate with the positive's own text is no negative (by hand: compare the strings).
        return [j == i or texts is None or texts[j] != texts[i] for j in range(n)]

    o2l = [cross_entropy(logits[i], i, keep(i)) for i in range(n)]
    l2o = [cross_entropy([logits[j][i] for j in range(n)], i, keep(i)) for i in range(n)]
    return sum(0.5 * (a + b) for a, b in zip(o2l, l2o, strict=True)) / n


def test_clip_loss_matches_a_hand_computation():
    obs = [[1.0, 0.0, 0.5], [0.0, 2.0, -1.0], [0.3, 0.3, 0.3]]
    lang = [[1.0, 0.1, 0.0], [1.0, 1.0, 0.0], [-0.5, 0.2, 0.9]]
    got = clip_loss(torch.tensor(obs), torch.tensor(lang), torch.ones(3, dtype=torch.bool), torch.tensor(2.0))
    assert abs(got.item() - _hand_clip(obs, lang, 2.0)) < 1e-6


def test_batch_mates_with_the_same_command_text_are_not_negatives():
    obs = [[1.0, 0.0, 0.5], [0.0, 2.0, -1.0], [0.3, 0.3, 0.3], [0.9, -0.4, 0.2]]
    lang = [[1.0, 0.1, 0.0], [1.0, 1.0, 0.0], [-0.5, 0.2, 0.9], [1.0, 0.1, 0.0]]
    texts = ["Grab the red duck.", "Grab the blue paper.", "Grab the white rope.", "Grab the red duck."]
    ids = torch.tensor([hash(t) for t in texts])
    args = (torch.tensor(obs), torch.tensor(lang), torch.ones(4, dtype=torch.bool), torch.tensor(2.0))
    got = clip_loss(*args, text_ids=ids)
    assert abs(got.item() - _hand_clip(obs, lang, 2.0, texts)) < 1e-6
    # Without the keys, the duplicate counts as a negative and the loss is larger.
    assert clip_loss(*args).item() > got.item() + 0.05


def test_text_identity_ignores_padding_and_tells_texts_apart():
    tokens = torch.tensor([[5, 6, 7, 0], [5, 6, 7, 9], [5, 6, 8, 0], [7, 6, 5, 0], [0, 0, 0, 0]])
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 0], [1, 1, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0]]).bool()
    keys = text_identity(tokens, mask).tolist()
    assert keys[0] == keys[1]  # same tokens, different padding
    assert len({keys[0], keys[2], keys[3], keys[4]}) == 4  # one token changed; reordered; empty
    assert keys[4] == 0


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
