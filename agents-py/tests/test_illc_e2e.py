import csv
import re
from dataclasses import replace

import numpy as np
import pytest
import torch

from ecmsim_agents.demos import DemoDataset, goal_action
from ecmsim_agents.illc import train as train_module
from ecmsim_agents.illc.cli import main
from ecmsim_agents.illc.dagger import collect_size, dart_rollouts, dart_state_count
from ecmsim_agents.illc.evaluate import evaluate, expert_policy, net_policy, random_policy_factory
from ecmsim_agents.illc.presets import preset
from ecmsim_agents.illc.train import load_policy, train, validation_split


@pytest.mark.parametrize("algo", ["illc", "bc", "gail", "ppo", "dagger"])
def test_every_algorithm_trains_and_evaluates(client, tmp_path, algo):
    cfg = replace(preset("tiny"), algo=algo)
    train(cfg, client, tmp_path / algo)
    net, saved = load_policy(tmp_path / algo)
    assert saved.algo == algo
    r = evaluate(client, net_policy(net), split="test", episodes=2, num_envs=4, width=16, height=16)
    assert r["summary"]["scenes"] == 2
    assert all(m["episodes"] == 2 for m in r["per_scene"].values())
    if algo not in ("bc", "dagger"):
        rows = list(csv.DictReader(open(tmp_path / algo / "log.csv")))
        assert [int(x["iteration"]) for x in rows] == [1, 2]


def test_a_foveated_run_trains_and_evaluates(client, tmp_path):
    # Rendered at 32×32: the encoder sees the whole view at 16×16 and its centre 16×16, through a
    # conv stack each, in BC, the adversarial phase (spatial keypoints, as the cpu preset) and
    # evaluation.
    cfg = replace(preset("tiny"), width=32, height=32, fovea=True, pool="spatial", bc_goal_coef=1.0)
    train(cfg, client, tmp_path / "fovea")
    net, saved = load_policy(tmp_path / "fovea")
    assert saved.fovea and net.encoder.fovea_conv is not None
    r = evaluate(client, net_policy(net), split="test", episodes=2, num_envs=4, width=32, height=32)
    assert all(m["episodes"] == 2 for m in r["per_scene"].values())
    assert [int(x["iteration"]) for x in csv.DictReader(open(tmp_path / "fovea" / "log.csv"))] == [1, 2]


