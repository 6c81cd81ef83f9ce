"""`illc ensemble`: other seeds of one method acting with the mean of their actions."""

import json

import pytest
import torch

from ecmsim_agents.illc.cli import main
from ecmsim_agents.illc.ensemble import EnsembleNet, write_ensemble
from ecmsim_agents.illc.evaluate import result_obs
from ecmsim_agents.illc.presets import preset
from ecmsim_agents.illc.train import load_policy, train


@pytest.fixture(scope="module")
def members(server, tmp_path_factory):
    """Two finished BC runs of the tiny preset, seeds 0 and 1, and one of another width."""
    from ecmsim_agents.client import Client

    root = tmp_path_factory.mktemp("members")
    cfg = preset("tiny").updated({"algo": "bc", "val.split": ""})
    with Client(server.endpoint, timeout=20.0) as client:
        for seed in (0, 1):
            train(cfg.updated({"seed": seed}), client, root / f"s{seed}")
        train(cfg.updated({"seed": 2, "net.width": 24}), client, root / "wide")
    return root


def test_the_ensemble_acts_with_the_mean_of_its_members_actions(client, members, tmp_path):
    runs = [members / "s0", members / "s1"]
    manifest = write_ensemble(runs, tmp_path / "ens")
    assert manifest["name"] == "bc ×2" and [m["seed"] for m in manifest["members"]] == [0, 1]
    assert json.loads((tmp_path / "ens" / "ensemble.json").read_text()) == manifest
    ens, cfg = load_policy(tmp_path / "ens")
    assert isinstance(ens, EnsembleNet) and cfg.algo == "bc"
    nets = [load_policy(r)[0] for r in runs]
    assert ens.mirror_average == nets[0].mirror_average
    with client.create_group(4, split="train", width=cfg.net.width, height=cfg.net.height, seed=3) as g:
        obs = result_obs(g.reset(), ens)
    a, *_ = ens.act(obs, deterministic=True)
    members_a = [n.act(obs, deterministic=True)[0] for n in nets]
    assert torch.allclose(a, torch.stack(members_a).mean(0), atol=1e-6)
    # Two members that act differently: the mean is neither of them.
    assert not torch.allclose(members_a[0], members_a[1])
    # Mirror averaging is switched for every member at once (`illc eval --mirror-average`).
    ens.mirror_average = False
    assert not any(m.mirror_average for m in ens.members)
    with pytest.raises(ValueError, match="deterministically only"):
        ens.act(obs, deterministic=False)


def test_illc_eval_evaluates_an_ensemble_under_its_name(server, members, tmp_path, capsys):
    ens = tmp_path / "ens"
    assert main(["ensemble", "--out", str(ens), str(members / "s0"), str(members / "s1")]) == 0
    assert main(["eval", "--run", str(ens), "--episodes", "2", "--server", server.endpoint]) == 0
    assert "| bc ×2 |" in capsys.readouterr().out
    result = json.loads((ens / "eval-test" / "eval.json").read_text())
    assert all(m["episodes"] == 2 for m in result["per_scene"].values())
    assert (ens / "eval-test" / "eval.md").read_text().startswith("# bc ×2 on the test split")
    assert main(["eval", "--run", str(ens), "--head", "goal", "--server", server.endpoint]) == 1
    assert "has no goal head (an ensemble): use --head action" in capsys.readouterr().err


def test_members_of_another_setting_or_the_same_seed_are_refused(members, tmp_path, capsys):
    out = tmp_path / "ens"
    cases = [
        ([members / "s0", members / "wide"], "is not another seed of .*net.width=16 against 24"),
        ([members / "s0", members / "s0"], r"repeat a seed \(\[0, 0\]\)"),
        ([members / "s0"], "at least 2 runs"),
        ([members / "s0", tmp_path / "nothing"], "holds no trained policy"),
    ]
    for runs, message in cases:
        with pytest.raises(ValueError, match=message):
            write_ensemble(runs, out)
        assert not out.exists()
    write_ensemble([members / "s0", members / "s1"], tmp_path / "first")
    with pytest.raises(ValueError, match="an ensemble itself"):
        write_ensemble([tmp_path / "first", members / "s0"], out)
    # The command says the same in one line, and writes nothing.
    assert main(["ensemble", "--out", str(out), str(members / "s0"), str(members / "s0")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("illc ensemble: the runs repeat a seed") and err.count("\n") == 1
    assert not out.exists()


def test_an_ensembles_folder_is_not_a_run_to_train_plot_or_start_from(client, server, members, tmp_path, capsys):
    ens = tmp_path / "ens"
    write_ensemble([members / "s0", members / "s1"], ens)
    before = (ens / "policy.pt").read_bytes()
    cfg = preset("tiny").updated({"algo": "bc", "val.split": ""})
    with pytest.raises(ValueError, match="an ensemble's folder"):
        train(cfg, client, ens)
    with pytest.raises(ValueError, match="an ensemble's weights"):
        train(cfg.updated({"algo": "illc", "prior": str(ens / "policy.pt")}), client, tmp_path / "illc")
    assert main(["plots", "--run", str(ens), "--server", server.endpoint]) == 1
    assert "is an ensemble" in capsys.readouterr().err
    assert (ens / "policy.pt").read_bytes() == before


def test_damaged_weights_are_one_line_naming_the_file(client, server, members, tmp_path, capsys):
    # A run whose policy.pt was cut short (a copy that stopped), or is another program's file.
    run = tmp_path / "cut"
    run.mkdir()
    whole = (members / "s0" / "policy.pt").read_bytes()
    (run / "policy.pt").write_bytes(whole[: len(whole) // 3])
    assert main(["eval", "--run", str(run), "--episodes", "1", "--server", server.endpoint]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"illc eval: {run / 'policy.pt'}: damaged, or not a file this learner wrote")
    assert err.count("\n") == 1 and "train the run again" in err
    torch.save({"phase": "bc"}, run / "policy.pt")
    assert main(["eval", "--run", str(run), "--episodes", "1", "--server", server.endpoint]) == 1
    assert "holds no trained network" in capsys.readouterr().err
    torch.save([1, 2], run / "policy.pt")
    assert main(["ensemble", "--out", str(tmp_path / "e"), str(members / "s0"), str(run)]) == 1
    assert "not a file this learner wrote (a list" in capsys.readouterr().err
    # A damaged checkpoint stops a resumed run with the same line, not a traceback.
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    (resumed / "checkpoint.pt").write_bytes(b"PK\x03\x04 cut")
    cfg = preset("tiny").updated({"algo": "bc", "val.split": ""})
    with pytest.raises(ValueError, match="checkpoint.pt: damaged"):
        train(cfg, client, resumed)
