"""Trust Region Layers (ppo.trust_region, algo.name = "trl"): the projections keep a Gaussian inside its bound
unchanged and put one outside exactly on it (distances checked with full-matrix formulas and torch.distributions),
their gradients are finite and match finite differences, the whole loss matches a hand computation, the
options are validated, and a TRL run is deterministic and resumes bit-identically after kill -9."""

from __future__ import annotations

import csv
import math

import pytest
import torch
from test_ppo_train import TINY, TINY_PURSUIT, _cli, _train_args, kill_after_first_checkpoint

from ppo.checkpoint import load_checkpoint
from ppo.cli import main as cli_main
from ppo.config import ConfigError, make_config
from ppo.sweeps import SpecError, expand_spec, load_spec
from ppo.train import Trainer
from ppo.trust_region import (
    PROJECTIONS,
    cov_distance,
    entropy_bound,
    kl_interpolation_weight,
    mean_distance,
    project_cov,
    project_entropy,
    project_mean,
    trl_loss,
)

F64 = torch.float64
MEAN_BOUND, COV_BOUND = 0.03, 0.002


def _gaussians(seed: int, rows: int = 6, dims: int = 3) -> tuple[torch.Tensor, ...]:
    """(mean, std, old_mean, old_std) ``[rows, dims]`` in float64, the new ones far from the old."""
    g = torch.Generator().manual_seed(seed)
    old_mean = torch.randn(rows, dims, generator=g, dtype=F64)
    old_std = 0.5 + torch.rand(rows, dims, generator=g, dtype=F64)
    mean = old_mean + 0.5 * torch.randn(rows, dims, generator=g, dtype=F64)
    std = old_std * torch.exp(0.4 * torch.randn(rows, dims, generator=g, dtype=F64))
    return mean, std, old_mean, old_std


# ----------------------------------------------------------------------------- independent distances


def _numeric_mean_distance(mean, old_mean, old_std, projection):
    """Mahalanobis distance with the full old covariance (a linear solve), halved for the KL."""
    cov = torch.diag_embed(old_std.pow(2))
    diff = (mean - old_mean).unsqueeze(-1)
    maha = (diff.transpose(-1, -2) @ torch.linalg.solve(cov, diff)).squeeze(-1).squeeze(-1)
    return 0.5 * maha if projection == "kl" else maha


def _numeric_cov_distance(std, old_std, projection):
    """The covariance parts from full matrices: KL by torch.distributions, W2 of the old-whitened
    covariance with a matrix square root by eigendecomposition, Frobenius by the matrix norm."""
    cov, old_cov = torch.diag_embed(std.pow(2)), torch.diag_embed(old_std.pow(2))
    if projection == "kl":
        zero = torch.zeros(std.shape, dtype=F64)
        p = torch.distributions.MultivariateNormal(zero, covariance_matrix=cov)
        q = torch.distributions.MultivariateNormal(zero, covariance_matrix=old_cov)
        return torch.distributions.kl_divergence(p, q)
    if projection == "w2":
        whiten = torch.linalg.inv(torch.linalg.cholesky(old_cov))  # old_cov^-1/2 (diagonal: Cholesky = sqrt)
        c = whiten @ cov @ whiten.transpose(-1, -2)
        eigenvalues, vectors = torch.linalg.eigh(c)
        sqrt_c = vectors @ torch.diag_embed(eigenvalues.sqrt()) @ vectors.transpose(-1, -2)
        eye = torch.eye(std.shape[-1], dtype=F64)
        return torch.diagonal(c + eye - 2.0 * sqrt_c, dim1=-2, dim2=-1).sum(-1)
    return torch.linalg.matrix_norm(cov - old_cov, ord="fro").pow(2)


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_distances_match_the_full_matrix_formulas(projection) -> None:
    mean, std, old_mean, old_std = _gaussians(0)
    torch.testing.assert_close(
        mean_distance(mean, old_mean, old_std, projection), _numeric_mean_distance(mean, old_mean, old_std, projection)
    )
    torch.testing.assert_close(cov_distance(std, old_std, projection), _numeric_cov_distance(std, old_std, projection))


