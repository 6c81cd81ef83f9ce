import math

import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from ecmsim_agents.illc.adversarial import (
    AIRL,
    GAIL,
    Transitions,
    discriminator_loss,
    gradient_penalty,
)
from ecmsim_agents.illc.nets import ActorCritic
from ecmsim_agents.illc.ppo import gae


def obs(b=4, h=16, w=16, fill=0):
    return {"rgb": torch.full((b, h, w, 3), fill, dtype=torch.uint8), "depth": torch.full((b, h, w, 1), 50.0)}


def test_tanh_gaussian_log_prob_matches_torch():
    mu, log_std = torch.randn(5, 6), torch.randn(5, 6).clamp(-2, 0.5)
    u = mu + torch.exp(log_std) * torch.randn(5, 6)
    ours = ActorCritic.log_prob_u(mu, log_std, u)
    ref = TransformedDistribution(Normal(mu, torch.exp(log_std)), [TanhTransform()]).log_prob(torch.tanh(u)).sum(-1)
    assert torch.allclose(ours, ref, atol=1e-3)


def test_airl_logit_reward_and_terminal_masking():
    torch.manual_seed(0)
    airl = AIRL(use_depth=True, gamma=0.9, size=(16, 16))
    s, s2 = obs(fill=10), obs(fill=200)
    term = torch.tensor([0.0, 1.0, 0.0, 1.0])
    log_pi = torch.tensor([0.0, 0.0, -2.0, -2.0])
    rb, h, h2 = airl.r_b(s), airl.h(s), airl.h(s2)
    batch = Transitions(s, s2, term, log_pi, torch.zeros(4, 6))
    f = airl.f(batch)
    # f = r_b(s) + γ (1 − terminated) h(s') − h(s): the potential of s' is masked at true terminals.
    assert torch.allclose(f, rb + 0.9 * (1 - term) * h2 - h, atol=1e-6)
    assert torch.allclose(f[1], rb[1] - h[1], atol=1e-6)
    # D = σ(f − log π); the policy's reward is log D, never positive (docs/decisions.md).
    logits = airl.logits(batch)
    assert torch.allclose(logits, f - log_pi, atol=1e-6)
    d = torch.sigmoid(logits)
    reward = airl.reward(batch)
    assert torch.allclose(reward, torch.log(d), atol=1e-5) and (reward <= 0).all()
    # A less likely action under π (lower log π) raises D and the reward: the entropy term.
    assert logits[2] > logits[0] + 1.9 and reward[2] > reward[0]


def test_discriminator_loss_signs():
    # Expert labelled 1, policy 0: confident right answers cost little, wrong ones a lot.
    right = discriminator_loss(torch.tensor([5.0]), torch.tensor([-5.0]))
    wrong = discriminator_loss(torch.tensor([-5.0]), torch.tensor([5.0]))
    assert right < 0.02 < 9 < wrong
    g = GAIL(use_depth=True, size=(16, 16))
    s = obs()
    a = torch.zeros(4, 6)
    batch = Transitions(s, s, torch.zeros(4), torch.zeros(4), a)
    r = g.reward(batch)
    assert torch.allclose(r, torch.log(torch.sigmoid(g.logits(batch))), atol=1e-5) and (r <= 0).all()


class LinearDisc(torch.nn.Module):
    """logit = w · (RGB / 255) summed + v · (depth / 100) summed: its input gradient is known."""

    def __init__(self, w, v):
        super().__init__()
        self.w, self.v = w, v

    def logits(self, t):
        return self.w * (t.obs["rgb"] / 255.0).flatten(1).sum(1) + self.v * (t.obs["depth"] / 100.0).flatten(1).sum(1)


def test_gradient_penalty_by_hand():
    # d logit / d(rgb/255) = w at each of H·W·3 inputs, d / d(depth/100) = v at H·W: ‖∇‖² = n_rgb w² + n_d v².
    s = obs(b=2, h=4, w=5)
    t = Transitions(s, s, torch.zeros(2), torch.zeros(2), torch.zeros(2, 6))
    w = torch.tensor(0.3, requires_grad=True)
    gp = gradient_penalty(LinearDisc(w, 2.0), t)
    assert gp.item() == pytest.approx(60 * 0.09 + 20 * 4.0, rel=1e-5)
    # The penalty trains the discriminator: its gradient with respect to w is 2 · 60 · w.
    (g,) = torch.autograd.grad(gp, w)
    assert g.item() == pytest.approx(2 * 60 * 0.3, rel=1e-5)
    # An AIRL discriminator's penalty is finite and differentiable in its weights.
    airl = AIRL(use_depth=True, gamma=0.9, size=(4, 5))
    gp = gradient_penalty(airl, t)
    gp.backward()
    assert gp.item() >= 0 and airl.r_b.conv[0].weight.grad is not None


