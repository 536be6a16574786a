"""ppo.sweeps: spec checks, run names, locks, an in-process sweep with resume/retry, summary, plots, CLI."""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys

import pytest

from ppo.locks import acquire_lock, lock_holder_alive, release_lock
from ppo.sweeps import (
    DONE,
    ERROR,
    LOCK,
    SpecError,
    evaluate_sweep,
    expand_spec,
    find_runs,
    load_spec,
    main,
    register_commands,
    run_sweep,
    summary_rows,
    write_summary,
)

TINY_BASE = """
task = "rendezvous"
[base]
"env.num_envs" = 2
"env.num_agents" = 3
"env.options.max_steps" = 4
"ppo.num_steps" = 4
"ppo.update_epochs" = 1
"ppo.num_minibatches" = 1
"policy.latent_size" = 4
"policy.actor_hidden_sizes" = [4]
"policy.critic_hidden_sizes" = [4]
"train.num_iterations" = 2
"train.eval_every" = 1
"train.tensorboard" = false
"train.plots" = false
"eval.episodes" = 1
"""


def write_spec(tmp_path, body: str, name: str = "tiny") -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(body)
    return str(path)


def tiny_spec(tmp_path, extra: str = "", seeds: str = "[0, 1]", name: str = "tiny") -> str:
    return write_spec(tmp_path, f"seeds = {seeds}\n" + TINY_BASE + extra, name)


# ----------------------------------------------------------------------------- specs


@pytest.mark.parametrize(
    "body, key",
    [
        ("bogus = 1\n", "bogus"),
        ('[grid]\n"policy.num_hop" = [1, 2]\n', "policy.num_hop"),
        ('[grid]\n"policy.num_hops" = []\n', "grid.policy.num_hops"),
        ('[grid]\n"policy.num_hops" = 2\n', "grid.policy.num_hops"),
        ('[grid]\n"policy.num_hops" = [1, 1]\n', "grid.policy.num_hops"),
        ('[grid]\n"train.seed" = [1, 2]\n', "train.seed"),
        ('[grid]\n"nope.x" = [1, 2]\n', "nope.x"),
        ('[grid]\nobs = [{label = "a", "env.options.k" = 1}, 3]\n', "grid.obs"),
        ('[base]\n"ppo.not_a_key" = 1\n', "ppo.not_a_key"),
        ('[labels]\n"policy.num_hops" = "hops"\n', "labels.policy.num_hops"),
        ("[evaluate]\nagents = []\n", "evaluate.agents"),
    ],
)
def test_bad_specs_name_the_key(tmp_path, body, key):
    with pytest.raises(SpecError, match=key.replace(".", r"\.")) as info:
        load_spec(write_spec(tmp_path, "seeds = [0]\n" + body))
    assert isinstance(info.value, ValueError)


def test_spec_file_names_with_underscores_name_the_sweep(tmp_path):
    spec = load_spec(tiny_spec(tmp_path, name="my_sweep_v2"))
    assert spec.name == "my_sweep_v2" and spec.default_out == str(tmp_path / "runs" / "my_sweep_v2")


@pytest.mark.parametrize(
    "file_name, named, match",
    [
        ("my sweep", None, r"file name 'my sweep' is not a sweep name .*set name = "),  # a space: set name =
        (".hidden", None, r"file name '\.hidden' is not a sweep name"),  # a hidden default sweep directory
        ("ok", '"a/b"', r"^name: expected a sweep name"),
        ("ok", '".."', r"^name: expected a sweep name"),  # would put the runs next to the spec
        ("my sweep", '"named_ok"', None),  # name = makes any file name fine
    ],
)
def test_sweep_names_follow_one_documented_rule(tmp_path, file_name, named, match):
    body = (f"name = {named}\n" if named else "") + "seeds = [0]\n" + TINY_BASE
    path = write_spec(tmp_path, body, file_name)
    if match is None:
        assert load_spec(path).name == "named_ok"
    else:
        with pytest.raises(SpecError, match=match):
            load_spec(path)