# ----------------------------------------------------------------------------- projections


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_a_gaussian_inside_the_bound_is_unchanged(projection) -> None:
    _, _, old_mean, old_std = _gaussians(1)
    mean = old_mean + 0.01 * old_std  # d_mean = 3e-4 (kl: 1.5e-4) < 0.03
    std = old_std * 1.005  # d_cov below 1e-4 (w2, kl), 1e-3 (frob) with these stds
    assert bool((_numeric_cov_distance(std, old_std, projection) < COV_BOUND).all())
    assert torch.equal(project_mean(mean, old_mean, old_std, projection, MEAN_BOUND), mean)
    assert torch.equal(project_cov(std, old_std, projection, COV_BOUND), std)
    assert torch.equal(project_cov(old_std, old_std, projection, COV_BOUND), old_std)


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_a_gaussian_outside_the_bound_ends_exactly_on_it(projection) -> None:
    mean, std, old_mean, old_std = _gaussians(2)
    assert bool((_numeric_mean_distance(mean, old_mean, old_std, projection) > MEAN_BOUND).all())
    assert bool((_numeric_cov_distance(std, old_std, projection) > COV_BOUND).all())
    proj_mean = project_mean(mean, old_mean, old_std, projection, MEAN_BOUND)
    proj_std = project_cov(std, old_std, projection, COV_BOUND)
    d_mean = _numeric_mean_distance(proj_mean, old_mean, old_std, projection)
    d_cov = _numeric_cov_distance(proj_std, old_std, projection)
    assert torch.allclose(d_mean, torch.full_like(d_mean, MEAN_BOUND), rtol=0, atol=1e-6), d_mean
    assert torch.allclose(d_cov, torch.full_like(d_cov, COV_BOUND), rtol=0, atol=1e-6), d_cov
    # the mean moves along the step (the nearest point of the ellipsoid in the old metric)
    step, new_step = (mean - old_mean), (proj_mean - old_mean)
    torch.testing.assert_close(new_step, step * (new_step.norm(dim=-1) / step.norm(dim=-1)).unsqueeze(-1))
    # each std ends between the old and the new one
    low, high = torch.minimum(std, old_std), torch.maximum(std, old_std)
    assert bool(((proj_std >= low - 1e-12) & (proj_std <= high + 1e-12)).all())


def test_the_kl_projection_interpolates_the_precision() -> None:
    _, std, _, old_std = _gaussians(3)
    w = kl_interpolation_weight(std, old_std, COV_BOUND)
    assert bool(((w > 0) & (w < 1)).all())
    precision = project_cov(std, old_std, "kl", COV_BOUND).pow(-2)
    torch.testing.assert_close(precision, (1 - w).unsqueeze(-1) / std.pow(2) + w.unsqueeze(-1) / old_std.pow(2))


def test_the_projections_broadcast_a_state_independent_std() -> None:
    """The policy's std is ``[D]``: projected once, the same as row by row."""
    mean, std, old_mean, old_std = _gaussians(4)
    for projection in PROJECTIONS:
        one = project_cov(std[0], old_std[0], projection, COV_BOUND)
        torch.testing.assert_close(one, project_cov(std[:1], old_std[:1], projection, COV_BOUND)[0])
        rows = project_mean(mean, old_mean, old_std[0], projection, MEAN_BOUND)
        torch.testing.assert_close(rows[2], project_mean(mean[2], old_mean[2], old_std[0], projection, MEAN_BOUND))


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_projection_gradients_match_finite_differences(projection) -> None:
    mean, std, old_mean, old_std = _gaussians(5)
    std = torch.cat([std[:3], old_std[3:] * 1.001])  # rows 0-2 projected, rows 3-5 inside
    mean = torch.cat([mean[:3], old_mean[3:] + 1e-3])
    assert torch.autograd.gradcheck(
        lambda m: project_mean(m, old_mean, old_std, projection, MEAN_BOUND), (mean.requires_grad_(),)
    )
    assert torch.autograd.gradcheck(lambda s: project_cov(s, old_std, projection, COV_BOUND), (std.requires_grad_(),))


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_loss_gradients_are_finite_at_the_old_policy(projection) -> None:
    """At the first minibatch the new policy is the old one (all distances 0): gradients stay finite."""
    torch.manual_seed(0)
    mean = torch.randn(8, 2, requires_grad=True)
    log_std = torch.zeros(2, requires_grad=True)
    values = torch.randn(8, requires_grad=True)
    loss, stats = trl_loss(
        mean,
        log_std.exp(),
        mean.detach(),
        log_std.detach().exp(),
        torch.randn(8, 2),
        torch.randn(8),
        torch.randn(8),
        values,
        values.detach(),
        torch.randn(8),
        projection=projection,
        mean_bound=MEAN_BOUND,
        cov_bound=COV_BOUND,
        trust_region_coef=1.0,
        min_entropy=3.0,
        clip_coef=0.2,
        clip_vloss=True,
        vf_coef=0.5,
        ent_coef=0.01,
    )
    loss.backward()
    for name, x in (("mean", mean), ("log_std", log_std), ("values", values)):
        assert bool(torch.isfinite(x.grad).all()) and bool(x.grad.abs().sum() > 0), name
    assert all(bool(torch.isfinite(v)) for v in stats.values())


