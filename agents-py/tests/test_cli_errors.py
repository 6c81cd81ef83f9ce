"""What a user sees when something outside the learner fails: one line, not a traceback."""

import logging
import subprocess
import sys
import time

import pytest
import zenoh

from ecmsim_agents import NoServerError
from ecmsim_agents.client import Client, zenoh_config, zenoh_message
from ecmsim_agents.illc.progress import plain_output, strip_ansi


def illc(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``illc ARGS`` as a user runs it, its output piped."""
    cmd = [sys.executable, "-m", "ecmsim_agents.illc.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def one_line(p: subprocess.CompletedProcess, command: str) -> str:
    """The one line a failed ``illc COMMAND`` printed (asserted: no traceback, nothing else)."""
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode != 0 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr
    assert lines[0].startswith(f"illc {command}: "), p.stderr
    return lines[0]


def test_a_missing_server_gives_one_line(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "ecmsim_agents.illc.cli", "eval", "--baseline", "expert", "--server", "tcp/127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("illc eval:") and "tcp/127.0.0.1:9" in lines[0], p.stderr
    # Zenoh's source paths and Debug wrappers are gone; what to do is said.
    assert ".rs" not in lines[0] and "Single(" not in lines[0] and "ecmsim serve --scenes DIR" in lines[0], p.stderr


def test_a_server_killed_during_training_ends_it_with_one_line_and_a_resume_hint(scene_set, tmp_path):
    from ecmsim_agents.server import ServerProcess

    with ServerProcess(scene_set, args=("--renderer", "cpu")) as s:
        run = tmp_path / "run"
        p = subprocess.Popen(
            [sys.executable, "-m", "ecmsim_agents.illc.cli", "train", "--algo", "gail", "--preset", "tiny"]
            + ["--set", "adversarial.iterations=1000", "--server", s.endpoint, "--out", str(run)],
            stderr=subprocess.PIPE,
            text=True,
        )
        # Let it start training, then take the server away (kill -9).
        # Once there is a checkpoint to resume from (the hint is given only then).
        deadline = time.monotonic() + 120
        while not (run / "checkpoint.pt").exists() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)
        s.process.kill()
        # Usually over within a second; a request caught in flight by the kill can wait out the
        # client's 120-s request timeout (and the cleanup's close another), seen once on a loaded
        # CI machine. The bound is that timeout, not the test's patience.
        _, err = p.communicate(timeout=300)
    assert p.returncode == 1, err
    assert "Traceback" not in err, err
    last = [x for x in err.splitlines() if x.strip()][-1]
    assert last.startswith("illc train:") and "resumes from" in last, err


def test_the_torchrl_env_is_exported_lazily():
    code = "import sys, ecmsim_agents; assert 'torchrl' not in sys.modules; from ecmsim_agents import ECMSimTorchEnv"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_training_with_no_server_promises_no_resume_and_says_how_to_start_one(tmp_path):
    p = illc("train", "--preset", "tiny", "--server", "tcp/127.0.0.1:9", "--out", str(tmp_path / "run"))
    line = one_line(p, "train")
    assert "cannot reach tcp/127.0.0.1:9: nothing answered" in line and "resumes" not in line, line
    assert "`ecmsim serve --scenes DIR --listen tcp/127.0.0.1:9`" in line and "give --scenes DIR" in line, line
    assert not (tmp_path / "run").exists()


def test_an_unknown_split_names_the_valid_ones(server):
    line = one_line(illc("eval", "--baseline", "expert", "--split", "nosuch", "--server", server.endpoint), "eval")
    assert "--split nosuch" in line and line.endswith("give one of test, train, val"), line


@pytest.fixture
def bad_inputs(tmp_path, scene_set, server):
    """Bad input a user can give each command, and a word of the line that must say what to do."""
    (tmp_path / "file").write_text("")
    (tmp_path / "noscenes").mkdir()
    (tmp_path / "noscenes" / "manifest.toml").write_text((scene_set / "manifest.toml").read_text())
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "policy.pt").write_text("")  # a run as far as the checks before the server go
    out, scenes, ep = str(tmp_path / "out"), str(scene_set), server.endpoint
    return [
        (["eval", "--baseline", "expert", "--server", "localhost:7447"], "PROTOCOL/ADDRESS"),
        (["eval", "--baseline", "expert", "--episodes", "0", "--server", ep], "≥ 1"),
        (["eval", "--baseline", "expert", "--scenes", str(tmp_path / "nope")], "ecmsim scenes generate"),
        (["eval", "--baseline", "expert", "--scenes", str(tmp_path)], "not a scene set"),
        (["eval", "--baseline", "expert", "--scenes", str(tmp_path / "noscenes")], "scene.toml"),
        (["eval", "--server", ep], "give --run RUN or --baseline"),
        (["eval", "--baseline", "expert", "--server", ep, "--record", str(tmp_path / "no" / "x.rrd")], "make it"),
        (["eval", "--run", str(tmp_path / "out"), "--server", ep], "illc train --out"),
        (["eval", "--run", str(tmp_path / "run"), "--weights", "x.pt", "--server", ep], "give --weights"),
        (["eval", "--baseline", "expert", "--server", ep], None),  # the control: this one works
        (["train", "--preset", "tiny", "--scenes", scenes, "--out", str(tmp_path / "file")], "give a folder"),
        (["train", "--preset", "tiny", "--scenes", scenes, "--out", out, "--set", "bc.select=x"], "--set"),
        (["train", "--preset", "tiny", "--scenes", scenes, "--out", out, "--set", "nosuch=1"], "PATH one of"),
        (["train", "--preset", "tiny", "--scenes", scenes, "--out", out, "--prior", out + ".pt"], "prior.pt"),
        (["train", "--preset", "tiny", "--scenes", scenes, "--out", out, "--num-envs", "0"], "≥ 1"),
        (["plots", "--run", str(tmp_path / "run"), "--server", ep, "--scene", "nosuch"], "give one of"),
        (["summarize", f"A={tmp_path / 'nope'}"], "cannot read"),
    ]


def test_bad_input_gets_one_line_that_says_what_to_do(bad_inputs):
    for args, says in bad_inputs:
        if says is None:
            args = [*args, "--episodes", "1", "--preset", "tiny"]
            assert illc(*args).returncode == 0
            continue
        line = one_line(illc(*args), args[0])
        assert says in line and ".rs" not in line, (args, line)


def test_zenoh_messages_lose_their_source_paths():
    with pytest.raises(zenoh.ZError) as raised:
        zenoh.open(zenoh_config("tcp/127.0.0.1:9"))
    assert ".rs:" in str(raised.value)  # what Zenoh says on its own
    assert zenoh_message(raised.value) == "Unable to connect to any of [tcp/127.0.0.1:9]!"
    assert (
        zenoh_message("timed out [zenoh/src/net/routing/dispatcher/queries.rs:120] (ecmsim/x)")
        == "timed out (ecmsim/x)"
    )
    # A malformed endpoint: Zenoh's JSON5 error, without its wrapping.
    with pytest.raises(NoServerError) as raised:
        Client("localhost:7447")
    assert str(raised.value) == "localhost:7447: not an endpoint; give PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"


def test_piped_training_output_has_no_escape_codes(server, tmp_path):
    # TorchRL's logger colours its lines green whatever the stream is; gail's first rollout
    # storage logs one ("Initialized LazyTensorStorage").
    p = illc(
        "train",
        "--algo",
        "gail",
        "--preset",
        "tiny",
        "--set",
        "adversarial.iterations=1",
        "--server",
        server.endpoint,
        "--out",
        str(tmp_path / "run"),
    )
    assert p.returncode == 0, p.stderr
    both = p.stdout + p.stderr
    assert "[torchrl][INFO]" in both and "\x1b" not in both, both


def test_plain_output_strips_every_writer_and_puts_the_streams_back(capsys):
    # A handler made before the block (as torchrl's is, at import) and print inside it.
    handler = logging.StreamHandler(sys.stdout)
    log = logging.getLogger("ecmsim-test-colours")
    log.addHandler(handler)
    try:
        before = sys.stdout
        with plain_output():
            log.warning("\x1b[92mgreen\x1b[0m")
            print("\x1b]8;;http://x\x07link\x1b]8;;\x07 \x1b[1;31mred\x1b[0m")
            sys.stderr.write("\x1b[2Kcleared\n")
        assert sys.stdout is before and handler.stream is before
    finally:
        log.removeHandler(handler)
    out, err = capsys.readouterr()
    assert out == "green\nlink red\n" and err == "cleared\n"
    assert strip_ansi("\x1b[38;5;196mx\x1b(B\x1b=y\x1b[?25h") == "xy"
