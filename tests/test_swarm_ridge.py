"""The ridge evader (ma_envs' Voronoi evader) against a straightforward per-world reference.

The reference follows ma_envs' evader step literally, one world at a time: the 2W tiling on a torus,
the visible (at most 10 nearest) sites, the points mirrored across the box's walls, scipy's Voronoi
diagram, the ridge shared with the nearest pursuer, its crossing with the segment evader -> pursuer, and
the alpha_h / alpha_v formula. The vectorized :func:`swarm.ridge_directions` must agree with it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import swarm
from swarm.evaders import ridge_sites

scipy_spatial = pytest.importorskip("scipy.spatial")

W = 100.0


def _segment_crossing(p0, p1, a, b):
    """The crossing point of the segments p0-p1 and a-b, or None (parallel or apart)."""
    r, s = p1 - p0, b - a
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-12:
        return None
    t = ((a[0] - p0[0]) * s[1] - (a[1] - p0[1]) * s[0]) / denom
    u = ((a[0] - p0[0]) * r[1] - (a[1] - p0[1]) * r[0]) / denom
    if -1e-9 <= t <= 1 + 1e-9 and -1e-9 <= u <= 1 + 1e-9:
        return p0 + t * r
    return None


def reference_directions(evader, agents, world_size, torus, obs_radius, max_visible=10):
    """All directions ma_envs' evader may take ``[(u, pursuer_site)]`` (several only for equally near pursuers).

    ``evader [2]``, ``agents [N, 2]`` numpy float64. An empty list: it stands still.
    """
    if torus:
        shifts = np.array([[0.0, 0.0], [world_size, 0.0], [0.0, world_size], [world_size, world_size]])
        sites = np.concatenate([agents + s for s in shifts])  # image s of agent n at s N + n
        e = evader + world_size * (evader < world_size / 2)
        box = (0.0, 2 * world_size, 0.0, 2 * world_size)
    else:
        sites, e = agents.copy(), evader.copy()
        box = (0.0, world_size, 0.0, world_size)
    dist = np.linalg.norm(sites - e, axis=1)
    visible = list(np.where(dist < obs_radius)[0])
    if len(visible) > max_visible:
        visible = list(np.argsort(dist, kind="stable")[:max_visible])
    closest = set(np.where(dist == dist.min())[0])
    points = np.vstack([sites[visible], e])
    evader_index = len(visible)
    mirrored = []
    for axis, wall in ((0, box[0]), (0, box[1]), (1, box[2]), (1, box[3])):
        m = points.copy()
        m[:, axis] = 2 * wall - m[:, axis]
        mirrored.append(m)
    vor = scipy_spatial.Voronoi(np.vstack([points] + mirrored))
    out = []
    for ridge, vertices in zip(vor.ridge_points, vor.ridge_vertices):
        if evader_index not in ridge or max(ridge) > evader_index:
            continue
        site = visible[min(ridge)]
        if site not in closest:
            continue
        a, b = vor.vertices[vertices[0]], vor.vertices[vertices[1]]
        L = np.linalg.norm(b - a)
        xi = sites[site] - e
        eta_h = xi / np.linalg.norm(xi)
        eta_v = np.array([-eta_h[1], eta_h[0]])
        crossing = _segment_crossing(e, sites[site], a, b)
        low = a if np.dot(b - a, eta_v) > 0 else b
        assert crossing is not None  # the midpoint of the nearest pursuer is always on the cell's boundary
        l_i = np.linalg.norm(low - crossing)
        alpha_h = -L / 2
        alpha_v = (l_i**2 - (L - l_i) ** 2) / (2 * np.linalg.norm(xi))
        out.append(((alpha_h * eta_h - alpha_v * eta_v) / math.sqrt(alpha_h**2 + alpha_v**2), site))
    return out


def _vectorized(evaders, agents, torus, obs_radius, max_visible=10):
    e = torch.as_tensor(evaders, dtype=torch.float64)[:, None, :]
    a = torch.as_tensor(agents, dtype=torch.float64)
    return swarm.ridge_directions(e, a, W, torus, obs_radius, max_visible)[:, 0].numpy()


def _check_against_reference(evaders, agents, torus, obs_radius, max_visible=10):
    got = _vectorized(evaders, agents, torus, obs_radius, max_visible)
    for b in range(len(evaders)):
        options = reference_directions(evaders[b], agents[b], W, torus, obs_radius, max_visible)
        if not options:
            np.testing.assert_array_equal(got[b], 0.0, err_msg=f"world {b}: should stand still")
            continue
        errors = [np.abs(got[b] - u).max() for u, _ in options]
        assert min(errors) < 1e-6, f"world {b}: got {got[b]}, reference {[u for u, _ in options]}"


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("obs_radius", [W * math.sqrt(2), 30.0])
def test_random_states_match_the_reference(torus, obs_radius):
    rng = np.random.default_rng(0 if torus else 1)
    B, N = 60, 10
    agents = rng.uniform(0, W, size=(B, N, 2))
    evaders = rng.uniform(0, W, size=(B, 2))
    _check_against_reference(evaders, agents, torus, obs_radius)


def test_more_agents_than_visible_sites_use_the_10_nearest():
    rng = np.random.default_rng(2)
    agents = rng.uniform(0, W, size=(30, 25, 2))
    evaders = rng.uniform(0, W, size=(30, 2))
    _check_against_reference(evaders, agents, True, math.inf)
    _check_against_reference(evaders, agents, True, math.inf, max_visible=3)


def test_close_clusters_match_the_reference():
    """Agents near the evader (small cells, many cuts by the other sites)."""
    rng = np.random.default_rng(3)
    evaders = rng.uniform(0, W, size=(40, 2))
    agents = (evaders[:, None, :] + rng.normal(0, 6.0, size=(40, 10, 2))) % W
    _check_against_reference(evaders, agents, True, W * math.sqrt(2))


def test_torus_wrap_flees_across_the_border():
    """The nearest pursuer is across the border (x = 99 vs the evader at x = 1): the evader runs toward +x."""
    evaders = np.array([[1.0, 50.0], [50.0, 98.5]])
    agents = np.array([[[99.0, 50.3], [50.0, 10.0]], [[50.2, 1.0], [20.0, 20.0]]])
    _check_against_reference(evaders, agents, True, W * math.sqrt(2))
    got = _vectorized(evaders, agents, True, W * math.sqrt(2))
    assert got[0, 0] > 0.5 and got[1, 1] < 0  # away from the pursuer across the border (not from its image inside)


def test_no_visible_pursuer_stands_still():
    evaders = np.array([[50.0, 50.0], [10.0, 10.0]])
    agents = np.array([[[80.0, 50.0], [50.0, 85.0]], [[60.0, 60.0], [90.0, 95.0]]])
    got = _vectorized(evaders, agents, True, 20.0)
    np.testing.assert_array_equal(got, 0.0)
    assert reference_directions(evaders[0], agents[0], W, True, 20.0) == []
    # visible from the second evader only across the border (10 - (-5) = 15 < 20)
    agents[1, 0] = [95.0, 10.0]
    got = _vectorized(evaders, agents, True, 20.0)
    assert got[1, 0] > 0 and np.linalg.norm(got[1]) == pytest.approx(1.0)


def test_one_visible_pursuer_matches_the_reference():
    rng = np.random.default_rng(4)
    evaders = rng.uniform(0, W, size=(20, 2))
    agents = (evaders[:, None, :] + rng.uniform(-10, 10, size=(20, 1, 2))) % W
    far = (evaders[:, None, :] + 50.0) % W  # 70.7 away: invisible at radius 15
    agents = np.concatenate([agents, far.repeat(3, axis=1)], axis=1)
    _check_against_reference(evaders, agents, True, 15.0)
    _check_against_reference(evaders, agents, False, 15.0)


def test_ties_take_one_of_the_equally_near_pursuers():
    """Pursuers exactly equally far: the direction is ma_envs' for one of them (ours: the lowest site)."""
    evaders = np.array([[50.0, 50.0], [50.0, 50.0], [25.0, 75.0]])
    agents = np.array(
        [
            [[40.0, 50.0], [60.0, 50.0], [50.0, 80.0]],  # two at distance 10
            [[40.0, 50.0], [50.0, 40.0], [90.0, 90.0]],  # two at distance 10, at right angles
            [[15.0, 75.0], [35.0, 75.0], [25.0, 65.0]],  # three at distance 10
        ]
    )
    _check_against_reference(evaders, agents, True, W * math.sqrt(2))
    got = _vectorized(evaders, agents, True, W * math.sqrt(2))
    options = reference_directions(evaders[0], agents[0], W, True, W * math.sqrt(2))
    lowest = min(options, key=lambda o: o[1])[0]
    np.testing.assert_allclose(got[0], lowest, atol=1e-9)


