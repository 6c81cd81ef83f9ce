import subprocess

import numpy as np
import torch

from ecmsim_agents.demos import DemoDataset
from ecmsim_agents.server import find_ecmsim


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
    assert int(files.done.sum()) == 2 * 3, "2 scenes × (expert + 2 SPTA paths)"

    loader = torch.utils.data.DataLoader(files, batch_size=8, shuffle=True)
    batch = next(iter(loader))
    assert batch["rgb"].shape == (8, 24, 32, 3) and batch["depth"].shape == (8, 24, 32, 1)

    rb = files.replay_buffer(batch_size=16, seed=0)
    s = rb.sample()
    assert s["rgb"].shape == (16, 24, 32, 3) and s["next", "done"].shape == (16, 1)
    assert np.isin(s["action"].numpy(), files.action.numpy()).all()

    # The discriminator's `disc_expert="paths"`: the expert's own path of each scene, no SPTA path.
    paths = files.expert_paths()
    assert len(paths) == int((files.demo == 0).sum()) > 0 and int(paths.done.sum()) == 2
    assert bool((paths.demo == 0).all()) and paths.scenes == files.scenes
    first = paths[0]
    assert torch.equal(first["rgb"], files[0]["rgb"]) and torch.equal(first["action"], files.action[0])
    with_added = files.with_states(
        files.rgb[:2], files.depth[:2], files.action[:2], files.scenes[:1] * 2, files.goal[:2]
    )
    assert len(with_added.expert_paths()) == len(paths), "added states (demo -1) are not the expert's"
