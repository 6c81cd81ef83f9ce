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
from ecmsim_agents.illc.nets import ActorCritic, SpatialSoftmax, coord_channels, fovea_views, freeze


def obs(b=3, h=32, w=40):
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 255, (b, h, w, 3), dtype=torch.uint8, generator=g)
    return rgb, 40.0 + 20.0 * torch.rand(b, h, w, 1, generator=g)


@pytest.mark.parametrize("pool", ["flatten", "mean", "spatial"])
def test_encoder_shapes(pool):
    net = ActorCritic(True, [8, 8, 16, 16, 16, 16], 32, size=(32, 40), pool=pool, coord_conv=True,
                      strides=[2, 1, 1, 1, 1, 1], goal_head=True)  # fmt: skip
    rgb, depth = obs()
    o = {"rgb": rgb, "depth": depth}
    mu, log_std, v = net(rgb, depth)
    assert mu.shape == (3, 6) and log_std.shape == (3, 6) and v.shape == (3,)
    assert net.goal(net.features(rgb, depth)).shape == (3, 6)
    # Spatial keypoints: x, y, depth per last-layer channel, and the channel means.
    if pool == "spatial":
        assert net.encoder.mlp[0].in_features == 4 * 16
    # Without depth the keypoints have no depth to read.
    rgb_only = ActorCritic(False, [8] * 6, 32, size=(32, 40), pool=pool)
    assert rgb_only(rgb, None)[0].shape == (3, 6)
    depth_only = ActorCritic(True, [8] * 6, 32, size=(32, 40), pool=pool, use_rgb=False)
    assert depth_only.encoder.conv[0].in_channels == 1 and depth_only(rgb, depth)[0].shape == (3, 6)
    # The discriminators' small nets pool the same way.
    assert AIRL(True, 0.9, size=(32, 40), pool=pool).f(Transitions(o, o, torch.zeros(3), None, None)).shape == (3,)


def test_fovea_views_by_hand():
    # Pixel (r, c) holds 100·r + c: the full view is each 2×2 block's mean, the centre view the
    # middle half at full resolution.
    h, w = 8, 12
    x = (100 * torch.arange(h).view(h, 1) + torch.arange(w).view(1, w)).float().expand(2, 3, h, w)
    full, centre = fovea_views(x)
    assert full.shape == centre.shape == (2, 3, 4, 6)
    assert full[0, 0, 0, 0].item() == pytest.approx((0 + 1 + 100 + 101) / 4)
    assert full[1, 2, 3, 5].item() == pytest.approx((610 + 611 + 710 + 711) / 4)
    assert centre[0, 0, 0, 0].item() == 203 and centre[0, 0, 3, 5].item() == 508
    with pytest.raises(ValueError, match="divisible by 4"):
        fovea_views(torch.zeros(1, 3, 6, 12))


def test_foveated_encoder():
    net = ActorCritic(True, [8, 8, 16, 16, 16, 16], 32, size=(64, 80), pool="spatial", coord_conv=True,
                      strides=[2, 1, 2, 1, 1, 1], goal_head=True, fovea=True)  # fmt: skip
    rgb, depth = obs(h=64, w=80)
    mu, log_std, v = net(rgb, depth)
    assert mu.shape == (3, 6) and v.shape == (3,)
    # Two views, each with its keypoints (x, y, depth) and means of 16 channels.
    assert net.encoder.mlp[0].in_features == 2 * 4 * 16
    # Each view has a stack of its own: a pixel outside the centre reaches only the full view's.
    seen: list = []

    def hook(m, i, o):
        seen.append((m, o.detach().clone()))

    h_full = net.encoder.conv[0].register_forward_hook(hook)
    h_centre = net.encoder.fovea_conv[0].register_forward_hook(hook)
    net(rgb, depth)
    corner = rgb.clone()
    corner[:, 0, 0] = 255 - corner[:, 0, 0]
    net(corner, depth)
    h_full.remove(), h_centre.remove()
    (_, f0), (_, c0), (_, f1), (_, c1) = seen
    assert not torch.equal(f0, f1) and torch.equal(c0, c1)
    # Freezing the conv stacks freezes both views'.
    learning = {id(p) for p in freeze(net, "conv")}
    assert all(id(p) not in learning for p in net.encoder.fovea_conv.parameters())
    assert all(id(p) in learning for p in net.encoder.mlp.parameters())
    with pytest.raises(ValueError, match="divisible by 4"):
        ActorCritic(True, [8] * 6, 32, size=(30, 40), fovea=True)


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
    action = torch.zeros(3, 6)
    with torch.no_grad():
        exact = net.goal(net.features(rgb, depth))
    assert goal_loss(net, net.features(rgb, depth), exact).item() == pytest.approx(0.0, abs=1e-10)
    # Huber with δ = 1: an error of 0.5 costs 0.125, one of 3 costs 2.5.
    z = net.features(rgb, depth)
    off = exact.clone()
    off[:, 0] += 0.5
    off[:, 1] += 3.0
    assert goal_loss(net, z, off).item() == pytest.approx((0.125 + 2.5) / 6, rel=1e-4)
    # The objective adds coef × goal loss; the goal term trains the goal head and the encoder only.
    base = bc_loss(net, rgb, depth, action, "mse", fit_std=False)
    with_goal = bc_loss(net, rgb, depth, action, "mse", fit_std=False, goal=off, goal_coef=2.0)
    assert with_goal.objective.item() == pytest.approx(base.objective.item() + 2.0 * with_goal.goal.item(), rel=1e-5)
    net.zero_grad()
    with_goal.goal.backward()
    assert net.goal.weight.grad.abs().sum() > 0
    assert net.encoder.conv[0].weight.grad.abs().sum() > 0
    assert net.mu.weight.grad is None or net.mu.weight.grad.abs().sum() == 0