def test_ridge_sites_tile_like_ma_envs():
    """4 images per agent, evader image in [W/2, 3W/2]^2: every agent's minimum image is a site."""
    torch.manual_seed(0)
    e = torch.rand(8, 1, 2, dtype=torch.float64) * W
    a = torch.rand(8, 5, 2, dtype=torch.float64) * W
    offsets, box = ridge_sites(e, a, W, True)
    assert offsets.shape == (8, 1, 20, 2) and box.shape == (8, 1, 4)
    minimum = swarm.relative_vectors(a[:, None], e[:, :, None], W, True)  # [8, 1, 5, 2]
    per_agent = offsets.reshape(8, 1, 4, 5, 2)
    gap = (per_agent - minimum[:, :, None]).abs().amax(-1).amin(2)  # nearest image to the minimum one
    assert float(gap.max()) < 1e-9
    assert bool((box >= W / 2).all()) and bool((box <= 1.5 * W).all())


def _ridge_env(**options):
    base = dict(
        num_envs=3,
        num_agents=4,
        evader_policy="ridge",
        evader_obs_radius=W * math.sqrt(2),
        distance_clip=W * math.sqrt(2),
        velocity_coef=0.0,
        dtype="float64",
        seed=0,
    )
    base.update(options)
    return swarm.make("pursuit", **base)