def test_bc_term_during_ppo_is_logged(client, tmp_path):
    cfg = replace(preset("tiny"), bc_coef=1.0, iterations=3)
    train(cfg, client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    # Value warm-up iterations leave the policy alone, so the term starts after them.
    assert [r["bc_mse"] for r in rows[: cfg.value_warmup]] == [""] * cfg.value_warmup
    assert all(0 <= float(r["bc_mse"]) < 1 for r in rows[cfg.value_warmup :])


def test_tensorboard_scalars_beside_the_csv_logs(client, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = replace(preset("tiny"), iterations=3, bc_epochs=2, ppo_freeze="conv")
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


def test_validation_holds_out_scenes_and_keeps_the_best(client, tmp_path):
    # The position-aware encoder, the goal head, the adversarial levers and validation together.
    cfg = replace(
        preset("tiny"), iterations=4, val_scenes=1, val_episodes=2, val_every=2, pool="spatial", coord_conv=True,
        bc_goal_coef=1.0, bc_weight_decay=0.01, disc_gp=1.0, target_kl=0.01, bc_coef=1.0, phase_snapshots=[2],
    )  # fmt: skip
    run = tmp_path / "run"
    train(cfg, client, run)
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert [r["val_sr"] != "" for r in rows] == [False, True, False, True]
    assert all(float(r["grad_penalty"]) >= 0 for r in rows)
    assert all(1 <= int(r["ppo_epochs_run"]) <= cfg.ppo_epochs for r in rows)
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
    # What a 2-iteration phase would have kept: the better validated of the prior and iteration 2.
    snap, snap_cfg = load_policy(run, "policy_iter2.pt")
    kept_at_2 = torch.load(run / "policy_iter2.pt", weights_only=False)["iteration"]
    assert kept_at_2 in (0, 2) and snap_cfg.algo == "illc"
    if best["iteration"] <= 2:
        assert all(torch.equal(snap.state_dict()[k], v) for k, v in best["net"].items())
    # The last iterate beside the kept one (the checkpoint's weights), and a run that keeps it.
    last = torch.load(run / "policy_last.pt", weights_only=False)
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=False)
    assert last["iteration"] == checkpoint["iteration"] == 4
    assert all(torch.equal(checkpoint["net"][k], v) for k, v in last["net"].items())
    train(replace(cfg, phase_keep="last", phase_snapshots=[]), client, tmp_path / "last")
    kept = torch.load(tmp_path / "last" / "policy.pt", weights_only=False)["net"]
    last = torch.load(tmp_path / "last" / "policy_last.pt", weights_only=False)["net"]
    assert all(torch.equal(last[k], v) for k, v in kept.items())


def test_the_bc_term_can_hold_the_policy_on_its_own_rollout_states(client, tmp_path):
    # DAgger inside PPO: each rollout's states, labelled by the served expert, join the BC term
    # (and the discriminator sees the expert's own paths alone, not the SPTA paths).
    cfg = replace(
        preset("tiny"), bc_coef=1.0, iterations=3, bc_rollout_labels=True, bc_rollout_capacity=40,
        disc_expert="paths",
    )  # fmt: skip
    train(cfg, client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    per_iteration = cfg.num_envs * cfg.rollout_steps
    assert [int(r["labelled_states"]) for r in rows] == [min(k * per_iteration, 40) for k in (1, 2, 3)]
    assert all(0 <= float(r["bc_rollout_mse"]) < 1 for r in rows[cfg.value_warmup :])
    with pytest.raises(ValueError, match="bc_coef"):
        train(replace(cfg, bc_coef=0.0), client, tmp_path / "no-term")


def test_rollout_labels_are_the_served_experts_actions(client):
    from ecmsim_agents.illc.dagger import expert_labelled
    from ecmsim_agents.illc.ppo import collector_policy
    from ecmsim_agents.illc.train import make_net
    from ecmsim_agents.torchrl_env import ECMSimTorchEnv

    cfg = preset("tiny")
    env = ECMSimTorchEnv(3, client=client, split="train", width=cfg.width, height=cfg.height, depth=True, seed=4)
    try:
        td = env.reset()
        out = expert_labelled(collector_policy(make_net(cfg)), env)(td)
        assert out["expert_action"].shape == (3, 6) and out["action"].shape == (3, 6)
        np.testing.assert_array_equal(out["expert_action"].numpy(), env.expert_actions().numpy().astype(np.float32))
        assert out["expert_action"].abs().sum() > 0
    finally:
        env.close()


def test_dagger_adds_expert_labelled_states_each_round(client, tmp_path):
    cfg = replace(
        preset("tiny"), algo="dagger", dagger_rounds=2, val_scenes=1, val_episodes=1, bc_goal_coef=1.0,
        bc_select="last",
    )  # fmt: skip
    run = tmp_path / "run"
    train(cfg, client, run)
    rows = list(csv.DictReader(open(run / "dagger_log.csv")))
    per_round = cfg.num_envs * cfg.rollout_steps
    assert [int(r["states"]) for r in rows] == [per_round, 2 * per_round]
    assert all(float(r["expert_gap"]) >= 0 and r["val"] != "" for r in rows)
    assert (run / "prior.pt").exists() and load_policy(run)[1].algo == "dagger"
    # The last round beside the validated one: refit, so not the prior.
    last, last_cfg = load_policy(run, "policy_last.pt")
    prior, _ = load_policy(run, "prior.pt")
    assert last_cfg.algo == "dagger"
    assert any(not torch.equal(v, prior.state_dict()[k]) for k, v in last.state_dict().items())


def test_closed_loop_rounds_refine_the_prior_before_the_adversarial_phase(client, server, tmp_path):
    # No validation, so the last round is kept (with it, a tie keeps the prior).
    # The cpu preset's choice: the rounds replace the offline SPTA paths (tiny has 1 per scene).
    cfg = replace(
        preset("tiny"), closed_loop_rounds=2, val_scenes=0, dagger_snapshots=[1], dagger_refit_samples=8,
        dagger_lr_schedule="cosine", closed_loop_offline_spta=0,
    )  # fmt: skip
    run = tmp_path / "run"
    lines: list[str] = []
    train(cfg, client, run, log=lines.append)
    rows = list(csv.DictReader(open(run / "closed_loop_log.csv")))
    per_round = cfg.num_envs * cfg.rollout_steps
    assert [int(r["states"]) for r in rows] == [per_round, 2 * per_round]
    paths_only = len(DemoDataset.from_server(client, split="train", rate=0, width=16, height=16))
    assert paths_only < len(DemoDataset.from_server(client, split="train", rate=1, width=16, height=16))
    assert f"{paths_only} demonstration transitions from" in "\n".join(lines)
    # prior.pt stays the BC prior, saved as the BC run on its data (the expert's paths alone);
    # closed_loop.pt is what the phase started from.
    prior, prior_cfg = load_policy(run, "prior.pt")
    refined, refined_cfg = load_policy(run, "closed_loop.pt")
    assert (prior_cfg.algo, refined_cfg.algo, prior_cfg.demo_spta_rate) == ("bc", "dagger", 0)
    assert any(not torch.equal(v, refined.state_dict()[k]) for k, v in prior.state_dict().items())
    # Round 1's weights, kept beside: neither the prior nor round 2's.
    first, first_cfg = load_policy(run, "closed_loop_round1.pt")
    assert first_cfg.algo == "dagger"
    for other in (prior, refined):
        assert any(not torch.equal(v, other.state_dict()[k]) for k, v in first.state_dict().items())
    assert [int(r["iteration"]) for r in csv.DictReader(open(run / "log.csv"))] == [1, 2]
    assert load_policy(run)[1].algo == "illc"
    # A finished run resumes to nothing more: no phase runs twice.
    train(cfg, client, run)
    assert len(list(csv.DictReader(open(run / "closed_loop_log.csv")))) == 2
    # `illc eval --run` evaluates the BC prior and the closed-loop prior beside the policy.
    assert (
        main(["eval", "--run", str(run), "--episodes", "1", "--server", server.endpoint, "--out", str(tmp_path / "e")])
        == 0
    )
    assert sorted(p.name for p in (tmp_path / "e").iterdir()) == [
        "eval-test",
        "eval-test-closed_loop",
        "eval-test-prior",
    ]
    # From scratch, GAIL stays the baseline it is: no prior, no closed-loop rounds.
    train(replace(cfg, algo="gail"), client, tmp_path / "gail")
    assert not (tmp_path / "gail" / "closed_loop.pt").exists()


def test_the_phase_takes_the_kept_rounds_validation(client, tmp_path, monkeypatch):
    # Validation is deterministic, so the phase starts from the score the rounds measured for the
    # weights they kept, under either rule, instead of validating the same weights again.
    calls: list[float] = []
    real = train_module.validation_sr
    monkeypatch.setattr(train_module, "validation_sr", lambda *a, **k: calls.append(real(*a, **k)) or calls[-1])
    for swa in (0, 2):
        calls.clear()
        lines: list[str] = []
        cfg = replace(
            preset("tiny"), closed_loop_rounds=2, dagger_swa_rounds=swa, val_scenes=1, val_episodes=2, iterations=1
        )
        train(cfg, client, tmp_path / f"swa{swa}", log=lines.append)
        text = "\n".join(lines)
        # BC's epoch, the prior, rounds 1 and 2, the mean (when averaging), the phase's iteration.
        assert len(calls) == 4 + (swa > 0) + 1, text
        kept = re.search(r"\[dagger\] keeping [^(]*\(validation SR ([\d.]+)%", text)
        phase = re.search(r"validation SR before the adversarial phase ([\d.]+)%", text)
        assert kept and phase and kept.group(1) == phase.group(1)


def test_closed_loop_rounds_are_the_dagger_runs_rounds(client, tmp_path):
    # From the same prior, ILLC's closed-loop phase and `--algo dagger` refine it to the same
    # weights: a DAgger run's policy stands for the phase (docs/results.md, session 13).
    base = replace(preset("tiny"), val_scenes=0)
    train(replace(base, algo="bc"), client, tmp_path / "bc")
    prior = str(tmp_path / "bc" / "prior.pt")
    train(replace(base, algo="dagger", dagger_rounds=2, prior=prior), client, tmp_path / "dagger")
    train(replace(base, closed_loop_rounds=2, prior=prior, iterations=1), client, tmp_path / "illc")
    dagger, _ = load_policy(tmp_path / "dagger")
    refined, _ = load_policy(tmp_path / "illc", "closed_loop.pt")
    assert all(torch.equal(v, refined.state_dict()[k]) for k, v in dagger.state_dict().items())


def test_dagger_swa_keeps_the_mean_of_the_last_rounds(client, tmp_path):
    # Rounds 1 and 2 of the same prior: the average is their mean, tracked beside rounds whose
    # rollouts it never touches (the run without it ends at the same round 2).
    base = replace(preset("tiny"), val_scenes=0, algo="dagger")
    train(replace(base, algo="bc"), client, tmp_path / "bc")
    prior = str(tmp_path / "bc" / "prior.pt")
    train(replace(base, dagger_rounds=1, prior=prior), client, tmp_path / "one")
    train(replace(base, dagger_rounds=2, prior=prior), client, tmp_path / "two")
    lines: list[str] = []
    train(replace(base, dagger_rounds=2, dagger_swa_rounds=5, prior=prior), client, tmp_path / "swa", log=lines.append)
    one, two = (load_policy(tmp_path / d)[0].state_dict() for d in ("one", "two"))
    swa, swa_cfg = load_policy(tmp_path / "swa")
    best, best_cfg = load_policy(tmp_path / "swa", "policy_best.pt")
    assert (swa_cfg.dagger_swa_rounds, best_cfg.dagger_swa_rounds) == (5, 0)
    assert all(torch.equal(v, two[k]) for k, v in best.state_dict().items()), "without validation: the last round"
    for k, v in swa.state_dict().items():
        torch.testing.assert_close(v, (one[k] + two[k]) / 2)
    assert any(not torch.equal(v, two[k]) for k, v in swa.state_dict().items())
    assert "keeping the mean of rounds 1–2" in "\n".join(lines)


def test_dart_states_are_the_noisy_experts_and_feed_bc_alone(client, tmp_path):
    # Noise 0: the expert acts as labelled; noise 0.5: acted − label is the clipped noise, and the
    # same seed gives the same states.
    cfg = replace(preset("tiny"), bc_dart_rollouts=2, bc_dart_noise=0.0)
    scenes = client.info()["splits"]["train"]
    goal_pose = DemoDataset.from_server(client, split="train", rate=0, width=16, height=16).goal_pose

    def dart_states(cfg):
        rollouts = list(dart_rollouts(client, cfg, scenes, goal_pose))
        assert len(rollouts) == cfg.bc_dart_rollouts
        return {
            k: np.concatenate([r[k] for r in rollouts]) for k in ("rgb", "depth", "action", "policy_action", "goal")
        } | {"scene": [s for r in rollouts for s in r["scene"]]}

    clean = dart_states(cfg)
    n = dart_state_count(cfg)
    assert n == 2 * cfg.num_envs * cfg.rollout_steps
    assert clean["rgb"].shape[0] == clean["depth"].shape[0] == clean["goal"].shape[0] == len(clean["scene"]) == n
    np.testing.assert_allclose(clean["policy_action"], np.clip(clean["action"], -1, 1), atol=1e-6)
    noisy = dart_states(replace(cfg, bc_dart_noise=0.5))
    diff = noisy["policy_action"] - noisy["action"]
    assert 0.3 < np.abs(diff).mean() < 0.5 and np.abs(noisy["policy_action"]).max() <= 1.0
    again = dart_states(replace(cfg, bc_dart_noise=0.5))
    assert np.array_equal(again["rgb"], noisy["rgb"]) and np.array_equal(again["action"], noisy["action"])
    # In a BC run: the log counts them; the rounds' data (here DAgger alone) does not hold them.
    lines: list[str] = []
    run = replace(preset("tiny"), algo="dagger", dagger_rounds=1, val_scenes=0, bc_dart_rollouts=2)
    train(run, client, tmp_path / "dart", log=lines.append)
    text = "\n".join(lines)
    assert f"DART: {n} states of the expert acting with noise 0.5" in text
    assert f"[dagger 1/1] {collect_size(cfg)} expert-labelled states" in text
    with pytest.raises(ValueError, match="bc_dart_noise=nan"):
        train(replace(run, bc_dart_noise=float("nan")), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="bc_dart_rollouts=-1"):
        train(replace(run, bc_dart_rollouts=-1), client, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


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
    cfg = replace(preset("tiny"), algo="bc", bc_epochs=2, val_scenes=1, val_episodes=1, bc_select="last")
    train(cfg, client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "bc_log.csv")))
    assert len(rows) == 2 and all(r.get("val", "") == "" for r in rows), "no validation picks the epoch"
    with pytest.raises(ValueError, match="bc_select"):
        train(replace(cfg, bc_select="best"), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="phase_keep='best'"):
        train(replace(cfg, algo="illc", phase_keep="best"), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="disc_expert='spta'"):
        train(replace(cfg, algo="illc", disc_expert="spta"), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="mirror_average='yes'"):
        train(replace(cfg, mirror_average="yes"), client, tmp_path / "bad")
    # DAgger settings that could only fail after BC are refused before it.
    with pytest.raises(ValueError, match=r"rounds \[3\] are not among this run's 1..2"):
        train(replace(cfg, algo="dagger", dagger_rounds=2, dagger_snapshots=[1, 3]), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="dagger_refit_samples=-1"):
        train(replace(cfg, algo="dagger", dagger_refit_samples=-1), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="dagger_lr_schedule='linear'"):
        train(replace(cfg, algo="dagger", dagger_lr_schedule="linear"), client, tmp_path / "bad")
    with pytest.raises(ValueError, match="dagger_swa_rounds=-1"):
        train(replace(cfg, algo="dagger", dagger_swa_rounds=-1), client, tmp_path / "bad")
    # A phase snapshot that no validation would make.
    with pytest.raises(ValueError, match=r"phase_snapshots=\[1\]: each must be a multiple of val_every=2"):
        train(replace(cfg, algo="illc", iterations=4, val_every=2, phase_snapshots=[1]), client, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_baselines_and_policy_independent_starts(client):
    expert = evaluate(client, expert_policy, split="test", episodes=4, num_envs=4, width=16, height=16)
    assert expert["summary"]["success_rate"]["mean"] == 100.0
    rand = evaluate(client, random_policy_factory(0), split="test", episodes=4, num_envs=4, width=16, height=16)
    assert rand["summary"]["success_rate"]["mean"] < 50.0


def test_interrupted_runs_resume(client, tmp_path):
    cfg = replace(preset("tiny"), iterations=1)
    train(cfg, client, tmp_path / "run")
    train(replace(cfg, iterations=3), client, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    assert [int(x["iteration"]) for x in rows] == [1, 2, 3]
    # Killed after BC, before the first adversarial iteration: the checkpoint holds the prior
    # alone, and the run resumes from it.
    early = tmp_path / "early"
    train(replace(cfg, algo="bc"), client, early)
    prior = torch.load(early / "prior.pt", weights_only=False)
    torch.save({"phase": "adversarial", "net": prior["net"], "iteration": 0}, early / "checkpoint.pt")
    train(cfg, client, early)
    assert [int(x["iteration"]) for x in csv.DictReader(open(early / "log.csv"))] == [1]


def test_a_run_starts_from_another_runs_prior(client, tmp_path):
    cfg = replace(preset("tiny"), iterations=1)
    bc = train(replace(cfg, algo="bc"), client, tmp_path / "bc").parent
    prior = torch.load(bc / "prior.pt", weights_only=False)
    # GAIL from the same prior: no BC here, the prior is the run's own prior.pt.
    run = tmp_path / "gail"
    train(replace(cfg, algo="gail", prior=str(bc / "prior.pt")), client, run)
    assert not (run / "bc_log.csv").exists() and len(list(csv.DictReader(open(run / "log.csv")))) == 1
    mine = torch.load(run / "prior.pt", weights_only=False)
    assert mine["config"] == prior["config"]
    assert all(torch.equal(v, prior["net"][k]) for k, v in mine["net"].items())
    # A prior of another shape, or of other held-out scenes, is refused before anything runs.
    with pytest.raises(ValueError, match=r"does not fit this run: its width=\d+ \(this run: 24\)"):
        train(replace(cfg, prior=str(bc / "prior.pt"), width=24), client, tmp_path / "w")
    with pytest.raises(ValueError, match="seed=0 \\(this run: 5\\)"):
        train(replace(cfg, prior=str(bc / "prior.pt"), seed=5, val_scenes=1), client, tmp_path / "s")
    with pytest.raises(ValueError, match="with algo=bc"):
        train(replace(cfg, algo="bc", prior=str(bc / "prior.pt")), client, tmp_path / "b")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a saved prior"):
        train(replace(cfg, prior=str(tmp_path / "junk.pt")), client, tmp_path / "j")
    assert not (tmp_path / "w" / "checkpoint.pt").exists()


def test_init_seed_moves_the_initialization_not_the_data(client, tmp_path):
    cfg = replace(preset("tiny"), algo="bc", seed=3, val_scenes=1, val_episodes=1)

    def prior(**kw):
        run = train(replace(cfg, **kw), client, tmp_path / f"run{len(list(tmp_path.iterdir()))}").parent
        return torch.load(run / "prior.pt", weights_only=False)["net"]

    same, default, other = prior(init_seed=3), prior(), prior(init_seed=4)
    assert all(torch.equal(v, default[k]) for k, v in same.items())
    assert not all(torch.equal(v, default[k]) for k, v in other.items())
    # The held-out scenes follow `seed` alone.
    scenes = [f"s{i}" for i in range(10)]
    assert validation_split(scenes, replace(cfg, init_seed=4)) == validation_split(scenes, cfg)
    # ... unless val_seed draws them.
    assert validation_split(scenes, replace(cfg, val_seed=3)) == validation_split(scenes, cfg)
    assert validation_split(scenes, replace(cfg, val_seed=4)) == validation_split(scenes, replace(cfg, seed=4))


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
    # The BC weight averages are written beside the prior, and --weights evaluates one of them
    # (alone: the prior's evaluation is for policy.pt).
    for which in ("ema", "swa"):
        net, cfg = load_policy(tmp_path / "r", f"prior_{which}.pt")
        assert cfg.algo == "bc" and set(net.state_dict()) == set(load_policy(tmp_path / "r")[0].state_dict())
    assert main(["eval", "--run", str(tmp_path / "r"), "--episodes", "2", "--server", server.endpoint,
                 "--weights", "prior_ema.pt", "--out", str(tmp_path / "avg")]) == 0  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "avg").iterdir()) == ["eval-test-prior_ema"]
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
    assert [row.split("|")[1].strip() for row in table[2:]] == ["Expert", "Random", "BC", "GAIL", "ILLC"]