@pytest.mark.parametrize(
    "content, match",
    [
        (b"seeds = [0]\n\xff\xfe", "not a UTF-8 text file"),
        (None, "no such spec file"),
    ],
)
def test_unreadable_specs_name_the_file(tmp_path, content, match):
    path = tmp_path / "spec.toml"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(SpecError, match=match):
        load_spec(str(path))
    with pytest.raises(SpecError, match="cannot read the spec"):
        load_spec(str(tmp_path))  # a directory


@pytest.mark.parametrize(
    "grid, key",
    [
        ('"policy.num_hops" = [1, -1]', "policy.num_hops"),  # ppo's own range check
        ('"env.options.bogus_option" = [1, 2]', "env.options.bogus_option"),  # not a swarm option
        ('"env.options.culling" = ["knn"]', "env.options"),  # knn needs k (swarm's check)
    ],
)
def test_invalid_values_are_reported_when_resolving(tmp_path, grid, key):
    spec = load_spec(tiny_spec(tmp_path, f"[grid]\n{grid}\n"))
    with pytest.raises(SpecError, match=key.replace(".", r"\.")):
        expand_spec(spec)


def test_names_hashes_and_variant_axes(tmp_path):
    extra = """
[grid]
"policy.num_hops" = [1, 2]
obs = [{label = "knn1", "env.options.culling" = "knn", "env.options.k" = 1}, {label = "full"}]
[labels]
"policy.num_hops" = "hops"
"""
    spec = load_spec(tiny_spec(tmp_path, extra))
    plans = expand_spec(spec)
    assert len(plans) == 2 * 2 * 2
    first = plans[0]
    assert first.name.startswith("hops=1_obs=knn1_seed=0-") and len(first.name.split("-")[-1]) == 8
    assert first.config.env.options["k"] == 1 and first.config.train.seed == 0
    assert first.config.train.progress is False  # the sweep default
    assert first.run_dir == os.path.join(str(tmp_path), "runs", "tiny", first.name)
    assert [p.params["seed"] for p in plans] == [0] * 4 + [1] * 4  # seeds outermost
    assert "culling" not in plans[1].config.env.options
    # stable: the same spec gives the same names; another base value gives other hashes
    assert [p.name for p in expand_spec(load_spec(spec.path))] == [p.name for p in plans]
    other = load_spec(
        write_spec(tmp_path, open(spec.path).read().replace('"ppo.num_steps" = 4', '"ppo.num_steps" = 8'), "other")
    )
    assert {p.hash for p in expand_spec(other)}.isdisjoint({p.hash for p in plans})


# ----------------------------------------------------------------------------- locks


def test_lock_exclusive_stale_and_reused_pid(tmp_path):
    lock = str(tmp_path / LOCK)
    assert acquire_lock(lock)
    assert lock_holder_alive(lock)
    assert not acquire_lock(lock)  # held by a live process (this one)
    release_lock(lock)
    assert not os.path.exists(lock)

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    import socket

    with open(lock, "w") as f:
        json.dump({"pid": pid, "host": socket.gethostname()}, f)
    assert not lock_holder_alive(lock)  # dead pid: stale
    assert acquire_lock(lock)
    assert json.load(open(lock))["pid"] == os.getpid()
    release_lock(lock)

    with open(lock, "w") as f:  # our pid, but another process start time: a reused pid
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "start_time": "1"}, f)
    assert not lock_holder_alive(lock)
    with open(lock, "w") as f:  # a lock of an earlier incarnation of the same (requeued) SLURM job
        json.dump({"pid": os.getpid(), "host": "other-node", "owner": "slurm-7_1"}, f)
    assert lock_holder_alive(lock)  # fresh heartbeat from another host
    assert acquire_lock(lock, owner="slurm-7_1")
    release_lock(lock)


# ----------------------------------------------------------------------------- a whole sweep in-process