def test_env_moves_the_evader_first_at_twice_the_speed():
    env = _ridge_env()
    env.reset(seed=1)
    old_e, old_a = env.evader_positions.clone(), env.positions.clone()
    u = swarm.ridge_directions(old_e, old_a, W, True, W * math.sqrt(2))
    env.step(torch.ones(3, 4, 2))  # the agents' move must not change the evader's step
    step = swarm.relative_vectors(env.evader_positions, old_e, W, True)
    torch.testing.assert_close(step, 2.0 * u)
    torch.testing.assert_close(step.norm(dim=-1), torch.full((3, 1), 2.0, dtype=torch.float64))


def test_env_evader_stands_still_when_it_sees_nobody():
    env = _ridge_env(evader_obs_radius=5.0)
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[80.0, 80.0]] * 4] * 3, dtype=torch.float64),
        evader_positions=torch.full((3, 1, 2), 20.0, dtype=torch.float64),
    )
    env.step(torch.zeros(3, 4, 2))
    torch.testing.assert_close(env.evader_positions, torch.full((3, 1, 2), 20.0, dtype=torch.float64))


def test_env_reward_is_the_clipped_minimum_distance_and_catch_at_one():
    env = _ridge_env(num_envs=2, evader_obs_radius=1e-3)  # the evader stands still
    env.reset(seed=0)
    agents = torch.tensor([[[50.0, 30.0], [50.0, 90.0], [10.0, 10.0], [90.0, 10.0]]] * 2, dtype=torch.float64)
    agents[1, 0] = torch.tensor([50.0, 49.5])
    env.set_state(positions=agents, evader_positions=torch.full((2, 1, 2), 50.0, dtype=torch.float64))
    _, reward, terminated, _, info = env.step(torch.zeros(2, 4, 2))
    c = W * math.sqrt(2)
    torch.testing.assert_close(reward, torch.tensor([-20.0 / c, -0.5 / c], dtype=torch.float64))
    assert terminated.tolist() == [False, True]
    # beyond the clip the reward stays at -1
    env = _ridge_env(num_envs=1, distance_clip=10.0, evader_obs_radius=1e-3)
    env.reset(seed=0)
    env.set_state(positions=agents[:1], evader_positions=torch.full((1, 1, 2), 50.0, dtype=torch.float64))
    _, reward, _, _, _ = env.step(torch.zeros(1, 4, 2))
    assert reward.tolist() == [-1.0]


@pytest.mark.parametrize(
    "options, message",
    [
        ({"evader_obs_radius": 10.0}, "evader_obs_radius: only used with evader_policy='ridge'"),
        ({"evader_policy": "ridge", "evader_obs_radius": -1.0}, "evader_obs_radius: expected None or a finite"),
        ({"evader_policy": "ridge", "evader_max_visible": 0}, "evader_max_visible: expected an int >= 1"),
        ({"distance_clip": 0.0}, "distance_clip: expected None or a finite number > 0"),
        ({"distance_clip": 10.0, "num_evaders": 3}, "distance_clip: only used with a single evader"),
        ({"evader_policy": "ridges"}, "evader_policy: expected one of"),
    ],
)
def test_bad_options_are_one_line_config_errors(options, message):
    with pytest.raises(swarm.ConfigError, match=message) as info:
        swarm.make("pursuit", num_envs=1, num_agents=3, **options)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- the Voronoi pursuit baseline


def reference_pursuit_moves(evader, agents, world_size):
    """Per-world Zhou et al. moves on a torus ``[N, 2]`` (unit): scipy's Voronoi diagram of the 2W tiling."""
    N = len(agents)
    shifts = np.array([[0.0, 0.0], [world_size, 0.0], [0.0, world_size], [world_size, world_size]])
    sites = np.concatenate([agents + s for s in shifts])
    e = evader + world_size * (evader < world_size / 2)
    points = np.vstack([sites, e])
    mirrored = []
    for axis, wall in ((0, 0.0), (0, 2 * world_size), (1, 0.0), (1, 2 * world_size)):
        m = points.copy()
        m[:, axis] = 2 * wall - m[:, axis]
        mirrored.append(m)
    vor = scipy_spatial.Voronoi(np.vstack([points] + mirrored))
    ridges = {}
    for ridge, vertices in zip(vor.ridge_points, vor.ridge_vertices):
        if 4 * N in ridge and max(ridge) <= 4 * N:
            ridges[min(ridge)] = vor.vertices[vertices].mean(0)
    moves = np.zeros((N, 2))
    for n in range(N):
        images = sites[n::N]  # its 4 images
        site = n + N * int(np.argmin(np.linalg.norm(images - e, axis=1)))
        target = ridges.get(site, e)
        v = target - sites[site]
        moves[n] = v / np.linalg.norm(v)
    return moves