# ----------------------------------------------------------------------------- entropy control


def test_entropy_schedules_run_from_the_initial_to_the_target_entropy() -> None:
    assert entropy_bound("none", 3, 10, 2.8, 0.0, 0.5) is None
    assert entropy_bound("linear", 0, 10, 2.8, 0.8, 0.5) == pytest.approx(2.8)
    assert entropy_bound("linear", 5, 10, 2.8, 0.8, 0.5) == pytest.approx(1.8)
    assert entropy_bound("linear", 10, 10, 2.8, 0.8, 0.5) == pytest.approx(0.8)
    assert entropy_bound("exp", 0, 10, 2.8, 0.8, 0.5) == pytest.approx(2.8)
    assert entropy_bound("exp", 10, 10, 2.8, 0.8, 0.5) == pytest.approx(0.8 + 2.0 * 0.5**10)


def test_the_entropy_projection_lifts_a_std_below_the_bound_onto_it() -> None:
    std = torch.tensor([[0.2, 0.5], [1.0, 2.0]], dtype=F64)
    entropy = torch.distributions.Normal(torch.zeros_like(std), std).entropy().sum(-1)  # [0.2, 2.84]
    bound = 1.0
    lifted = project_entropy(std, bound)
    new_entropy = torch.distributions.Normal(torch.zeros_like(std), lifted).entropy().sum(-1)
    assert float(entropy[0]) < bound < float(entropy[1])
    assert new_entropy[0].item() == pytest.approx(bound, abs=1e-12)
    assert torch.equal(lifted[1], std[1])
    torch.testing.assert_close(lifted[0] / std[0], torch.full((2,), float(lifted[0, 0] / std[0, 0]), dtype=F64))
    assert project_entropy(std, None) is std


# ----------------------------------------------------------------------------- the whole loss


def _normal_log_prob(x: float, mu: float, sigma: float) -> float:
    return -0.5 * ((x - mu) / sigma) ** 2 - math.log(sigma) - 0.5 * math.log(2 * math.pi)


