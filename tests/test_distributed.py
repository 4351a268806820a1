"""The contrastive loss under data parallelism: negatives from every process, gradients as one big batch.

Two gloo processes run every scenario in one process group (spawning is the slow part).
"""

import os
import socket

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from lerobot_fuse.contrastive import clip_loss

TEMPERATURE = 1.7
SCENARIOS = {"mixed": ([3, 3], False), "all_valid": ([3, 3], True), "uneven": ([5, 1], False)}


def _data(all_valid: bool = False):
    generator = torch.Generator().manual_seed(3)
    obs = torch.randn(6, 5, generator=generator)
    lang = torch.randn(6, 5, generator=generator)
    valid = torch.tensor([True, True, all_valid, True, True, True])
    return obs, lang, valid


def _worker(rank: int, port: int, out: dict) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=2)
    try:
        for name, (splits, all_valid) in SCENARIOS.items():
            obs, lang, valid = _data(all_valid)
            start, stop = sum(splits[:rank]), sum(splits[: rank + 1])
            local_obs = obs[start:stop].clone().requires_grad_(True)
            local_lang = lang[start:stop].clone().requires_grad_(True)
            loss = clip_loss(local_obs, local_lang, valid[start:stop], torch.tensor(TEMPERATURE))
            loss.backward()
            out[(name, rank)] = (loss.item(), local_obs.grad.clone(), local_lang.grad.clone())
    finally:
        dist.destroy_process_group()


@pytest.fixture(scope="module")
def results() -> dict:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with mp.Manager() as manager:
        out = manager.dict()
        mp.spawn(_worker, args=(port, out), nprocs=2, join=True)
        return dict(out)


def _weighted_loss(results: dict, name: str, valid: torch.Tensor) -> float:
    splits = SCENARIOS[name][0]
    counts = [int(valid[: splits[0]].sum()), int(valid[splits[0] :].sum())]
    return sum(results[(name, r)][0] * counts[r] for r in range(2)) / sum(counts)


def test_two_processes_give_the_whole_batch_loss(results):
    obs, lang, valid = _data()
    # Each process averages over its own valid rows, against every process's columns.
    expected = clip_loss(obs, lang, valid, torch.tensor(TEMPERATURE)).item()
    assert abs(_weighted_loss(results, "mixed", valid) - expected) < 1e-5


def test_gradients_match_the_whole_batch(results):
    obs, lang, valid = _data(all_valid=True)
    obs, lang = obs.clone().requires_grad_(True), lang.clone().requires_grad_(True)
    clip_loss(obs, lang, valid, torch.tensor(TEMPERATURE)).backward()
    # Each process's rows receive the sum over processes of the gradients (the all-gather's backward);
    # DDP then averages over the 2 processes, which is the whole-batch gradient.
    grad_obs = torch.cat([results[("all_valid", r)][1] for r in range(2)]) / 2
    grad_lang = torch.cat([results[("all_valid", r)][2] for r in range(2)]) / 2
    torch.testing.assert_close(grad_obs, obs.grad, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(grad_lang, lang.grad, atol=1e-6, rtol=1e-5)


def test_uneven_batches_use_every_negative(results):
    obs, lang, valid = _data()
    # Alone, the one-row process would have no negative and a loss of exactly 0.
    assert clip_loss(obs[5:], lang[5:], valid[5:], torch.tensor(TEMPERATURE)).item() == 0.0
    assert results[("uneven", 1)][0] > 0.1
    expected = clip_loss(obs, lang, valid, torch.tensor(TEMPERATURE)).item()
    assert abs(_weighted_loss(results, "uneven", valid) - expected) < 1e-5