def test_sweep_resume_retry_summary_and_plots(tmp_path, capsys):
    extra = '[grid]\n"policy.num_hops" = [1, 2]\n[labels]\n"policy.num_hops" = "hops"\n[evaluate]\nagents = [2]\n'
    path = tiny_spec(tmp_path, extra, seeds="[0, 1]")
    out = str(tmp_path / "sweep")
    result = run_sweep(path, out=out, workers=0, progress=False)
    assert [r["status"] for r in result["runs"]] == ["done"] * 4
    runs = find_runs(out)
    assert [r.status for r in runs] == ["done"] * 4
    first = runs[0].run_dir
    for name in (
        "config.toml",
        "checkpoint.pt",
        "metrics.csv",
        DONE,
        "sweep_run.json",
        "sweep-eval-n2-1ep.json",
    ):
        assert os.path.exists(os.path.join(first, name)), name
    assert not os.path.exists(os.path.join(first, LOCK))
    done = json.load(open(os.path.join(first, DONE)))
    assert done["iteration"] == 2 and "eval_final_reward" in done["final"] and "n2" in done["evaluations"]

    # rerun: nothing is retrained
    stamp = os.stat(os.path.join(first, DONE)).st_mtime_ns
    again = run_sweep(path, out=out, workers=0, progress=False)
    assert all(r["status"] == "done" and r["skipped"] for r in again["runs"])
    assert os.stat(os.path.join(first, DONE)).st_mtime_ns == stamp

    # a failing run is reported with its traceback and retried on the next invocation
    broken = runs[1].run_dir
    os.remove(os.path.join(broken, DONE))
    with open(os.path.join(broken, "checkpoint.pt"), "wb") as f:
        f.write(b"not a checkpoint")
    failed = run_sweep(path, out=out, workers=0, progress=False)
    status = {r["name"]: r for r in failed["runs"]}[runs[1].name]
    assert status["status"] == "failed" and status["error"]
    assert "Traceback" in open(os.path.join(broken, ERROR)).read()
    assert "failed" in capsys.readouterr().out
    assert [r.status for r in find_runs(out)][1] == "failed"
    os.remove(os.path.join(broken, "checkpoint.pt"))
    fixed = run_sweep(path, out=out, workers=0, progress=False)
    assert all(r["status"] == "done" for r in fixed["runs"])
    assert not os.path.exists(os.path.join(broken, ERROR))

    # evaluation on several agent counts: cached, then in the summary
    counts = evaluate_sweep(out, [2, 4], progress=False)
    assert counts == {"computed": 4, "cached": 4, "unfinished": 0}  # n2 came from the sweep's [evaluate]
    assert evaluate_sweep(out, [2, 4], progress=False)["computed"] == 0
    csv_path = write_summary(out)
    rows, columns = summary_rows(out)
    assert len(rows) == 4
    for col in (
        "run",
        "seed",
        "policy.num_hops",
        "run_dir",
        "eval_final_reward",
        "eval_n4_final_mean_pairwise_distance",
        "eval_n2_mean_return",
    ):
        assert col in columns, col
    header = open(csv_path).readline().strip().split(",")
    assert header == columns
    # aggregate.csv: one row per grid point over its 2 seeds, IQM within its bootstrap interval
    with open(os.path.join(out, "aggregate.csv")) as f:
        aggregate = list(csv.DictReader(f))
    assert [(a["policy.num_hops"], a["runs"], a["seeds"]) for a in aggregate] == [("1", "2", "0 1"), ("2", "2", "0 1")]
    for a in aggregate:
        for col in ("eval_random_solved_rate", "eval_n4_random_mean_return", "eval_final_mean_pairwise_distance"):
            low, iqm, high = (float(a[f"{col}_{s}"]) for s in ("low", "iqm", "high"))
            assert low <= iqm <= high, col
        per_seed = [float(r["eval_mean_return"]) for r in rows if str(r["policy.num_hops"]) == a["policy.num_hops"]]
        assert float(a["eval_mean_return_iqm"]) == pytest.approx(sum(per_seed) / 2)  # IQM of 2 = mean

    # plots: IQM and bootstrap interval per group, and example episodes
    import numpy as np

    from ppo.sweeps import aggregate_curves, plot_episodes, plot_sweep

    png = plot_sweep(out, y="eval_final_reward", group_by=["hops", "seed"], filters={"policy.num_hops": [1, 2]})
    assert os.path.getsize(png) > 1000 and png.endswith(".png")
    # --panel-by: one panel per hops value, each with the seed curves of that value's runs only
    import ppo.sweeps.plots as sweep_plots

    drawn, draw = [], sweep_plots._draw_groups
    sweep_plots._draw_groups = lambda ax, members, curves, key, shown: (
        drawn.append((sorted(r.params["policy.num_hops"] for r in members), key)),
        draw(ax, members, curves, key, shown),
    )
    try:
        png = plot_sweep(out, y="eval_final_reward", group_by=["seed"], panel_by="hops")
    finally:
        sweep_plots._draw_groups = draw
    assert os.path.getsize(png) > 1000 and "per-hops" in png
    assert drawn == [([1, 1], "seed"), ([2, 2], "seed")]
    with pytest.raises(SpecError, match="exactly one --group-by"):
        plot_sweep(out, y="eval_final_reward", group_by=["seed", "hops"], panel_by="hops")
    with pytest.raises(SpecError, match="no_such_metric"):
        plot_sweep(out, y="no_such_metric", group_by=["hops"])
    with pytest.raises(SpecError, match="nokey"):
        plot_sweep(out, y="eval_final_reward", group_by=["nokey"])
    episodes = plot_episodes(out, [runs[0].name, runs[3].name[:20]], out=str(tmp_path / "ep.png"))
    assert os.path.getsize(episodes) > 1000
    xs, iqm, low, high, n = aggregate_curves(
        [(np.array([1.0, 2.0]), np.array([1.0, 3.0])), (np.array([1.0, 2.0]), np.array([3.0, 5.0]))]
    )
    assert xs.tolist() == [1.0, 2.0] and iqm.tolist() == [2.0, 4.0] and n.tolist() == [2, 2]
    # two runs: a bootstrap sample is (a, a), (a, b) or (b, b); the interval spans the two values
    assert low.tolist() == [1.0, 3.0] and high.tolist() == [3.0, 5.0]


