"""The BC augmentation keeps the expert's action right (illc/augment.py)."""

import numpy as np
import torch

from ecmsim_agents.illc.augment import augment, mirror_action
from ecmsim_agents.illc.commands.common import apply_sets
from ecmsim_agents.illc.presets import preset


def rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def motion(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``camera_from_next`` of an action (DESIGN.md §2): t, R = Rz(γ)·Ry(β)·Rx(α)."""
    x, y, z, al, be, ga = a
    return np.array([x, y, z]), rot(2, ga) @ rot(1, be) @ rot(0, al)


def test_mirror_action_is_the_reflected_motion():
    # Reflecting the camera's x axis (S = diag(−1, 1, 1)) maps the motion (t, R) to (S t, S R S).
    s = np.diag([-1.0, 1.0, 1.0])
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, 6)
        t, r = motion(a)
        tm, rm = motion(mirror_action(torch.tensor(a)).numpy())
        assert np.allclose(tm, s @ t) and np.allclose(rm, s @ r @ s)


def test_mirror_flips_image_depth_and_action_together():
    torch.manual_seed(0)
    b, h, w = 64, 4, 6
    rgb = torch.arange(w, dtype=torch.uint8).repeat(b, h, 1)[..., None].repeat(1, 1, 1, 3)
    depth = torch.arange(w, dtype=torch.float32).repeat(b, h, 1)[..., None] + 40
    action = torch.tensor([[0.5, 0.2, -0.1, 0.3, 0.4, -0.6]]).repeat(b, 1)
    x, d, a = augment(rgb, depth, action, mirror=True, jitter=0.0)
    flipped = x[:, 0, 0, 0] == w - 1
    assert 10 < int(flipped.sum()) < 54  # about half
    assert torch.equal(d[flipped, 0, 0, 0], torch.full((int(flipped.sum()),), 40.0 + w - 1))
    assert torch.allclose(a[flipped], mirror_action(action[flipped]))
    assert torch.equal(a[~flipped], action[~flipped]) and torch.equal(x[~flipped], rgb[~flipped].float())


def test_jitter_changes_colour_only_within_range():
    torch.manual_seed(1)
    rgb = torch.randint(0, 256, (32, 8, 8, 3), dtype=torch.uint8)
    depth = torch.rand(32, 8, 8, 1) * 100
    action = torch.rand(32, 6) * 2 - 1
    x, d, a = augment(rgb, depth, action, mirror=False, jitter=0.2)
    assert torch.equal(d, depth) and torch.equal(a, action)
    assert x.min() >= 0 and x.max() <= 255 and not torch.allclose(x, rgb.float())


def test_set_overrides_parse_and_reject():
    cfg = apply_sets(
        preset("tiny"),
        ["net.pool=spatial", "bc.mirror=true", "bc.jitter=0.1", "ppo.lr=1", "net.channels=[4,4,4,4,4,4]"],
    )
    assert (cfg.net.pool, cfg.bc.mirror, cfg.bc.jitter, cfg.ppo.lr, cfg.net.channels) == (
        "spatial",
        True,
        0.1,
        1.0,
        [4] * 6,
    )
    for bad in ["nope=1", "bc.mirror=2", "adversarial.iterations=abc", "net.pool", "net=1", "bc_mirror=true"]:
        try:
            apply_sets(preset("tiny"), [bad])
        except SystemExit as e:
            assert "--set" in str(e)
        else:
            raise AssertionError(bad)


def test_mirror_average_policy_is_equivariant_and_the_mean_of_both_views():
    from ecmsim_agents.illc.train import make_net

    torch.manual_seed(0)
    cfg = preset("tiny", {"net.width": 16, "net.height": 16})
    net = make_net(cfg)
    rgb = torch.randint(0, 256, (5, 16, 16, 3), dtype=torch.uint8)
    depth = 40 + 10 * torch.rand(5, 16, 16, 1)
    view, flipped = {"rgb": rgb, "depth": depth}, {"rgb": rgb.flip(2), "depth": depth.flip(2)}
    plain = net.act(view, deterministic=True)[0]
    plain_mirrored = net.act(flipped, deterministic=True)[0]
    # An untrained net is not equivariant by itself, so the average has something to do.
    assert not torch.allclose(plain_mirrored, mirror_action(plain), atol=1e-3)
    net.mirror_average = True
    a = net.act(view, deterministic=True)[0]
    assert torch.allclose(a, 0.5 * (plain + mirror_action(plain_mirrored)), atol=1e-6)
    assert torch.allclose(net.act(flipped, deterministic=True)[0], mirror_action(a), atol=1e-6)
    # Sampled actions (PPO's) are the network's own.
    torch.manual_seed(1)
    sampled = net.act(view)[0]
    net.mirror_average = False
    torch.manual_seed(1)
    assert torch.equal(sampled, net.act(view)[0])


def test_mirror_average_acts_where_the_config_says(tmp_path):
    from ecmsim_agents.illc.train import load_policy, make_net

    # Training nets never average; a finished run's policy does with "eval".
    for where, training, deployed in (("none", False, False), ("eval", False, True)):
        cfg = preset("tiny", {"eval.mirror_average": where})
        net = make_net(cfg)
        assert net.mirror_average is training
        torch.save({"config": cfg.to_dict(), "net": net.state_dict()}, tmp_path / "policy.pt")
        assert load_policy(tmp_path)[0].mirror_average is deployed
    assert preset("cpu").eval.mirror_average == "eval"
