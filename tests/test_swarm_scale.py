"""Large swarms: with culling the envs never build [B, N, N] tensors, and every reward and metric form
(dense, chunked, sampled) agrees with the dense reference."""

from __future__ import annotations

import pytest
import torch

import swarm
import swarm.env as env_module


def stepped(task, steps=3, **options):
    env = swarm.make(task, **options)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(1)
    outs = []
    for _ in range(steps):
        a = torch.rand(env.num_envs, env.num_agents, 2, generator=g) * 2 - 1
        outs.append(env.step(a))
    return env, outs


@pytest.mark.parametrize(
    "options,expected",
    [
        (dict(num_agents=10), "dense"),  # no culling: the observation builds the planes anyway
        (dict(num_agents=300, culling="knn", k=8), "chunked"),
        (dict(num_agents=300, culling="knn", k=8, knn_method="dense"), "dense"),
        (dict(num_agents=300, culling="radius", radius=2.0), "chunked"),
        (dict(num_agents=1448, culling="radius", radius=2.0), "chunked"),  # 1448 * 1447 / 2 <= 2^20 pairs
        (dict(num_agents=1449, culling="radius", radius=2.0), "sampled"),
        (dict(num_agents=300, culling="knn", k=8, pairwise_pairs=1000), "sampled"),
        (dict(num_agents=10, pairwise_method="chunked"), "chunked"),
    ],
)
def test_pairwise_method_auto(options, expected):
    assert swarm.make("rendezvous", **options).pairwise_method == expected


def test_dispersion_max_stays_exact_under_auto():
    env = swarm.make("dispersion", num_agents=300, culling="knn", k=8, dispersion_fn="max", pairwise_pairs=10)
    assert env.pairwise_method == "chunked"
    assert (
        swarm.make(
            "dispersion", num_agents=300, culling="knn", k=8, dispersion_fn="x", pairwise_pairs=10
        ).pairwise_method
        == "sampled"
    )


def test_sampled_partners_follow_the_pair_budget():
    assert swarm.make("rendezvous", num_agents=10000, pairwise_method="sampled").config.pairwise_partners == 105
    assert swarm.make("rendezvous", num_agents=21, pairwise_method="sampled").config.pairwise_partners == 10  # all
    assert (
        swarm.make("rendezvous", num_agents=1000, pairwise_method="sampled", pairwise_pairs=10).config.pairwise_partners
        == 1
    )


@pytest.mark.parametrize(
    "options,match",
    [
        (dict(pairwise_method="exact"), "pairwise_method"),
        (dict(pairwise_method="sampled", dispersion_fn="max"), "pairwise_method"),
        (dict(pairwise_method="sampled", num_agents=2), "pairwise_method"),
        (dict(pairwise_pairs=0), "pairwise_pairs"),
        (dict(pairwise_pairs=1.5), "pairwise_pairs"),
        (dict(culling="knn", k=3, knn_method="tree"), "knn_method"),
    ],
)
def test_bad_pairwise_options(options, match):
    with pytest.raises(swarm.ConfigError, match=match):
        swarm.make("dispersion", **dict(dict(num_agents=10), **options))


