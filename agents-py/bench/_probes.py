"""What the offline probes share: each ``RUN:FILE`` loaded, beside the expert's transitions of one
split, rendered once at the first policy's size."""

from pathlib import Path

from ecmsim_agents.demos import DemoDataset
from ecmsim_agents.illc.train import load_policy


def policies_on_demos(client, specs: list[str], split: str = "train", rate: int = 0):
    """Yields ``(spec, net, cfg, td)`` per ``RUN:FILE``; ``td`` is the split's demonstrations (the
    expert's own paths with ``rate = 0``) as one TensorDict, fetched for the first and shared."""
    td = None
    for spec in specs:
        run, file = spec.split(":")
        net, cfg = load_policy(Path(run), file)
        if td is None:
            d = DemoDataset.from_server(
                client, split=split, rate=rate, width=cfg.net.width, height=cfg.net.height, depth=True
            )
            td = d.as_tensordict()
        yield spec, net, cfg, td