def test_the_whole_loss_on_a_hand_computed_case() -> None:
    """Two agents, one action dimension, W2: agent 0's mean step (0 -> 0.5 under old std 1, d = 0.25) is
    scaled by sqrt(0.01 / 0.25) = 0.2 to 0.1; agent 1 did not move. The shared std 1.5 (old 1, d = 0.25)
    is projected to 1 + 0.5 * sqrt(0.01 / 0.25) = 1.1."""
    mu_p, sigma_p = 0.1, 1.1
    actions, old_log_prob, advantages = [0.3, -0.4], [-1.0, -1.2], [2.0, -1.0]
    ratio0 = math.exp(_normal_log_prob(actions[0], mu_p, sigma_p) - old_log_prob[0])
    ratio1 = math.exp(_normal_log_prob(actions[1], 0.2, sigma_p) - old_log_prob[1])
    policy = -(advantages[0] * ratio0 + advantages[1] * ratio1) / 2
    entropy = 0.5 + 0.5 * math.log(2 * math.pi) + math.log(sigma_p)
    regression = ((0.5 - mu_p) / sigma_p) ** 2 / 2  # agent 1 is on its projection
    value = 0.5 * ((1.0 - 0.5) ** 2 + (0.8 - 0.75) ** 2) / 2  # unclipped (clip_vloss off)
    expected = policy - 0.1 * entropy + 0.5 * value + 2.0 * regression

    loss, stats = trl_loss(
        torch.tensor([[0.5], [0.2]], dtype=F64),
        torch.tensor([1.5], dtype=F64),
        torch.tensor([[0.0], [0.2]], dtype=F64),
        torch.tensor([1.0], dtype=F64),
        torch.tensor(actions, dtype=F64).unsqueeze(-1),
        torch.tensor(old_log_prob, dtype=F64),
        torch.tensor(advantages, dtype=F64),
        torch.tensor([1.0, 0.8], dtype=F64),
        torch.tensor([0.0, 0.0], dtype=F64),
        torch.tensor([0.5, 0.75], dtype=F64),
        projection="w2",
        mean_bound=0.01,
        cov_bound=0.01,
        trust_region_coef=2.0,
        min_entropy=None,
        clip_coef=0.2,
        clip_vloss=False,
        vf_coef=0.5,
        ent_coef=0.1,
    )
    assert loss.item() == pytest.approx(expected, abs=1e-12)
    assert stats["policy_loss"].item() == pytest.approx(policy, abs=1e-12)
    assert stats["trust_region_loss"].item() == pytest.approx(2.0 * regression, abs=1e-12)
    assert stats["mean_projected"].item() == 0.5 and stats["cov_projected"].item() == 1.0


# ----------------------------------------------------------------------------- config and training


@pytest.mark.parametrize(
    "override,key",
    [
        ("algo.name=trpo", "algo.name"),
        ("algo.projection=w1", "algo.projection"),
        ("algo.mean_bound=0", "algo.mean_bound"),
        ("algo.cov_bound=-1e-3", "algo.cov_bound"),
        ("algo.trust_region_coef=-1", "algo.trust_region_coef"),
        ("algo.entropy_schedule=cosine", "algo.entropy_schedule"),
        ("algo.entropy_temperature=1.5", "algo.entropy_temperature"),
        ("algo.mean_bond=0.1", "algo.mean_bond"),
    ],
)
def test_bad_trl_options_are_one_line_errors_naming_the_key(override, key) -> None:
    with pytest.raises(ConfigError, match=f"^{key}: ") as info:
        make_config("rendezvous", overrides=[override])
    assert "\n" not in str(info.value)


def test_the_default_algorithm_is_ppo() -> None:
    config = make_config("rendezvous")
    assert config.algo.name == "ppo" and config.to_dict()["algo"]["projection"] == "w2"


TRL = ["algo.name=trl", "ppo.learning_rate=0.01", "ppo.anneal_lr=false", "algo.mean_bound=0.002", "algo.cov_bound=1e-5"]


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_a_trl_update_keeps_the_std_on_the_trust_region(tmp_path, projection) -> None:
    """After an update log_std holds its projection: within cov_bound of the rollout's std (on it, here)."""
    torch.set_num_threads(1)
    config = make_config("rendezvous", overrides=TINY + TRL + [f"algo.projection={projection}"])
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    old_std = trainer.policy.log_std.detach().exp().clone()
    losses = trainer.update(trainer.rollout(1))
    d_cov = cov_distance(trainer.policy.log_std.detach().exp().double(), old_std.double(), projection)
    assert losses["cov_projected"] > 0 and losses["mean_projected"] > 0
    assert d_cov.item() == pytest.approx(1e-5, rel=1e-3)


def test_a_trl_run_is_deterministic(tmp_path) -> None:
    torch.set_num_threads(1)
    config = make_config(
        "rendezvous",
        overrides=TINY + TRL + ["train.num_iterations=3", "algo.projection=kl", "algo.entropy_schedule=exp"],
    )
    a = Trainer(config, str(tmp_path / "a"), log=lambda s: None)
    b = Trainer(config, str(tmp_path / "b"), log=lambda s: None)
    a.run(), b.run()
    for name, tensor in a.policy.state_dict().items():
        assert torch.equal(tensor, b.policy.state_dict()[name]), name
    assert a.rows[-1]["mean_projected"] > 0


