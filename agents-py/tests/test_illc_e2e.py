import csv

import numpy as np
import pytest
import torch

from ecmsim_agents.demos import DemoDataset, goal_action
from ecmsim_agents.illc.cli import main
from ecmsim_agents.illc.evaluate import evaluate, expert_policy, net_policy, random_policy_factory
from ecmsim_agents.illc.presets import FLAT_NAMES, Config, field_paths, preset
from ecmsim_agents.illc.train import load_policy, make_net, train


@pytest.mark.parametrize("algo", ["illc", "bc", "gail", "closed-loop"])
def test_every_algorithm_trains_and_evaluates(client, tmp_path, algo):
    cfg = preset("tiny").updated({"algo": algo})
    train(cfg, client, tmp_path / algo)
    net, saved = load_policy(tmp_path / algo)
    assert saved.algo == algo
    r = evaluate(client, net_policy(net), split="test", episodes=2, num_envs=4, width=16, height=16)
    assert r["summary"]["scenes"] == 2
    assert all(m["episodes"] == 2 for m in r["per_scene"].values())
    if algo not in ("bc", "closed-loop"):
        rows = list(csv.DictReader(open(tmp_path / algo / "log.csv")))
        assert [int(x["iteration"]) for x in rows] == [1, 2]


def test_bc_term_during_ppo_is_logged(client, tmp_path):
    cfg = preset("tiny").updated({"adversarial.bc_coef": 1.0, "adversarial.iterations": 3})
    train(cfg, client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    # Value warm-up iterations leave the policy alone, so the term starts after them.
    assert [r["bc_mse"] for r in rows[: cfg.adversarial.value_warmup]] == [""] * cfg.adversarial.value_warmup
    assert all(0 <= float(r["bc_mse"]) < 1 for r in rows[cfg.adversarial.value_warmup :])
    # The paper's GAIL has no prior to keep: no BC term, whatever bc_coef says.
    train(cfg.updated({"algo": "gail"}), client, tmp_path / "gail")
    assert all(r["bc_mse"] == "" for r in csv.DictReader(open(tmp_path / "gail" / "log.csv")))


def test_tensorboard_scalars_beside_the_csv_logs(client, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = preset("tiny").updated({"adversarial.iterations": 3, "bc.epochs": 2})
    train(cfg, client, tmp_path / "run", logger="tensorboard")
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"bc/mse", "bc/nll", "adversarial/d_expert", "adversarial/d_policy", "adversarial/rollout_sr",
            "adversarial/approx_kl", "adversarial/value_loss", "adversarial/iteration_s"} <= tags  # fmt: skip
    assert [e.step for e in events.Scalars("bc/mse")] == [1, 2]
    d_expert = events.Scalars("adversarial/d_expert")
    assert [e.step for e in d_expert] == [1, 2, 3]
    # The same numbers as the CSV log, which stays.
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    assert [float(r["d_expert"]) for r in rows] == pytest.approx([e.value for e in d_expert])
    assert all(e.value > 0 for e in events.Scalars("adversarial/iteration_s"))
    with pytest.raises(ValueError, match="logger 'wandb'"):
        train(cfg, client, tmp_path / "bad", logger="wandb")


def test_validation_reads_the_val_split_and_keeps_the_best(client, tmp_path):
    # The position-aware encoder, the goal head, the adversarial levers and validation together.
    cfg = preset("tiny").updated(
        {
            "adversarial.iterations": 4,
            "val.episodes": 2,
            "val.every": 2,
            "net.pool": "spatial",
            "net.coord_conv": True,
            "bc.goal_coef": 1.0,
            "bc.weight_decay": 0.01,
            "adversarial.disc_gp": 1.0,
            "ppo.target_kl": 0.01,
            "adversarial.bc_coef": 1.0,
        }
    )
    run = tmp_path / "run"
    lines: list[str] = []
    train(cfg, client, run, log=lines.append)
    val = client.info()["splits"]["val"]
    assert f"validation: the 'val' split, {len(val)} scenes × 2 episodes" in "\n".join(lines)
    # Every training scene is trained on: none is held out.
    demos = DemoDataset.from_server(client, split="train", rate=cfg.bc.spta_rate, width=16, height=16)
    assert f"{len(demos)} demonstration transitions from {len(demos.scenes)} scenes" in "\n".join(lines)
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert [r["val_sr"] != "" for r in rows] == [False, True, False, True]
    assert all(float(r["grad_penalty"]) >= 0 for r in rows)
    assert all(1 <= int(r["ppo_epochs_run"]) <= cfg.ppo.epochs for r in rows)
    bc = list(csv.DictReader(open(run / "bc_log.csv")))
    assert all("val" in r and float(r["goal"]) > 0 for r in bc)
    # The last BC epoch is kept beside the validated one, loadable as a policy of its own.
    last, last_cfg = load_policy(run, "prior_last.pt")
    assert last_cfg.algo == "bc"
    assert set(last.state_dict()) == set(load_policy(run, "prior.pt")[0].state_dict())
    best = torch.load(run / "best.pt", weights_only=False)
    net, _ = load_policy(run)
    # The kept policy is the best validated one (the prior, iteration 0, unless an iterate beat it).
    assert all(torch.equal(net.state_dict()[k], v) for k, v in best["net"].items())
    assert best["iteration"] in (0, 2, 4)
    # The last iterate beside the kept one (the checkpoint's weights).
    last = torch.load(run / "policy_last.pt", weights_only=False)
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=False)
    assert last["iteration"] == checkpoint["iteration"] == 4
    assert all(torch.equal(checkpoint["net"][k], v) for k, v in last["net"].items())
    # Choices never read a test split, and a scene set without `val` says how to get one.
    with pytest.raises(ValueError, match="never a training or test split"):
        train(cfg.updated({"val.split": "test"}), client, tmp_path / "bad")
    with pytest.raises(ValueError, match=r"no 'nosuch' split .*--val 20"):
        train(cfg.updated({"val.split": "nosuch"}), client, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_closed_loop_adds_expert_labelled_states_each_round(client, tmp_path):
    # No validation, so the last round is kept (with it, a tie keeps the prior).
    cfg = preset("tiny").updated(
        {
            "algo": "closed-loop",
            "rounds.count": 2,
            "val.split": "",
            "bc.goal_coef": 1.0,
            "rounds.snapshots": [1],
            "rounds.offline_spta": 0,
        }
    )
    run = tmp_path / "run"
    lines: list[str] = []
    train(cfg, client, run, log=lines.append)
    rows = list(csv.DictReader(open(run / "rounds_log.csv")))
    per_round = cfg.rollout.num_envs * cfg.rollout.steps
    assert [int(r["states"]) for r in rows] == [per_round, 2 * per_round]
    assert all(float(r["expert_gap"]) >= 0 for r in rows)
    # The prior learns from the expert's paths alone (closed_loop_offline_spta=0), and is saved as
    # the BC run on that data.
    paths_only = len(DemoDataset.from_server(client, split="train", rate=0, width=16, height=16))
    assert f"{paths_only} demonstration transitions from" in "\n".join(lines)
    prior, prior_cfg = load_policy(run, "prior.pt")
    net, saved = load_policy(run)
    assert (prior_cfg.algo, prior_cfg.demo_spta_rate, saved.algo) == ("bc", 0, "closed-loop")
    # Round 1's weights, kept beside: neither the prior nor the last round's.
    first, _ = load_policy(run, "policy_round1.pt")
    for other in (prior, net):
        assert any(not torch.equal(v, other.state_dict()[k]) for k, v in first.state_dict().items())
    # A finished run resumes to nothing more: no phase runs twice.
    train(cfg, client, run)
    assert len(list(csv.DictReader(open(run / "rounds_log.csv")))) == 2


def test_closed_loop_can_keep_the_mean_of_the_last_rounds(client, tmp_path):
    # Rounds 1 and 2 of the same prior: the average is their mean, tracked beside rounds whose
    # rollouts it never touches (the run without it ends at the same round 2). The rounds are not
    # validated one by one then; the mean is, once.
    base = preset("tiny").updated({"val.split": "", "algo": "closed-loop"})
    train(base.updated({"algo": "bc"}), client, tmp_path / "bc")
    prior = str(tmp_path / "bc" / "prior.pt")
    train(base.updated({"rounds.count": 1, "prior": prior}), client, tmp_path / "one")
    train(base.updated({"rounds.count": 2, "prior": prior}), client, tmp_path / "two")
    lines: list[str] = []
    validated = base.updated(
        {"val.split": "val", "val.episodes": 1, "rounds.count": 2, "rounds.average_last": 5, "prior": prior}
    )
    train(validated, client, tmp_path / "swa", log=lines.append)
    one, two = (load_policy(tmp_path / d)[0].state_dict() for d in ("one", "two"))
    swa, _ = load_policy(tmp_path / "swa")
    for k, v in swa.state_dict().items():
        torch.testing.assert_close(v, (one[k] + two[k]) / 2)
    assert any(not torch.equal(v, two[k]) for k, v in swa.state_dict().items())
    assert "keeping the mean of rounds 1–2 (validation SR" in "\n".join(lines)
    rows = list(csv.DictReader(open(tmp_path / "swa" / "rounds_log.csv")))
    assert [r["round"] for r in rows] == ["1", "2", "mean"] and [r["val"] != "" for r in rows] == [False, False, True]
    # A snapshot under the average is what a run of that many rounds keeps: three rounds with the
    # mean of the last two give round 2's snapshot equal, to the bit, to a two-round run's mean.
    window = {"rounds.average_last": 2, "prior": prior}
    train(base.updated({**window, "rounds.count": 2}), client, tmp_path / "mean2")
    train(base.updated({**window, "rounds.count": 3, "rounds.snapshots": [1, 2]}), client, tmp_path / "mean3")
    mean2 = load_policy(tmp_path / "mean2")[0].state_dict()
    for r, want in ((1, one), (2, mean2)):
        got = load_policy(tmp_path / "mean3", f"policy_round{r}.pt")[0].state_dict()
        assert all(torch.equal(v, want[k]) for k, v in got.items()), r


def test_dagger_goal_labels_match_the_demonstrations(client):
    """The goal a DAgger state is labelled with (``demos.goal_pose``: the expert path's last pose)
    reproduces the expert demonstration's own goal labels, and those of the SPTA paths, which end
    within 0.1 action units (0.15 mm, 0.3°) of it."""
    d = DemoDataset.from_server(client, split="train", rate=2, width=16, height=16)
    page = client.demos(split="train", rate=2, start=0, count=6)
    assert {demo["path"] for demo in page["demos"]} == {0, 1, 2}
    for demo in page["demos"]:
        poses = np.asarray(demo["poses"])
        goal = d.goal_pose[demo["scene"]]
        relabelled = np.stack([goal_action(np.stack([p, goal]))[0] for p in poses[:-1]])
        atol = 1e-4 if demo["path"] == 0 else 0.1
        np.testing.assert_allclose(relabelled, goal_action(poses)[:-1], atol=atol)


def test_bc_can_keep_its_last_epoch(client, tmp_path):
    cfg = preset("tiny").updated({"algo": "bc", "bc.epochs": 2, "val.episodes": 1, "bc.select": "last"})
    train(cfg, client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "bc_log.csv")))
    assert len(rows) == 2 and all(r.get("val", "") == "" for r in rows), "no validation picks the epoch"
    with pytest.raises(ValueError, match="bc.select=.best."):
        train(cfg.updated({"bc.select": "best"}), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="eval.mirror_average=.all."):
        train(cfg.updated({"eval.mirror_average": "all"}), client, tmp_path / "bad")
    # Removed methods name what replaced them; unknown ones name the current ones.
    with pytest.raises(ValueError, match="algo='dagger' was removed: use closed-loop"):
        train(cfg.updated({"algo": "dagger"}), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="expected one of bc, gail, illc, closed-loop"):
        train(cfg.updated({"algo": "sac"}), client, tmp_path / "bad")
    # Closed-loop settings that could only fail after BC are refused before it.
    with pytest.raises(ValueError, match=r"rounds \[3\] are not among this run's 1..2"):
        train(
            cfg.updated({"algo": "closed-loop", "rounds.count": 2, "rounds.snapshots": [1, 3]}),
            client,
            tmp_path / "bad",
        )
    with pytest.raises(ValueError, match="rounds.average_last=-1"):
        train(cfg.updated({"algo": "closed-loop", "rounds.average_last": -1}), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="rounds.offline_spta=-2"):
        train(cfg.updated({"rounds.offline_spta": -2}), client, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_a_run_of_an_older_version_is_refused_not_misread(tmp_path):
    run = tmp_path / "old"
    run.mkdir()
    cfg = preset("tiny").to_dict() | {"bc_dart_rollouts": 64, "fovea": False}
    torch.save({"config": cfg, "net": {}}, run / "policy.pt")
    with pytest.raises(ValueError, match=r"options this version removed \(bc_dart_rollouts, fovea; tag rejected-opt"):
        load_policy(run)
    with pytest.raises(ValueError, match="algo=dagger"):
        Config.from_dict(preset("tiny").to_dict() | {"algo": "dagger"})
    # Fields added since take their defaults.
    older = preset("tiny").to_dict()
    del older["val"]["split"]
    assert Config.from_dict(older).val.split == "val"
    # A flat config of the versions before the sections loads as the same config.
    flat_name = {path: flat for flat, path in FLAT_NAMES.items()}
    flat = {flat_name.get(p, p): preset("cpu").get(p) for p in field_paths()}
    assert "bc_epochs" in flat and Config.from_dict(flat) == preset("cpu")
    torch.save({"config": flat, "net": make_net(preset("cpu")).state_dict()}, run / "policy.pt")
    assert load_policy(run)[1] == preset("cpu")
    # A field nobody knows is refused, not dropped.
    with pytest.raises(ValueError, match="unknown config fields bc.nosuch"):
        Config.from_dict(preset("tiny").to_dict() | {"bc": {"nosuch": 1}})


def test_baselines_and_policy_independent_starts(client):
    expert = evaluate(client, expert_policy, split="test", episodes=4, num_envs=4, width=16, height=16)
    assert expert["summary"]["success_rate"]["mean"] == 100.0
    rand = evaluate(client, random_policy_factory(0), split="test", episodes=4, num_envs=4, width=16, height=16)
    assert rand["summary"]["success_rate"]["mean"] < 50.0


def test_interrupted_runs_resume(client, tmp_path):
    cfg = preset("tiny").updated({"adversarial.iterations": 1})
    train(cfg, client, tmp_path / "run")
    train(cfg.updated({"adversarial.iterations": 3}), client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    assert [int(x["iteration"]) for x in rows] == [1, 2, 3]
    # Killed after BC, before the first adversarial iteration: the checkpoint holds the prior
    # alone, and the run resumes from it.
    early = tmp_path / "early"
    train(cfg.updated({"algo": "bc"}), client, early)
    prior = torch.load(early / "prior.pt", weights_only=False)
    torch.save({"phase": "adversarial", "net": prior["net"], "iteration": 0}, early / "checkpoint.pt")
    train(cfg, client, early)
    assert [int(x["iteration"]) for x in csv.DictReader(open(early / "log.csv"))] == [1]
    # A checkpoint of a phase that no longer exists is refused, not resumed into the wrong one.
    torch.save({"phase": "closed_loop", "net": prior["net"], "iteration": 0}, early / "checkpoint.pt")
    with pytest.raises(ValueError, match="phase 'closed_loop' of an older version"):
        train(cfg, client, early)


def test_a_run_resumed_after_bc_repeats_the_uninterrupted_run(client, tmp_path, monkeypatch):
    # Closed-loop's rounds draw from torch's random state (shuffles, augmentation): a run killed
    # after BC and resumed must draw what the uninterrupted run drew, or no resumed run repeats.
    from ecmsim_agents.illc import train as train_mod

    cfg = preset("tiny").updated({"algo": "closed-loop"})
    train(cfg, client, tmp_path / "whole")

    def killed(run):
        raise KeyboardInterrupt

    monkeypatch.setitem(train_mod.PHASE_STEPS, "rounds", killed)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, client, tmp_path / "resumed")
    assert torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)["phase"] == "rounds"
    monkeypatch.undo()
    torch.manual_seed(12345)  # whatever the process drew in between
    train(cfg, client, tmp_path / "resumed")
    assert (tmp_path / "resumed" / "rounds_log.csv").read_text() == (tmp_path / "whole" / "rounds_log.csv").read_text()
    whole = torch.load(tmp_path / "whole" / "policy.pt", weights_only=False)["net"]
    resumed = torch.load(tmp_path / "resumed" / "policy.pt", weights_only=False)["net"]
    assert all(torch.equal(v, whole[k]) for k, v in resumed.items())


