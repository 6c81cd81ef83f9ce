"""The paper's pictures for a run: learning curves, trajectories of random / expert / learned
policies in a test scene (Fig. 5a) with their frame strips (Fig. 5b), a t-SNE of last-layer
features of states visited by random, expert and ILLC rollouts (Fig. 6a), and frames coloured by the
predicted value (Fig. 6b)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from ..client import Client  # noqa: E402
from .evaluate import expert_policy, net_policy, random_policy_factory  # noqa: E402
from .nets import ActorCritic  # noqa: E402

COLORS = {"random": "tab:gray", "expert": "tab:green", "ILLC": "tab:blue"}


def learning_curves(run: Path, out: Path) -> Path:
    """``learning_curves.png`` from ``log.csv`` (and ``bc_log.csv``)."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    bc = run / "bc_log.csv"
    if bc.exists():
        rows = list(csv.DictReader(open(bc)))
        epochs = [int(r["epoch"]) for r in rows]
        axes[0].plot(epochs, [float(r["nll"]) for r in rows], marker="o", label="−log π(a_E | s)")
        if rows and "mse" in rows[0]:
            twin = axes[0].twinx()
            twin.plot(epochs, [float(r["mse"]) for r in rows], marker="s", color="tab:orange", label="MSE")
            twin.set(ylabel="action MSE", yscale="log")
            twin.legend(loc="upper right")
        axes[0].legend(loc="upper left")
    axes[0].set(title="BC prior", xlabel="epoch", ylabel="−log π(a_E | s)")
    log = run / "log.csv"
    if log.exists():
        rows = list(csv.DictReader(open(log)))
        f = [int(r["frames"]) for r in rows]
        axes[1].plot(f, [float(r["rollout_sr"]) for r in rows])
        axes[1].set(title="rollout success (train scenes)", xlabel="env frames", ylabel="SR (%)")
        axes[2].plot(f, [float(r["d_expert"]) for r in rows], label="D(expert)")
        axes[2].plot(f, [float(r["d_policy"]) for r in rows], label="D(policy)")
        axes[2].set(title="discriminator", xlabel="env frames", ylim=(0, 1))
        axes[2].legend()
        for ax in axes[1:]:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(3, 3))
    fig.tight_layout()
    path = out / "learning_curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def rollout(client: Client, policy, scene: str, cfg, seed: int, net: ActorCritic | None = None) -> dict:
    """One episode from the start fixed by ``seed``: poses, frames, values (of ``net``), success."""
    with client.create_group(
        1, scenes=[scene], width=cfg.net.width, height=cfg.net.height, depth="float32", autoreset="disabled"
    ) as g:
        r = g.reset(seed=seed)
        poses, frames, depths = [np.array(r.info["pose"][0])], [np.array(r.rgb[0])], [np.array(r.depth[0])]
        while True:
            r = g.step(np.array(policy(r, g), dtype=np.float32))
            poses.append(np.array(r.info["pose"][0]))
            frames.append(np.array(r.rgb[0]))
            depths.append(np.array(r.depth[0]))
            if r.terminated[0] or r.truncated[0]:
                break
    values = None
    if net is not None:
        with torch.no_grad():
            rgb = torch.as_tensor(np.stack(frames))
            depth = torch.as_tensor(np.stack(depths)).unsqueeze(-1) if net.use_depth else None
            values = net({"rgb": rgb, "depth": depth})[2].numpy()
    return {
        "poses": np.stack(poses),
        "frames": np.stack(frames),
        "depths": np.stack(depths),
        "values": values,
        "success": bool(r.info["success"][0] and r.terminated[0]),
    }


def trajectories(client: Client, net: ActorCritic, cfg, out: Path, scene: str, seed: int = 7) -> list[Path]:
    """Fig. 5a (camera paths in 3D) and Fig. 5b (frame strips) for random, expert and ILLC."""
    runs = {
        "random": rollout(client, random_policy_factory(seed), scene, cfg, seed),
        "expert": rollout(client, expert_policy, scene, cfg, seed),
        "ILLC": rollout(client, net_policy(net), scene, cfg, seed, net),
    }
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for name, r in runs.items():
        p = r["poses"][:, :3]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], marker=".", color=COLORS[name], label=f"{name} ({len(p) - 1} steps)")
    goal = runs["expert"]["poses"][-1, :3]
    ax.scatter(*goal, color="red", s=60, marker="*", label="expert's final view")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title=f"camera paths in {scene}")
    ax.legend(fontsize=8)
    a = out / "trajectories.png"
    fig.savefig(a, dpi=110)
    plt.close(fig)
    cols = max(len(r["frames"]) for r in runs.values())
    cols = min(cols, 17)
    fig, axes = plt.subplots(3, cols, figsize=(1.2 * cols, 3.6), squeeze=False)
    for row, (name, r) in enumerate(runs.items()):
        for c in range(cols):
            ax = axes[row][c]
            ax.axis("off")
            if c < len(r["frames"]):
                ax.imshow(r["frames"][c])
                if c == 0:
                    ax.set_title(name, fontsize=8, loc="left")
    fig.tight_layout()
    b = out / "frame_strips.png"
    fig.savefig(b, dpi=110)
    plt.close(fig)
    # Fig. 6b: ILLC's frames with their predicted value.
    r = runs["ILLC"]
    n = min(len(r["frames"]), 12)
    fig, axes = plt.subplots(1, n, figsize=(1.4 * n, 1.8), squeeze=False)
    cmap = plt.get_cmap("viridis")
    v = r["values"][:n]
    lo, hi = float(v.min()), float(v.max()) + 1e-9
    for c in range(n):
        ax = axes[0][c]
        ax.imshow(r["frames"][c])
        ax.set_xticks([])
        ax.set_yticks([])
        for s in ax.spines.values():
            s.set_color(cmap((v[c] - lo) / (hi - lo)))
            s.set_linewidth(4)
        ax.set_title(f"V={v[c]:.2f}", fontsize=7)
    fig.tight_layout()
    c = out / "value_frames.png"
    fig.savefig(c, dpi=110)
    plt.close(fig)
    return [a, b, c]


def tsne(client: Client, net: ActorCritic, cfg, out: Path, scenes: list[str], seed: int = 3) -> Path:
    """Fig. 6a: t-SNE of the shared encoder's features of states from random, expert and ILLC rollouts."""
    from sklearn.manifold import TSNE

    feats, labels = [], []
    for name, policy in [("random", random_policy_factory(seed)), ("expert", expert_policy), ("ILLC", net_policy(net))]:
        for k, scene in enumerate(scenes):
            r = rollout(client, policy, scene, cfg, seed + k)
            with torch.no_grad():
                depth = torch.as_tensor(r["depths"]).unsqueeze(-1) if net.use_depth else None
                feats.append(net.features({"rgb": torch.as_tensor(r["frames"]), "depth": depth}).numpy())
            labels += [name] * len(r["frames"])
    x = np.concatenate(feats)
    emb = TSNE(n_components=2, perplexity=min(30, len(x) // 4), random_state=0, init="pca").fit_transform(x)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    labels = np.array(labels)
    for name, color in COLORS.items():
        m = labels == name
        ax.scatter(emb[m, 0], emb[m, 1], s=8, color=color, label=name, alpha=0.7)
    ax.set(title="t-SNE of last-layer features", xticks=[], yticks=[])
    ax.legend()
    path = out / "tsne.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