def test_a_run_locked_by_a_live_process_is_left_alone(tmp_path):
    path = tiny_spec(tmp_path, seeds="[0]")
    plan = expand_spec(load_spec(path))[0]
    os.makedirs(plan.run_dir)
    lock = os.path.join(plan.run_dir, LOCK)
    assert acquire_lock(lock)  # "another sweep" (this process) trains it
    result = run_sweep(path, workers=0, progress=False)
    assert result["runs"][0]["status"] == "busy"
    assert not os.path.exists(os.path.join(plan.run_dir, DONE))
    release_lock(lock)
    assert run_sweep(path, workers=0, progress=False)["runs"][0]["status"] == "done"


# A stand-in for another sweep: holds RUN/lock as its own pid until GO exists, then finishes the
# run ("done": writes done.json), fails it ("fail": writes error.txt) or is killed by the test.
HOLDER = """
import json, os, socket, sys, time
run_dir, action = sys.argv[1], sys.argv[2]
lock = os.path.join(run_dir, "lock")
with open(lock + ".tmp", "w") as f:
    json.dump({"pid": os.getpid(), "host": socket.gethostname()}, f)
os.replace(lock + ".tmp", lock)
while not os.path.exists(os.path.join(run_dir, "GO")):
    time.sleep(0.02)
with open(os.path.join(run_dir, "sweep_run.json"), "w") as f:  # as a sweep writes it first
    json.dump({"name": os.path.basename(run_dir), "params": {"seed": 0}, "labels": {}}, f)
if action == "done":
    with open(os.path.join(run_dir, "done.json"), "w") as f:
        json.dump({"iteration": 2, "final": {}, "pid": os.getpid(), "host": socket.gethostname()}, f)
else:
    with open(os.path.join(run_dir, "error.txt"), "w") as f:
        f.write("Traceback ...\\nRuntimeError: broke over there\\n")
os.remove(lock)
"""