def test_gae_terminal_versus_truncated():
    # One env, 3 steps, reward 1 each, V(s) = 10 everywhere, γ = 0.5, λ = 1.
    reward = torch.ones(1, 3)
    value = torch.full((1, 3), 10.0)
    next_value = torch.full((1, 3), 10.0)
    done = torch.tensor([[0, 0, 1]])
    # Terminated at the last step: no bootstrap. Returns: 1 + .5(1 + .5·1) = 1.75, 1.5, 1.
    adv_t, ret_t = gae(reward, value, next_value, done, done, gamma=0.5, lmbda=1.0)
    assert torch.allclose(ret_t, torch.tensor([[1.75, 1.5, 1.0]]))
    assert torch.allclose(adv_t, ret_t - 10)
    # Truncated (done, not terminated): the last step bootstraps V(s_T) = 10: 1 + .5·10 = 6, ...
    adv_u, ret_u = gae(reward, value, next_value, done, torch.zeros_like(done), gamma=0.5, lmbda=1.0)
    assert torch.allclose(ret_u, torch.tensor([[1 + 0.5 * (1 + 0.5 * 6), 1 + 0.5 * 6, 6.0]]))
    # And an episode boundary in the middle stops the sum at the boundary.
    done_mid = torch.tensor([[1, 0, 0]])
    _, ret_m = gae(reward, value, next_value, done_mid, done_mid, gamma=0.5, lmbda=1.0)
    assert math.isclose(float(ret_m[0, 0]), 1.0)


def test_bc_fits_expert_actions():
    from ecmsim_agents.demos import DemoDataset
    from ecmsim_agents.illc.bc import train_bc

    torch.manual_seed(0)
    n = 64
    bright = torch.rand(n) < 0.5
    rgb = torch.where(
        bright[:, None, None, None],
        torch.randint(155, 256, (n, 16, 16, 3)),
        torch.randint(0, 101, (n, 16, 16, 3)),
    ).to(torch.uint8)
    # The "expert" moves +x when the image is bright, −x when dark, at full speed.
    action = torch.zeros(n, 6)
    action[:, 0] = torch.where(bright, 1.0, -1.0)
    ds = DemoDataset(
        rgb,
        torch.full((n, 16, 16), 50.0),
        torch.arange(n),
        torch.arange(n),
        action,
        torch.zeros(n),
        torch.zeros(n),
        torch.zeros(n),
        torch.zeros(n),
        ["s"],
    )
    for loss in ("mse", "nll"):
        torch.manual_seed(0)
        net = ActorCritic(True, [8] * 6, 32, size=(16, 16))
        hist = train_bc(net, ds, epochs=30, lr=3e-3, batch_size=16, loss=loss)
        # Each loss lowers its own objective and the likelihood of the expert's actions.
        assert hist[-1]["nll"] < hist[0]["nll"] - 3, (loss, hist)
        if loss == "mse":
            assert hist[-1]["mse"] < 0.2 * hist[0]["mse"], hist
            a, *_ = net.act({"rgb": ds.rgb, "depth": ds.depth}, deterministic=True)
            assert torch.equal(torch.sign(a[:, 0]), action[:, 0])


def test_bc_keeps_the_best_validated_epoch():
    from ecmsim_agents.demos import DemoDataset
    from ecmsim_agents.illc.bc import train_bc

    torch.manual_seed(0)
    n = 32
    ds = DemoDataset(
        torch.randint(0, 255, (n, 16, 16, 3), dtype=torch.uint8),
        torch.full((n, 16, 16), 50.0),
        torch.arange(n),
        torch.arange(n),
        torch.rand(n, 6) * 2 - 1,
        torch.zeros(n),
        torch.zeros(n),
        torch.zeros(n),
        torch.zeros(n),
        ["s"],
    )
    net = ActorCritic(True, [8] * 6, 32, size=(16, 16))
    snapshots = []

    def validate(m):
        snapshots.append({k: v.clone() for k, v in m.state_dict().items()})
        return [0.1, 0.9, 0.5, 0.2][len(snapshots) - 1]  # epoch 2 is the best

    last: dict = {}
    hist = train_bc(net, ds, epochs=4, lr=1e-2, batch_size=8, validate=validate, last_state=last)
    assert [h["val"] for h in hist] == [0.1, 0.9, 0.5, 0.2]
    assert all(torch.equal(v, snapshots[1][k]) for k, v in net.state_dict().items())
    # The last epoch's weights come back beside the kept ones (bc_select=last without a rerun).
    assert all(torch.equal(v, snapshots[3][k]) for k, v in last.items())
    assert not all(torch.equal(v, snapshots[1][k]) for k, v in last.items())