def test_a_run_starts_from_another_runs_prior(client, tmp_path):
    cfg = preset("tiny").updated({"adversarial.iterations": 1})
    bc = train(cfg.updated({"algo": "bc"}), client, tmp_path / "bc").parent
    prior = torch.load(bc / "prior.pt", weights_only=False)
    # ILLC from the BC baseline's prior: no BC here, the prior is the run's own prior.pt.
    run = tmp_path / "illc"
    train(cfg.updated({"algo": "illc", "prior": str(bc / "prior.pt")}), client, run)
    assert not (run / "bc_log.csv").exists() and len(list(csv.DictReader(open(run / "log.csv")))) == 1
    mine = torch.load(run / "prior.pt", weights_only=False)
    assert mine["config"] == prior["config"]
    assert all(torch.equal(v, prior["net"][k]) for k, v in mine["net"].items())
    # A prior of another shape is refused before anything runs; BC and GAIL take none.
    with pytest.raises(ValueError, match=r"does not fit this run: its net.width=\d+ \(this run: 24\)"):
        train(cfg.updated({"prior": str(bc / "prior.pt"), "net.width": 24}), client, tmp_path / "w")
    with pytest.raises(ValueError, match="with algo=bc"):
        train(cfg.updated({"algo": "bc", "prior": str(bc / "prior.pt")}), client, tmp_path / "b")
    with pytest.raises(ValueError, match="GAIL starts from random weights"):
        train(cfg.updated({"algo": "gail", "prior": str(bc / "prior.pt")}), client, tmp_path / "g")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a saved prior"):
        train(cfg.updated({"prior": str(tmp_path / "junk.pt")}), client, tmp_path / "j")
    assert not (tmp_path / "w" / "checkpoint.pt").exists()


