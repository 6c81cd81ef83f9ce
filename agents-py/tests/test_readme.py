"""The README's Python example runs as printed, against a real server: the expert reaches the goal."""

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_python_example_runs_and_the_expert_succeeds(server):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 1, "the README has one Python example"
    code = blocks[0]
    assert "tcp/127.0.0.1:7447" in code and len(code.splitlines()) <= 15
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code.replace("tcp/127.0.0.1:7447", server.endpoint), str(README), "exec"), {})
    assert out.getvalue().strip() == "True"