@pytest.mark.parametrize("culling", [dict(culling="knn", k=8), dict(culling="radius", radius=2.5)])
@pytest.mark.parametrize("task", ["rendezvous", "dispersion"])
def test_cell_list_envs_never_build_all_pairs(task, culling, monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("a [B, N, N] plane was built")

    monkeypatch.setattr(env_module, "pairwise_planes", forbidden)
    extra = dict(success_distance=0.5) if task == "rendezvous" else dict(dispersion_fn="x^2")
    env, outs = stepped(task, num_envs=2, num_agents=600, world_size=60.0, **culling, **extra)
    assert env.pairwise_method == "chunked"
    assert outs[-1][0].senders.numel() > 0


@pytest.mark.parametrize("fn", ["min", "max", "x", "x^2", "sqrt"])
@pytest.mark.parametrize("method", ["chunked", "sampled"])
def test_dispersion_forms_agree_with_dense(fn, method):
    if method == "sampled" and fn == "max":
        return
    N = 41  # odd: partners = (N - 1) / 2 makes the sample every pair
    common = dict(num_envs=3, num_agents=N, dispersion_fn=fn, dtype="float64", culling="knn", k=4)
    _, dense = stepped("dispersion", pairwise_method="dense", **common)
    _, other = stepped("dispersion", pairwise_method=method, **common)  # the pair budget holds every pair
    for (o1, r1, _, _, i1), (o2, r2, _, _, i2) in zip(dense, other):
        assert torch.equal(o1.edges, o2.edges)
        assert torch.equal(i1["nearest_neighbor_distance"], i2["nearest_neighbor_distance"])  # exact in every form
        assert torch.allclose(r1, r2, rtol=1e-12, atol=1e-15)
        for key in ("mean_pairwise_distance", "dispersion_score"):
            assert torch.allclose(i1[key], i2[key], rtol=1e-12, atol=0), key
        if fn in ("min", "max"):
            assert torch.equal(i1["dispersion_score"], i2["dispersion_score"])


def test_rendezvous_chunked_success_and_reward_agree_with_dense():
    common = dict(num_envs=8, num_agents=20, world_size=12.0, culling="radius", radius=3.0)
    dense = swarm.make("rendezvous", pairwise_method="dense", success_distance=0.2, **common)
    chunked = swarm.make("rendezvous", pairwise_method="chunked", success_distance=0.2, **common)
    g = torch.Generator().manual_seed(2)
    spread = torch.tensor([0.02, 0.05, 0.09, 0.1, 0.3, 0.5, 1.0, 0.099]).view(8, 1, 1) * 12.0
    p = 6.0 + spread * (torch.rand(8, 20, 2, generator=g) - 0.5)
    for env in (dense, chunked):
        env.reset(seed=0)
        env.set_state(positions=p)
    _, r1, t1, _, i1 = dense.step(torch.zeros(8, 20, 2))
    _, r2, t2, _, i2 = chunked.step(torch.zeros(8, 20, 2))
    assert t1.any() and not t1.all()
    assert torch.equal(t1, t2)
    assert torch.allclose(r1, r2, rtol=1e-6, atol=0)
    assert torch.equal(i1["nearest_neighbor_distance"], i2["nearest_neighbor_distance"])


def test_sampled_env_is_deterministic_and_resumable():
    common = dict(num_envs=2, num_agents=600, world_size=60.0, culling="knn", k=8, pairwise_method="sampled")
    env, outs = stepped("rendezvous", **common)
    again, outs2 = stepped("rendezvous", **common)
    assert torch.equal(outs[-1][1], outs2[-1][1])
    state = env.get_state()
    a = torch.rand(2, 600, 2) * 2 - 1
    _, r1, *_ = env.step(a)
    again.load_state(state)
    _, r2, *_ = again.step(a)
    assert torch.equal(r1, r2)


@pytest.mark.parametrize(
    "options",
    [
        dict(culling="knn", k=8),
        dict(culling="radius", radius=2.0),
        dict(culling="knn", k=8, num_agents=600, success_distance=0.5),
    ],
)
def test_large_swarm_paths_put_every_tensor_on_the_env_device(options):
    # a constructor without an explicit device would create a meta tensor here and fail
    options = dict(dict(num_agents=1500), **options)  # 1500 agents: the sampled pair terms
    with torch.device("meta"):
        env = swarm.make("rendezvous", num_envs=2, world_size=120.0, device="cpu", **options)
        env.reset(seed=0)
        obs, reward, *_ = env.step(torch.zeros(2, env.num_agents, 2, device="cpu"))
    assert reward.device.type == "cpu" and obs.edges.device.type == "cpu"
    assert env.pairwise_method == ("sampled" if env.num_agents == 1500 else "chunked")