def test_init_seed_moves_the_initialization_not_the_data(client, tmp_path):
    cfg = preset("tiny").updated({"algo": "bc", "seed": 3, "val.episodes": 1})

    def prior(**kw):
        run = train(cfg.updated(kw), client, tmp_path / f"run{len(list(tmp_path.iterdir()))}").parent
        return torch.load(run / "prior.pt", weights_only=False)["net"]

    same, default, other = prior(init_seed=3), prior(), prior(init_seed=4)
    assert all(torch.equal(v, default[k]) for k, v in same.items())
    assert not all(torch.equal(v, default[k]) for k, v in other.items())


def test_cli_train_and_eval(server, tmp_path, capsys):
    assert main(["train", "--preset", "tiny", "--server", server.endpoint, "--out", str(tmp_path / "r"), "--eval"]) == 0
    assert "| illc |" in capsys.readouterr().out
    assert (tmp_path / "r" / "eval-test" / "eval.md").exists()
    assert main(["eval", "--run", str(tmp_path / "r"), "--episodes", "2", "--server", server.endpoint]) == 0
    out = capsys.readouterr().out
    assert "success_rate" in out and (tmp_path / "r" / "eval-test-prior" / "eval.json").exists()
    # --out puts a run's evaluations elsewhere (another scene set's server, say), the run untouched.
    before = sorted(p.name for p in (tmp_path / "r").iterdir())
    other = tmp_path / "elsewhere"
    assert main(["eval", "--run", str(tmp_path / "r"), "--episodes", "2", "--server", server.endpoint,
                 "--out", str(other)]) == 0  # fmt: skip
    assert (other / "eval-test" / "eval.json").exists() and (other / "eval-test-prior" / "eval.json").exists()
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == before
    # --weights evaluates another of the run's weights (alone: the prior's evaluation is for policy.pt).
    assert main(["eval", "--run", str(tmp_path / "r"), "--episodes", "2", "--server", server.endpoint,
                 "--weights", "policy_last.pt", "--out", str(tmp_path / "last")]) == 0  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "last").iterdir()) == ["eval-test-policy_last"]
    assert main(["eval", "--run", str(tmp_path / "r"), "--episodes", "2", "--server", server.endpoint,
                 "--no-prior", "--out", str(tmp_path / "alone")]) == 0  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "alone").iterdir()) == ["eval-test"]
    # --mirror-average: the run's weights acting on both views, each in a folder of its own; the
    # run's own setting changes nothing.
    mirror = ["eval", "--run", str(tmp_path / "r"), "--episodes", "2", "--server", server.endpoint, "--mirror-average"]
    assert main([*mirror, "on", "--out", str(tmp_path / "mirror")]) == 0
    assert sorted(p.name for p in (tmp_path / "mirror").iterdir()) == ["eval-test-mirror", "eval-test-prior-mirror"]
    assert main([*mirror, "off", "--out", str(tmp_path / "own")]) == 0
    assert sorted(p.name for p in (tmp_path / "own").iterdir()) == ["eval-test", "eval-test-prior"]
    assert main(["eval", "--run", str(tmp_path / "r"), "--weights", "nope.pt", "--server", server.endpoint]) == 1
    assert "holds no nope.pt" in capsys.readouterr().err


def test_plots(server, tmp_path):
    run = tmp_path / "r"
    assert main(["train", "--preset", "tiny", "--server", server.endpoint, "--out", str(run)]) == 0
    assert main(["plots", "--run", str(run), "--server", server.endpoint]) == 0
    for name in ["learning_curves", "trajectories", "frame_strips", "value_frames", "tsne"]:
        png = run / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_experiment_compare_writes_table_two(server, tmp_path):
    out = tmp_path / "exp"
    assert main(["experiment", "compare", "--preset", "tiny", "--episodes", "2", "--server", server.endpoint,
                 "--out", str(out)]) == 0  # fmt: skip
    table = (out / "table.md").read_text().splitlines()
    names = [row.split("|")[1].strip() for row in table[2:]]
    assert names == ["Expert", "Random", "BC", "GAIL", "ILLC", "Closed-loop SPTA (ours)"]