@pytest.mark.parametrize("holder_does", ["done", "fail", "killed"])
def test_a_run_held_by_another_process_is_waited_for(tmp_path, holder_does):
    path = tiny_spec(tmp_path, seeds="[0, 1]")
    plans = expand_spec(load_spec(path))
    held = plans[0]
    os.makedirs(held.run_dir)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, held.run_dir, holder_does])
    try:
        while not lock_holder_alive(os.path.join(held.run_dir, LOCK)):
            assert holder.poll() is None
        lines = []

        def echo(text):  # the sweep says it waits: let the holder finish (or kill it)
            lines.append(text)
            if text.startswith("waiting for 1 run"):
                if holder_does == "killed":
                    holder.kill()
                    holder.wait()
                else:
                    open(os.path.join(held.run_dir, "GO"), "w").close()

        result = run_sweep(path, workers=0, progress=False, echo=echo)
    finally:
        holder.kill()
        holder.wait()
    status = {r["name"]: r for r in result["runs"]}
    assert status[plans[1].name]["status"] == "done" and not status[plans[1].name]["skipped"]  # the free run
    mine = status[held.name]
    table = "\n".join(lines)
    if holder_does == "done":  # reported done, not trained here
        assert mine["status"] == "done" and mine["elsewhere"]
        assert not os.path.exists(os.path.join(held.run_dir, "checkpoint.pt"))
        row = next(line for line in table.splitlines() if line.startswith(held.name))
        assert "done (elsewhere)" in row and f"finished by pid {holder.pid}" in row
    elif holder_does == "fail":  # reported failed with the other process's error, not retried here
        assert mine["status"] == "failed" and "broke over there" in mine["error"]
        assert not os.path.exists(os.path.join(held.run_dir, "checkpoint.pt"))
    else:  # the holder died without finishing: trained here
        assert mine["status"] == "done" and mine["skipped"] is False and not mine.get("elsewhere")
        assert json.load(open(os.path.join(held.run_dir, DONE)))["pid"] == os.getpid()


def test_cli_commands(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    register_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["plot", "x", "--y", "m", "--group-by", "hops", "--filter", "hops=2"])
    assert callable(args.func)
    bad = write_spec(tmp_path, 'seeds = [0]\n[grid]\n"policy.num_hop" = [1]\n', "bad")
    assert main(["sweep", bad, "--workers", "0"]) == 1
    assert "policy.num_hop" in capsys.readouterr().err
    path = tiny_spec(tmp_path, seeds="[0]")
    out = str(tmp_path / "s")
    assert main(["sweep", path, "--out", out, "--workers", "0", "--no-progress"]) == 0
    assert main(["summarize", out, "--agents", "3"]) == 0
    assert "eval_n3_final_reward" in open(os.path.join(out, "summary.csv")).readline()
    assert main(["evaluate-sweep", out, "--agents", "3"]) == 0
    assert "evaluated 0 (cached 1" in capsys.readouterr().out
    assert main(["plot", out, "--y", "eval_final_reward", "--group-by", "seed", "--out", str(tmp_path / "p.png")]) == 0
    assert os.path.exists(tmp_path / "p.png")
    assert main(["plot", out, "--y", "eval_final_reward"]) == 1  # no --group-by


def test_config_hash_names_only_what_differs_from_the_defaults():
    from ppo.config import Config
    from ppo.sweeps import config_hash

    default = config_hash(Config())
    # An option spelled out at its default value does not change the name (nor would a new option
    # added later with a default that keeps the old behaviour).
    assert config_hash(Config.from_dict({"ppo": {"gamma": Config().ppo.gamma}})) == default
    assert config_hash(Config.from_dict({"ppo": {"gamma": 0.9}})) != default
    assert config_hash(Config.from_dict({"ppo": {"gamma": 0.9}})) == config_hash(
        Config.from_dict({"ppo": {"gamma": 0.9}})
    )
