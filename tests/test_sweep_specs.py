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
    "7.2-box-clustering-hops": (30, ["clusters", "policy.num_hops"], "box_clustering"),
    # the same with the learning aids of docs/results.md, "Diagnosis" (shaping, per-agent credit), hops 1-4
    "7.2-box-clustering-hops-shaped": (40, ["clusters", "policy.num_hops"], "box_clustering"),
    # issue 13: PPO vs TRL-W2 on pursuit, with and without the code-level optimizations
    "7.2-pursuit-trl-vs-ppo": (10, ["algo"], "pursuit"),
    "7.2-pursuit-trl-vs-ppo-bare": (10, ["algo"], "pursuit"),
    "7.2-pursuit-trl-projections": (10, ["algo"], "pursuit"),  # KL and Frobenius, seeds 1-5
    "7.2-pursuit-trl-vs-ppo-seeds6-10": (10, ["algo"], "pursuit"),
    "7.2-pursuit-trl-kl-as-w2": (3, ["algo"], "pursuit"),  # the KL = W2 (mean bound 0.06) check
    # issue 12's chapter-6 gaps: 5 seeds, equal budgets (no early stop, constant learning rate)
    "6.1b-rendezvous-hops-aggregation": (35, ["setting"], "rendezvous"),
    "6.1c-rendezvous-hops-60it": (15, ["setting"], "rendezvous"),
    "6.3b-dispersion-aggregation": (20, ["policy.reducer"], "dispersion"),
    "6.6-pursuit-hops-observation-radius": (20, ["policy.num_hops"], "pursuit"),
    "6.6-pursuit-hops-observation-radius-120it": (20, ["policy.num_hops"], "pursuit"),  # 4x the budget
    # 6.4 at a budget where no culling solves (the preset's annealed learning rate), random starts
    "6.4b-rendezvous-culling-random-starts": (45, ["setting"], "rendezvous"),
    # 6.2's downward ablation (train on 20 agents, evaluate on 5, 10, 20) at 5 seeds, random starts
    "6.2b-rendezvous-downward-5-seeds": (20, ["policy.num_hops"], "rendezvous"),
}


def test_every_chapter_6_and_7_experiment_has_a_spec():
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
    if spec.name[3:4] in ("b", "c"):  # issue 12's reruns: >= 5 seeds, one budget for every setting
        assert len(spec.seeds) >= 5
        # 6.4b keeps the preset's annealed learning rate (one run length for all); the others hold it
        # constant, so that a longer run can resume a shorter one (6.1c from 6.1b)
        anneal = spec.name.startswith("6.4b")
        assert {(p.config.train.stop_metric, p.config.ppo.anneal_lr, p.config.train.num_iterations) for p in plans} == {
            ("", anneal, plans[0].config.train.num_iterations)
        }
        settings = {(p.config.policy.reducer, p.config.policy.num_hops) for p in plans}
        assert (
            settings
            == {
                "6.1b-rendezvous-hops-aggregation": {("mean", 1), ("mean", 2), ("mean", 3), ("mean", 4)}
                | {("sum", 2), ("max", 2), ("attention", 2)},
                "6.1c-rendezvous-hops-60it": {("mean", 1), ("mean", 2), ("mean", 4)},
                "6.3b-dispersion-aggregation": {("mean", 2), ("sum", 2), ("max", 2), ("attention", 2)},
                "6.4b-rendezvous-culling-random-starts": {("mean", 1), ("mean", 2), ("mean", 3)},
                "6.2b-rendezvous-downward-5-seeds": {("mean", 1), ("mean", 2), ("mean", 3), ("mean", 4)},
            }[spec.name]
        )
    if spec.name.startswith("6.6"):  # the evader only within 20, agents within 25: hops carry the target
        options = {(p.config.env.options["evader_edge_radius"], p.config.env.options["radius"]) for p in plans}
        assert options == {(20.0, 25.0)} and {p.config.policy.num_hops for p in plans} == {1, 2, 3, 4}
    if spec.name.startswith("6.2-"):
        assert spec.evaluate["agents"] == [5, 10, 20]
        assert {p.config.env.num_agents for p in plans} == {5, 20}
    if spec.name.startswith("6.2b"):  # trained on 20, every evaluation also on 5 and 10 (random starts too)
        assert {p.config.env.num_agents for p in plans} == {20}
        assert {tuple(p.config.eval.agent_counts) for p in plans} == {(5, 10, 20)}
    if spec.name.startswith("6.3-"):
        assert {p.config.env.options["dispersion_fn"] for p in plans} == {"x", "x^2", "sqrt", "min", "max"}
    if spec.name.startswith("6.4b"):  # no culling, kNN 25 %, distance 25 % and 12.5 % (8 agents)
        culling = {
            (p.config.env.options.get("culling"), p.config.env.options.get("k"), p.config.env.options.get("radius"))
            for p in plans
        }
        n, w = plans[0].config.env.num_agents, plans[0].config.env.options["world_size"]
        assert n == 8 and culling == {
            (None, None, None),
            ("knn", n // 4, None),
            ("radius", None, w / 4),
            ("radius", None, w / 8),
        }
    if spec.name.startswith("6.4-"):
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
    if spec.name.startswith("7.2-pursuit-trl"):
        # PPO against TRL-W2 at equal agent-steps, >= 5 seeds; "bare": the code-level optimizations off;
        # "projections": TRL-KL and TRL-Frobenius on the same settings; "kl-as-w2": the W2 twin of TRL-KL
        algos = {(p.config.algo.name, p.config.algo.projection if p.config.algo.name == "trl" else "") for p in plans}
        expected = {
            "7.2-pursuit-trl-projections": {("trl", "kl"), ("trl", "frob")},
            "7.2-pursuit-trl-kl-as-w2": {("trl", "w2")},
        }.get(spec.name, {("ppo", ""), ("trl", "w2")})
        assert algos == expected and len(spec.seeds) >= (3 if spec.name.endswith("kl-as-w2") else 5)
        bounds = {(p.config.algo.mean_bound, p.config.algo.trust_region_coef) for p in plans}
        assert bounds == ({(0.06, 0.5)} if spec.name.endswith("kl-as-w2") else {(0.03, 1.0)})
        bare = spec.name.endswith("-bare")
        assert {
            (
                p.config.ppo.normalize_obs,
                p.config.ppo.normalize_reward,
                p.config.ppo.anneal_lr,
                p.config.train.num_iterations,
            )
            for p in plans
        } == {(not bare, not bare, not bare, 40)}
    if spec.name.startswith("7.2-box"):
        # C = 2 and C = 3 (3 boxes per cluster) under one tight radius (W / 4, boxes and agents alike)
        opts = {
            (p.config.env.options["num_clusters"], p.config.env.options["num_boxes"], p.config.env.options["radius"])
            for p in plans
        }
        assert opts == {(2, 6, 3.0), (3, 9, 3.0)}
        hops = {1, 2, 3, 4} if spec.name.endswith("shaped") else {1, 2, 4}  # the first sweep left 3 out
        assert {p.config.policy.num_hops for p in plans} == hops and len(spec.seeds) >= 5
        if spec.name.endswith("shaped"):  # the learning aids, each on in every run
            for p in plans:
                o = p.config.env.options
                assert o["progress_coef"] > 0 and o["behind_coef"] > 0 and o["agent_rewards"]
                assert p.config.ppo.agent_rewards and p.config.policy.value_mode == "node"
