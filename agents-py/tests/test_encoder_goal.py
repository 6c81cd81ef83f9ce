"""The position-aware encoder (spatial softmax, CoordConv, strides) and the auxiliary goal head:
shapes, keypoints by hand, goal labels by hand, the auxiliary loss and what it trains."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ecmsim_agents.demos import _goal_labels, goal_action
from ecmsim_agents.illc.adversarial import AIRL, Transitions
from ecmsim_agents.illc.augment import mirror_action
from ecmsim_agents.illc.bc import bc_loss, goal_loss
from ecmsim_agents.illc.nets import ActorCritic, SpatialSoftmax, coord_channels


def obs(b=3, h=32, w=40):
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 255, (b, h, w, 3), dtype=torch.uint8, generator=g)
    return rgb, 40.0 + 20.0 * torch.rand(b, h, w, 1, generator=g)


@pytest.mark.parametrize("pool", ["flatten", "spatial"])
def test_encoder_shapes(pool):
    net = ActorCritic(True, [8, 8, 16, 16, 16, 16], 32, size=(32, 40), pool=pool, coord_conv=True,
                      strides=[2, 1, 1, 1, 1, 1], goal_head=True)  # fmt: skip
    rgb, depth = obs()
    o = {"rgb": rgb, "depth": depth}
    mu, log_std, v = net(o)
    assert mu.shape == (3, 6) and log_std.shape == (3, 6) and v.shape == (3,)
    assert net.goal(net.features(o)).shape == (3, 6)
    # Spatial keypoints: x, y, depth per last-layer channel, and the channel means.
    if pool == "spatial":
        assert net.encoder.mlp[0].in_features == 4 * 16
    # Without depth the keypoints have no depth to read.
    rgb_only = ActorCritic(False, [8] * 6, 32, size=(32, 40), pool=pool)
    assert rgb_only({"rgb": rgb})[0].shape == (3, 6)
    depth_only = ActorCritic(True, [8] * 6, 32, size=(32, 40), pool=pool, use_rgb=False)
    assert depth_only.encoder.conv[0].in_channels == 1 and depth_only(o)[0].shape == (3, 6)
    # The discriminators' small nets pool the same way.
    assert AIRL(True, 0.9, size=(32, 40), pool=pool).f(Transitions(o, o, torch.zeros(3), None, None)).shape == (3,)


def test_strides_must_match_layers():
    with pytest.raises(ValueError, match="strides"):
        ActorCritic(True, [8] * 6, 32, size=(32, 40), strides=[2, 1])


def test_spatial_softmax_finds_a_hot_pixel():
    x = torch.zeros(1, 2, 5, 9)
    x[0, 0, 0, 8] = 50.0  # channel 0: top right corner
    x[0, 1, 2, 4] = 50.0  # channel 1: the centre
    value = torch.full((1, 1, 5, 9), 7.0)
    value[0, 0, 0, 8] = 40.0
    kp = SpatialSoftmax()(x, value)
    # [x0, x1, y0, y1, v0, v1]
    assert kp[0].tolist() == pytest.approx([1.0, 0.0, -1.0, 0.0, 40.0, 7.0], abs=1e-4)


def test_coord_channels():
    c = coord_channels(torch.zeros(2, 4, 3, 5))
    assert c.shape == (2, 6, 3, 5)
    assert c[0, 4, 0].tolist() == pytest.approx([-1, -0.5, 0, 0.5, 1])
    assert c[1, 5, :, 2].tolist() == pytest.approx([-1, 0, 1])


def tum(t, rotvec):
    return np.array([*t, *Rotation.from_rotvec(rotvec).as_quat()])


def test_goal_action_by_hand():
    # Goal: 1.5 mm along world x and 3° about world z from the first pose (identity), so its
    # label there is one full action (1, 0, 0, 0, 0, 1); the goal's own label is 0.
    d = math.radians(3.0)
    poses = np.stack([tum([0, 0, 0], [0, 0, 0]), tum([0.5, 0, 0], [0, 0, 0]), tum([1.5, 0, 0], [0, 0, d])])
    g = goal_action(poses)
    assert g[0] == pytest.approx([1, 0, 0, 0, 0, 1], abs=1e-6)
    assert g[1] == pytest.approx([2 / 3, 0, 0, 0, 0, 1], abs=1e-6)
    assert g[2] == pytest.approx([0] * 6, abs=1e-6)
    # A camera turned 90° about its z sees the same world offset along its −y axis.
    turned = np.stack([tum([0, 0, 0], [0, 0, math.pi / 2]), tum([1.5, 0, 0], [0, 0, math.pi / 2])])
    assert goal_action(turned)[0] == pytest.approx([0, -1, 0, 0, 0, 0], abs=1e-6)


def test_goal_labels_of_a_shard_follow_each_demo_to_its_end():
    # Two demos in one shard: states 0-1-2 and 3-4, transitions (0,1), (1,2), (3,4).
    poses = np.stack([tum([i, 0, 0], [0, 0, 0]) for i in range(5)]).astype(np.float64)
    labels = _goal_labels(poses, np.array([0, 1, 3]), np.array([1, 2, 4]), np.array([0, 1, 1]))
    assert labels[:, 0].tolist() == pytest.approx([2 / 1.5, 1 / 1.5, 1 / 1.5])


def test_mirror_of_stacked_actions():
    a = torch.tensor([[1.0, 2, 3, 4, 5, 6, 1, 2, 3, 4, 5, 6]])
    assert mirror_action(a).tolist() == [[-1.0, 2, 3, 4, -5, -6, -1, 2, 3, 4, -5, -6]]


def test_goal_loss_and_what_it_trains():
    torch.manual_seed(0)
    net = ActorCritic(True, [8] * 6, 32, size=(32, 40), pool="spatial", goal_head=True)
    rgb, depth = obs()
    o = {"rgb": rgb, "depth": depth}
    action = torch.zeros(3, 6)
    with torch.no_grad():
        exact = net.goal(net.features(o))
    assert goal_loss(net, net.features(o), exact).item() == pytest.approx(0.0, abs=1e-10)
    # Huber with δ = 1: an error of 0.5 costs 0.125, one of 3 costs 2.5.
    z = net.features(o)
    off = exact.clone()
    off[:, 0] += 0.5
    off[:, 1] += 3.0
    assert goal_loss(net, z, off).item() == pytest.approx((0.125 + 2.5) / 6, rel=1e-4)
    # The objective adds coef × goal loss; the goal term trains the goal head and the encoder only.
    base = bc_loss(net, o, action, "mse", fit_std=False)
    with_goal = bc_loss(net, o, action, "mse", fit_std=False, goal=off, goal_coef=2.0)
    assert with_goal.objective.item() == pytest.approx(base.objective.item() + 2.0 * with_goal.goal.item(), rel=1e-5)
    net.zero_grad()
    with_goal.goal.backward()
    assert net.goal.weight.grad.abs().sum() > 0
    assert net.encoder.conv[0].weight.grad.abs().sum() > 0
    assert net.mu.weight.grad is None or net.mu.weight.grad.abs().sum() == 0
