"""The chapter-6 sweep specs in experiments/ parse and resolve to valid configs (they are not run here)."""

from __future__ import annotations

import glob
import os

import pytest

from ppo.sweeps import expand_spec, load_spec

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPECS = sorted(glob.glob(os.path.join(ROOT, "experiments", "*.toml")))

EXPECTED = {  # spec -> (runs, grid keys, task)
    "6.1-rendezvous-hops-latent": (36, ["policy.num_hops", "policy.latent_size"], "rendezvous"),
    "6.2-rendezvous-ablation-agents": (24, ["env.num_agents", "policy.num_hops"], "rendezvous"),
    "6.3-dispersion-reward-hops": (45, ["env.options.dispersion_fn", "policy.num_hops"], "dispersion"),
    "6.4-rendezvous-culling-hops": (84, ["observation", "policy.num_hops"], "rendezvous"),
    "6.5-pursuit-single-evader": (18, ["policy.num_hops", "policy.type_combine"], "pursuit"),
    "6.6-pursuit-hops-observation-radius": (12, ["policy.num_hops"], "pursuit"),
}


def test_every_chapter_6_experiment_has_a_spec():
    assert sorted(os.path.splitext(os.path.basename(p))[0] for p in SPECS) == sorted(EXPECTED)


@pytest.mark.parametrize("path", SPECS, ids=lambda p: os.path.basename(p))
def test_spec_resolves(path, tmp_path):
    spec = load_spec(path)
    runs, keys, task = EXPECTED[spec.name]
    assert [a.key for a in spec.axes] == keys
    assert len(spec.seeds) >= 3
    assert "scale" in spec.text.lower()  # the laptop scale is written down
    plans = expand_spec(spec, out=str(tmp_path))
    assert len(plans) == runs and len({p.name for p in plans}) == runs
    for plan in plans:
        c = plan.config
        assert c.env.task == task and c.train.seed in spec.seeds
        assert c.ppo.num_steps % c.env.options.get("max_steps", 24) == 0  # reset_each_iteration holds
        assert c.train.num_iterations <= 200  # laptop scale
    if spec.name.startswith("6.6"):  # the evader only within 20, agents within 25: hops carry the target
        options = {(p.config.env.options["evader_edge_radius"], p.config.env.options["radius"]) for p in plans}
        assert options == {(20.0, 25.0)} and {p.config.policy.num_hops for p in plans} == {1, 2, 3, 4}
    if spec.name.startswith("6.2"):
        assert spec.evaluate["agents"] == [5, 10, 20]
        assert {p.config.env.num_agents for p in plans} == {5, 20}
    if spec.name.startswith("6.3"):
        assert {p.config.env.options["dispersion_fn"] for p in plans} == {"x", "x^2", "sqrt", "min", "max"}
    if spec.name.startswith("6.4"):
        culling = {
            (p.config.env.options.get("culling"), p.config.env.options.get("k"), p.config.env.options.get("radius"))
            for p in plans
        }
        n, w = plans[0].config.env.num_agents, plans[0].config.env.options["world_size"]
        assert culling == {
            (None, None, None),
            ("knn", n // 2, None),
            ("knn", n // 4, None),
            ("knn", n // 8, None),
            ("radius", None, w / 2),
            ("radius", None, w / 4),
            ("radius", None, w / 8),
        }
    if spec.name.startswith("6.5"):
        import swarm

        # the resolved env (spec, pursuit preset and env defaults): one voronoi evader
        for p in plans:
            env = swarm.make("pursuit", num_envs=1, num_agents=p.config.env.num_agents, **p.config.env.options)
            assert (env.config.evader_policy, env.config.num_evaders) == ("voronoi", 1)
        assert {(p.config.train.start, p.config.env.num_agents) for p in plans} == {("circle", 10)}