def test_euler_matrix_round_trip_matches_scipy():
    from ecmsim_agents.illc.augment import euler_to_matrix, matrix_to_euler

    angles = torch.tensor([[0.1, -0.2, 0.3], [-0.5, 0.4, 2.0]], dtype=torch.float64)
    r = euler_to_matrix(angles)
    ref = Rotation.from_euler("ZYX", angles.numpy()[:, ::-1]).as_matrix()
    assert np.allclose(r.numpy(), ref, atol=1e-12)
    assert torch.allclose(matrix_to_euler(r), angles, atol=1e-12)


def test_roll_moves_image_and_goal_label_together():
    from ecmsim_agents.illc.augment import roll_goal, roll_images

    # A bright pixel 3 px right of the centre of a 9×9 image; the goal straight at it (+x).
    rgb = torch.zeros(1, 9, 9, 3)
    rgb[0, 4, 7] = 255.0
    depth = torch.full((1, 9, 9, 1), 40.0)
    depth[0, 4, 7] = 30.0
    theta = torch.tensor([math.pi / 2])
    out, d = roll_images(rgb, depth, theta)
    # The camera rolled by +90° about +z sees it 3 px above the centre (image y points down).
    assert out[0, 1, 4, 0] == pytest.approx(255.0) and out[0, 4, 7, 0] == pytest.approx(0.0)
    assert d[0, 1, 4, 0] == pytest.approx(30.0)
    goal = torch.tensor([[2.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    rolled = roll_goal(goal, theta)
    assert rolled[0, :3].tolist() == pytest.approx([0.0, -2.0, 1.0], abs=1e-6)
    # The camera must turn back: −90° about z, 30 action units of 3°.
    assert rolled[0, 3:].tolist() == pytest.approx([0.0, 0.0, -30.0], abs=1e-4)
    # Rolling back restores both.
    back = roll_goal(rolled, -theta)
    assert back[0].tolist() == pytest.approx(goal[0].tolist(), abs=1e-5)
    assert torch.allclose(roll_images(out, d, -theta)[0][0, 4, 7], rgb[0, 4, 7])


@pytest.mark.parametrize("what", ["none", "conv", "encoder"])
def test_freeze_keeps_the_prior_where_it_says(what):
    from ecmsim_agents.illc.nets import freeze

    net = ActorCritic(True, [8] * 6, 32, size=(32, 40), pool="spatial", strides=[2, 1, 1, 1, 1, 1])
    before = {k: v.clone() for k, v in net.state_dict().items()}
    opt = torch.optim.Adam(freeze(net, what), lr=1e-2)
    rgb, depth = obs()
    mu, _, v = net(rgb, depth)
    (mu.square().sum() + v.square().sum()).backward()
    opt.step()
    moved = {k for k, t in net.state_dict().items() if not torch.equal(t, before[k])}
    conv = {k for k in moved if k.startswith(("encoder.conv", "encoder.keypoints"))}
    mlp = {k for k in moved if k.startswith("encoder.mlp")}
    assert {k for k in moved if k.startswith("mu.")}  # the heads always learn
    assert bool(conv) == (what == "none") and bool(mlp) == (what != "encoder")
    with pytest.raises(ValueError, match="ppo_freeze"):
        freeze(net, "all")