def test_trl_trains_on_the_heterogeneous_pursuit_graphs(tmp_path) -> None:
    torch.set_num_threads(1)
    config = make_config("pursuit", overrides=TINY_PURSUIT + TRL + ["train.num_iterations=2", "algo.projection=frob"])
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    row = trainer.run()
    assert row["iteration"] == 2 and row["mean_projected"] > 0
    assert all(math.isfinite(row[k]) for k in ("policy_loss", "trust_region_loss", "mean_distance", "cov_distance"))


class _Killed(Exception):
    pass


def test_a_trl_run_stopped_after_a_checkpoint_resumes_bit_identically(tmp_path, monkeypatch) -> None:
    """The short, in-process version of the kill -9 test below: stopped after the checkpoint of iteration 2."""
    torch.set_num_threads(1)
    config_overrides = TINY + TRL + ["train.num_iterations=4", "algo.entropy_schedule=exp"]
    config = make_config("rendezvous", overrides=config_overrides)
    straight = Trainer(config, str(tmp_path / "straight"), log=lambda s: None)
    straight.run()
    save = Trainer.save

    def save_then_die(self: Trainer) -> None:
        save(self)
        if self.iteration == 2:
            raise _Killed

    monkeypatch.setattr(Trainer, "save", save_then_die)
    with pytest.raises(_Killed):
        Trainer(config, str(tmp_path / "killed"), log=lambda s: None).run()
    monkeypatch.setattr(Trainer, "save", save)
    resumed = Trainer(config, str(tmp_path / "killed"), log=lambda s: None)
    resumed.run()
    assert resumed.resumed and resumed.iteration == straight.iteration == 4
    for name, tensor in straight.policy.state_dict().items():
        assert torch.equal(tensor, resumed.policy.state_dict()[name]), name
    other = make_config("rendezvous", overrides=config_overrides + ["algo.projection=kl"])
    with pytest.raises(ConfigError, match="^algo.projection: the run in"):
        Trainer(other, str(tmp_path / "killed"), log=lambda s: None).try_resume()


@pytest.mark.slow
def test_a_trl_run_killed_and_resumed_is_bit_identical(tmp_path) -> None:
    """kill -9 in the middle of an iteration (the slow wrapper of test_ppo_train), resume, compare."""
    extra = [a for s in TRL + ["algo.projection=kl", "algo.entropy_schedule=linear"] for a in ("--set", s)]
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    kill_after_first_checkpoint(tmp_path, _train_args(killed)[2:] + extra)
    assert 2 <= load_checkpoint(str(killed / "checkpoint.pt"))["iteration"] < 6
    torch.set_num_threads(1)
    assert cli_main(_train_args(straight)[2:] + extra) == 0
    p_resume = _cli(_train_args(killed) + extra)
    out, _ = p_resume.communicate(timeout=120)
    assert p_resume.returncode == 0, out
    a, b = load_checkpoint(str(straight / "checkpoint.pt")), load_checkpoint(str(killed / "checkpoint.pt"))
    assert a["iteration"] == b["iteration"] == 6 and a["config"]["algo"]["name"] == "trl"
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name
    rows_a, rows_b = (list(csv.DictReader(open(run / "metrics.csv"))) for run in (straight, killed))
    skip = {"time", "agent_steps_per_s", "rollout_s", "update_s"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in rows_a] == [
        {k: v for k, v in r.items() if k not in skip} for r in rows_b
    ]


def test_a_sweep_grid_over_the_algorithm(tmp_path) -> None:
    spec_path = tmp_path / "trl.toml"
    spec_path.write_text(
        'task = "rendezvous"\nseeds = [1, 2]\n\n[grid]\n'
        '"algo.name" = ["ppo", "trl"]\n"algo.projection" = ["kl", "frob"]\n'
    )
    plans = expand_spec(load_spec(str(spec_path)), out=str(tmp_path / "out"))
    assert len(plans) == 8 and len({p.name for p in plans}) == 8
    assert {(p.config.algo.name, p.config.algo.projection) for p in plans} == {
        (n, k) for n in ("ppo", "trl") for k in ("kl", "frob")
    }
    bad = tmp_path / "bad.toml"
    bad.write_text('task = "rendezvous"\n\n[grid]\n"algo.projektion" = ["kl"]\n')
    with pytest.raises(SpecError, match="algo.projektion"):
        load_spec(str(bad))