def _pursuit_env(agents, evaders):
    B, N, _ = agents.shape
    env = swarm.make("pursuit", num_envs=B, num_agents=N, evader_policy="ridge", dtype="float64", seed=0)
    env.reset(seed=0)
    env.set_state(
        positions=torch.as_tensor(agents, dtype=torch.float64),
        evader_positions=torch.as_tensor(evaders[:, None, :], dtype=torch.float64),
    )
    return env


def test_voronoi_pursuit_matches_the_reference():
    rng = np.random.default_rng(5)
    B, N = 30, 10
    agents = rng.uniform(0, W, size=(B, N, 2))
    agents[:10] = (rng.uniform(0, W, size=(10, 1, 2)) + rng.normal(0, 8.0, size=(10, N, 2))) % W  # clustered
    evaders = rng.uniform(0, W, size=(B, 2))
    env = _pursuit_env(agents, evaders)
    got = swarm.voronoi_pursuit_policy()(None, env).numpy()
    sharing = 0
    for b in range(B):
        want = reference_pursuit_moves(evaders[b], agents[b], W)
        np.testing.assert_allclose(got[b], want, atol=1e-6, err_msg=f"world {b}")
        chase = swarm.relative_vectors(torch.as_tensor(evaders[b]), torch.as_tensor(agents[b]), W, True).numpy()
        chase /= np.linalg.norm(chase, axis=1, keepdims=True)
        sharing += int((np.abs(want - chase).max(1) > 1e-3).sum())
    assert sharing > B  # many agents head for a ridge midpoint rather than straight at the evader


def test_voronoi_pursuit_blocked_agent_chases_and_square_cell_closes_in():
    # 4 agents around the evader: a square cell, every ridge's midpoint halfway: straight at the evader.
    # A fifth agent right behind the first shares no ridge: it chases.
    evaders = np.array([[50.0, 50.0]])
    agents = np.array([[[60.0, 50.0], [40.0, 50.0], [50.0, 60.0], [50.0, 40.0], [75.0, 50.0]]])
    got = swarm.voronoi_pursuit_policy()(None, _pursuit_env(agents, evaders)).numpy()[0]
    np.testing.assert_allclose(got, [[-1, 0], [1, 0], [0, -1], [0, 1], [-1, 0]], atol=1e-9)


def test_the_ma_envs_config_file_builds_the_faithful_task():
    from pathlib import Path

    from ppo import make_config
    from ppo.train import make_env

    path = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "pursuit-ma-envs.toml"
    config = make_config("pursuit", str(path))
    assert (config.policy.num_hops, config.policy.reducer) == (2, "mean")
    assert not config.train.reset_each_iteration and config.train.start == "random"
    env = make_env(config, num_envs=2)
    cfg = env.config
    assert (cfg.world_size, cfg.torus, cfg.max_steps, env.num_agents) == (100.0, True, 1024, 10)
    assert (cfg.evader_policy, env.evader_speed, env.max_speed, env.catch_radius) == ("ridge", 2.0, 1.0, 1.0)
    assert cfg.evader_obs_radius == cfg.distance_clip == pytest.approx(W * math.sqrt(2))
    assert env.velocity_coef == 0.0 and cfg.distance_penalty == "min"


def test_the_centroid_config_differs_from_the_ma_envs_config_only_in_the_evader():
    from pathlib import Path

    from ppo import make_config

    configs = Path(__file__).resolve().parent.parent / "experiments" / "configs"
    ridge = make_config("pursuit", str(configs / "pursuit-ma-envs.toml")).to_dict()
    centroid = make_config("pursuit", str(configs / "pursuit-ma-envs-centroid.toml")).to_dict()
    ridge_options, centroid_options = ridge["env"].pop("options"), centroid["env"].pop("options")
    assert centroid == ridge  # policy, PPO, training budget and the rest of the env
    assert centroid_options["evader_policy"] == "voronoi" and ridge_options["evader_policy"] == "ridge"
    for key in ("evader_policy", "evader_obs_radius", "evader_max_visible"):
        ridge_options.pop(key), centroid_options.pop(key, None)
    assert centroid_options == ridge_options