def _tiny_demos(n: int = 32):
    from ecmsim_agents.demos import DemoDataset

    z = torch.zeros(n)
    rgb = torch.randint(0, 255, (n, 16, 16, 3), dtype=torch.uint8)
    return DemoDataset(rgb, torch.full((n, 16, 16), 50.0), torch.arange(n), torch.arange(n),
                       torch.rand(n, 6) * 2 - 1, z, z, z, z, ["s"])  # fmt: skip


def test_round_average_by_hand():
    from ecmsim_agents.illc.bc import RoundAverage

    net = torch.nn.Linear(1, 1, bias=False)
    avg = RoundAverage(total=4, last=2)
    assert avg.first == 3 and avg.state() is None
    for r, w in enumerate([1.0, 2.0, 4.0, 8.0], start=1):
        with torch.no_grad():
            net.weight.fill_(w)
        avg.add(net, r)
    # Rounds 3 and 4 (w = 4, 8): their mean; rounds before the last two are not in it.
    assert avg.state()["weight"].item() == pytest.approx(6.0)
    # More rounds averaged than run: all of them.
    every = RoundAverage(total=2, last=5)
    for r, w in enumerate([1.0, 3.0], start=1):
        with torch.no_grad():
            net.weight.fill_(w)
        every.add(net, r)
    assert every.first == 1 and every.state()["weight"].item() == pytest.approx(2.0)
    with pytest.raises(ValueError, match="rounds_average=0"):
        RoundAverage(total=3, last=0)


def test_bc_loss_terms_and_which_heads_they_train():
    from ecmsim_agents.illc.bc import bc_loss

    torch.manual_seed(0)
    net = ActorCritic(True, [8] * 6, 32, size=(16, 16))
    o = obs()
    action = torch.tensor([[1.0, -1.0, 0.5, 0.0, 0.2, -0.3]]).repeat(4, 1)
    z = net.features(o)
    mse_ref = ((torch.tanh(net.mu(z)) - action) ** 2).mean()

    def grads(loss, fit_std):
        net.zero_grad()
        objective, mse, nll, _ = bc_loss(net, o, action, loss, fit_std)
        objective.backward()
        std = sum(float(p.grad.abs().sum()) for p in net.log_std.parameters() if p.grad is not None)
        mu = sum(float(p.grad.abs().sum()) for p in net.mu.parameters() if p.grad is not None)
        return objective, mse, nll, std, mu

    # mse without the std fit (the PPO-time term): only the mean head and the encoder learn.
    objective, mse, _, std, mu = grads("mse", False)
    assert torch.allclose(objective, mse_ref) and torch.allclose(mse, mse_ref)
    assert std == 0 and mu > 0
    # mse with the std fit (BC): the std head learns too, and the objective adds its NLL.
    objective, mse, nll, std, _ = grads("mse", True)
    assert torch.allclose(objective, mse + nll) and std > 0
    # nll (paper Eq. 5): the objective is the likelihood itself.
    objective, _, nll, std, mu = grads("nll", False)
    assert torch.equal(objective, nll) and std > 0 and mu > 0


