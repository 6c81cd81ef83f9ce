import subprocess

import numpy as np
import pytest
import torch

from ecmsim_agents.demos import DemoDataset
from ecmsim_agents.server import find_ecmsim


class _MorePathsWithObservations:
    """A real client that asks for one more SPTA path per scene when the observations come: the
    server's demonstrations as if they had changed between from_server's two passes."""

    def __init__(self, client):
        self.client = client

    def demos(self, **request):
        if request.get("observations"):
            request = {**request, "rate": request["rate"] + 1}
        return self.client.demos(**request)


def test_demonstrations_that_change_between_the_passes_are_refused(client):
    changing = _MorePathsWithObservations(client)
    with pytest.raises(RuntimeError, match="changed while they were downloaded"):
        DemoDataset.from_server(changing, split="test", rate=2, seed=3, width=32, height=24, page=4)


def test_files_and_protocol_give_the_same_demonstrations(scene_set, client, tmp_path):
    out = tmp_path / "demos"
    subprocess.run(
        [
            str(find_ecmsim()),
            "demos",
            "--scenes",
            str(scene_set),
            "--split",
            "test",
            "--rate",
            "2",
            "--seed",
            "3",
            "--width",
            "32",
            "--height",
            "24",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    files = DemoDataset.from_folder(out)
    wire = DemoDataset.from_server(client, split="test", rate=2, seed=3, width=32, height=24, page=4)
    assert len(files) == len(wire) > 0
    assert files.scenes == wire.scenes
    assert torch.allclose(files.action, wire.action)
    assert torch.equal(files.done, wire.done) and torch.equal(files.demo, wire.demo)
    a, b = files[5], wire[5]
    assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["next_rgb"], b["next_rgb"])
    assert torch.allclose(a["depth"], b["depth"])
    # Every state, stored in place page by page (from_server's one allocation).
    assert torch.equal(files.rgb, wire.rgb) and torch.equal(files.depth, wire.depth)
    assert torch.equal(files.obs, wire.obs) and torch.equal(files.next_obs, wire.next_obs)
    assert int(files.done.sum()) == 2 * 3, "2 scenes × (expert + 2 SPTA paths)"

    loader = torch.utils.data.DataLoader(files, batch_size=8, shuffle=True)
    batch = next(iter(loader))
    assert batch["rgb"].shape == (8, 24, 32, 3) and batch["depth"].shape == (8, 24, 32, 1)

    rb = files.replay_buffer(batch_size=16, seed=0)
    s = rb.sample()
    assert s["rgb"].shape == (16, 24, 32, 3) and s["next", "done"].shape == (16, 1)
    assert np.isin(s["action"].numpy(), files.action.numpy()).all()

    # The expert's own path of each scene, no SPTA path.
    paths = files.expert_paths()
    assert len(paths) == int((files.demo == 0).sum()) > 0 and int(paths.done.sum()) == 2
    assert bool((paths.demo == 0).all()) and paths.scenes == files.scenes
    first = paths[0]
    assert torch.equal(first["rgb"], files[0]["rgb"]) and torch.equal(first["action"], files.action[0])
    with_added = files.with_states(
        files.rgb[:2], files.depth[:2], files.action[:2], files.scenes[:1] * 2, files.goal[:2]
    )
    assert len(with_added.expert_paths()) == len(paths), "added states (demo -1) are not the expert's"

    # Blocks (DART's rollouts, one at a time) store what one concatenated addition stores, depth
    # with or without its channel axis; a count the blocks do not fill, or a missing goal, is refused.
    k = 5
    block = lambda lo, hi, d: {  # noqa: E731
        "rgb": files.rgb[lo:hi], "depth": d[lo:hi], "action": files.action[lo:hi],
        "scene": [files.scenes[-1]] * (hi - lo), "goal": files.goal[lo:hi],
    }  # fmt: skip
    whole = files.with_states(**block(0, k, files.depth))
    parts = files.with_state_blocks(iter([block(0, 2, files.depth[..., 0]), block(2, k, files.depth)]), k)
    for key in ("rgb", "depth", "obs", "next_obs", "action", "done", "scene", "demo", "step", "goal"):
        assert torch.equal(getattr(parts, key), getattr(whole, key)), key
    assert parts.scenes == whole.scenes and len(parts) == len(files) + k
    assert torch.equal(parts[len(files) + 3]["rgb"], files.rgb[3]) and int(parts.demo[-1]) == -1
    with pytest.raises(ValueError, match="4 states added where 5 were announced"):
        files.with_state_blocks([block(0, 4, files.depth)], k)
    with pytest.raises(ValueError, match="more than the 3 states"):
        files.with_state_blocks([block(0, 2, files.depth), block(2, 4, files.depth)], 3)
    with pytest.raises(ValueError, match="goal labels"):
        files.with_state_blocks([{**block(0, k, files.depth), "goal": None}], k)
