"""swarm geometry: torus wrap, minimum image, circle start layout."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import swarm

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)
sizes = st.sampled_from([1.0, 12.0, 100.0, 7.3])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(finite, min_size=2, max_size=40).filter(lambda v: len(v) % 2 == 0),
    sizes,
    st.sampled_from([torch.float32, torch.float64]),
)
def test_torus_wrap_stays_in_half_open_world(values, W, dtype):
    p = torch.tensor(values, dtype=dtype).reshape(1, -1, 2)
    w = swarm.wrap(p, W, torus=True)
    assert bool((w >= 0).all()) and bool((w < W).all())
    # wrapping is a translation by a multiple of W (up to rounding)
    k = (p.double() - w.double()) / W
    assert torch.allclose(k, k.round(), atol=1e-3 * (1 + p.abs().max().item() / W))


def test_tiny_negative_wraps_to_zero_not_w():
    p = torch.tensor([[[-1e-9, -1e-30]]], dtype=torch.float32)
    w = swarm.wrap(p, 12.0, torus=True)
    assert bool((w < 12.0).all()) and bool((w >= 0).all())


def test_bordered_wrap_clips():
    p = torch.tensor([[[-1.0, 13.0], [5.0, 12.0]]])
    assert torch.equal(swarm.wrap(p, 12.0, torus=False), torch.tensor([[[0.0, 12.0], [5.0, 12.0]]]))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(0, 1, exclude_max=True), min_size=4, max_size=40).filter(lambda v: len(v) % 4 == 0),
    sizes,
    st.sampled_from([torch.float32, torch.float64]),
)
def test_minimum_image_within_half_world_and_odd(values, W, dtype):
    p = (torch.tensor(values, dtype=dtype) * W).reshape(1, -1, 2)
    v = swarm.pairwise_vectors(p, W, torus=True)
    assert bool((v.abs() <= W / 2).all())
    assert torch.equal(v, -v.transpose(1, 2))  # bitwise antisymmetric
    d = swarm.pairwise_distances(p, W, torus=True)
    assert torch.equal(d, d.transpose(1, 2))
    assert bool((d <= W / math.sqrt(2) * (1 + 1e-6)).all())


def test_minimum_image_examples():
    W = 10.0
    v = torch.tensor([[9.0, -9.0], [5.0, -5.0], [4.9, 0.0], [-5.1, 10.0]])
    out = swarm.minimum_image(v, W, torus=True)
    assert torch.allclose(out, torch.tensor([[-1.0, 1.0], [5.0, -5.0], [4.9, 0.0], [4.9, 0.0]]), atol=1e-6)
    assert bool((out.abs() <= W / 2).all())
    assert torch.equal(swarm.minimum_image(v, W, torus=False), v)


def test_edge_vectors_point_from_receiver_to_sender():
    # agents at x = 1 and x = 11 on a torus of 12: agent 1 is 2 units to the LEFT of agent 0.
    pos = torch.tensor([[[1.0, 6.0], [11.0, 6.0]]])
    s, r, n = swarm.full_edges(1, 2)
    f = swarm.edge_features(pos[0], pos[0], s, r, 12.0, True)
    row = ((s == 1) & (r == 0)).nonzero().item()
    assert torch.allclose(f[row], torch.tensor([-2.0, 0.0, 2.0]) / 12.0)


def test_circle_start_geometry():
    W, N = 12.0, 10
    env = swarm.make("rendezvous", num_envs=3, num_agents=N, world_size=W)
    env.reset(start="circle")
    p = env.positions.double()
    centre = torch.tensor([W / 2, W / 2], dtype=torch.float64)
    r = (p - centre).norm(dim=-1)
    assert torch.allclose(r, torch.full_like(r, W / 4), atol=1e-5)  # diameter W / 2
    ang = torch.atan2(p[..., 1] - W / 2, p[..., 0] - W / 2)
    expected = torch.remainder(torch.arange(N, dtype=torch.float64) * 2 * math.pi / N + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(
        torch.remainder(ang - expected + math.pi, 2 * math.pi) - math.pi, torch.zeros_like(ang), atol=1e-5
    )
    assert torch.equal(env.positions[0], env.positions[2])  # deterministic: every world the same


def test_circle_start_evaders():
    env = swarm.make("pursuit", num_envs=2, num_agents=8)
    env.reset(start="circle")
    assert torch.allclose(env.evader_positions, torch.full((2, 1, 2), 50.0))
    multi = swarm.make("pursuit", num_envs=2, num_agents=8, num_evaders=4)
    multi.reset(start="circle")
    r = (multi.evader_positions - 50.0).norm(dim=-1)
    assert torch.allclose(r, torch.full_like(r, 12.5), atol=1e-4)  # diameter W / 4


def test_random_start_is_uniform_inside_margin():
    env = swarm.make("rendezvous", num_envs=50, num_agents=40, world_size=10.0, spawn_margin=0.1)
    env.reset(seed=3)
    p = env.positions
    assert bool((p >= 1.0).all()) and bool((p <= 9.0).all())
    assert abs(p.mean().item() - 5.0) < 0.1