def test_across_runs_is_the_spread_of_run_means(tmp_path, capsys):
    import json

    from ecmsim_agents.illc.cli import main
    from ecmsim_agents.illc.evaluate import across_runs

    def result(sr, eff, steps):
        return {"summary": {"success_rate": {"mean": sr, "std": 9.0}, "action_efficiency": {"mean": eff, "std": 1.0},
                            "steps": {"mean": steps, "std": 2.0}}}  # fmt: skip

    # A run with no success has no a_eff (None): it is left out of that column only.
    runs = [result(10.0, 0.5, 14.0), result(20.0, None, 12.0), result(30.0, 0.7, 10.0)]
    a = across_runs(runs)
    # Mean and sample std (ddof = 1) of the runs' means; the across-scene stds play no part.
    assert a["runs"] == 3 and a["success_rate_per_run"] == [10.0, 20.0, 30.0]
    assert a["success_rate"] == {"mean": 20.0, "std": 10.0}
    assert math.isclose(a["action_efficiency"]["mean"], 0.6) and math.isclose(a["action_efficiency"]["std"], 0.02**0.5)
    assert a["steps"] == {"mean": 12.0, "std": 2.0}
    assert across_runs(runs[:1])["success_rate"]["std"] == 0.0
    for i, r in enumerate(runs):
        (tmp_path / f"r{i}").mkdir()
        (tmp_path / f"r{i}" / "eval.json").write_text(json.dumps(r))
    # Folders or eval.json files, comma-separated.
    assert main(["summarize", f"X={tmp_path / 'r0'},{tmp_path / 'r1'},{tmp_path / 'r2' / 'eval.json'}"]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    assert row == "| X | 3 | 10.00, 20.00, 30.00 | 20.00 ± 10.00 | 0.60 ± 0.14 | 12.00 ± 2.00 |"
    with pytest.raises(SystemExit, match="cannot read"):
        main(["summarize", f"X={tmp_path / 'missing'}"])
    with pytest.raises(SystemExit, match="expected NAME=EVAL"):
        main(["summarize", "no-name"])
    # A state group's evaluation (PROTOCOL.md §3.7) never joins a table of image results.
    (tmp_path / "state").mkdir()
    (tmp_path / "state" / "eval.json").write_text(json.dumps({**runs[0], "observation": "state"}))
    with pytest.raises(SystemExit, match="mix state and image"):
        main(["summarize", f"X={tmp_path / 'r0'}", f"S={tmp_path / 'state'}"])


def test_reward_scale_stays_finite_when_d_is_constant():
    from ecmsim_agents.illc.adversarial import RunningStd

    rs = RunningStd()
    rs.update(torch.full((100,), -0.69))
    # A constant log D: its std is ~0, so dividing by it would send every step to the clip.
    assert rs.scale("std") < 1e-6
    assert rs.scale("std_or_mean") == pytest.approx(0.69)
    rs.update(torch.tensor([-3.0, 0.0] * 50))
    assert rs.scale("std_or_mean") == pytest.approx(max(rs.std, abs(rs.mean)))
    with pytest.raises(ValueError, match="reward_norm"):
        rs.scale("median")


def test_demo_spta_rate_and_the_methods_configs():
    import argparse

    from ecmsim_agents.illc.commands.common import config_from_args as _config
    from ecmsim_agents.illc.presets import ALGOS, preset
    from ecmsim_agents.illc.train import check_config

    cpu = preset("cpu")
    assert ALGOS == ("bc", "gail", "illc", "closed-loop")
    assert (cpu.bc.spta_rate, cpu.rounds.offline_spta, cpu.rounds.count) == (32, 0, 32)
    assert (cpu.rounds.average_last, preset("paper").rounds.average_last) == (8, 0)
    # Closed-loop's prior learns from the expert's paths alone; the paper's three keep SPTA@32x.
    assert cpu.updated({"algo": "closed-loop"}).demo_spta_rate == 0
    for algo in ("bc", "gail", "illc"):
        assert cpu.updated({"algo": algo}).demo_spta_rate == 32
    assert cpu.updated({"algo": "closed-loop", "rounds.offline_spta": -1}).demo_spta_rate == 32
    assert cpu.updated({"algo": "closed-loop", "rounds.offline_spta": 8}).demo_spta_rate == 8
    # The paper preset is the paper's: no BC term in PPO, no averaging, validation on `val`.
    paper = preset("paper")
    assert (paper.adversarial.bc_coef, paper.val.split, paper.bc.spta_rate, paper.ppo.lr) == (0.0, "val", 32, 1e-5)
    # `--spta-rate N` is the run's offline rate whatever it trains.
    args = argparse.Namespace(
        preset="cpu", seed=None, iterations=None, max_minutes=None, bc_epochs=None, spta_rate=4,
        num_envs=None, algo="closed-loop", prior=None, no_depth=False, set=[],
    )  # fmt: skip
    assert _config(args).demo_spta_rate == 4
    assert _config(argparse.Namespace(**{**vars(args), "spta_rate": None})).demo_spta_rate == 0
    with pytest.raises(ValueError, match="rounds.offline_spta"):
        check_config(cpu.updated({"rounds.offline_spta": -2}))
