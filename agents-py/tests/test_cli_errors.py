"""What a user sees when something outside the learner fails: one line, not a traceback."""

import subprocess
import sys
import time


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


def test_a_server_killed_during_training_ends_it_with_one_line_and_a_resume_hint(scene_set, tmp_path):
    from ecmsim_agents.server import ServerProcess

    with ServerProcess(scene_set, args=("--renderer", "cpu")) as s:
        run = tmp_path / "run"
        p = subprocess.Popen(
            [sys.executable, "-m", "ecmsim_agents.illc.cli", "train", "--algo", "gail", "--preset", "tiny"]
            + ["--set", "iterations=1000", "--server", s.endpoint, "--out", str(run)],
            stderr=subprocess.PIPE,
            text=True,
        )
        # Let it start training, then take the server away (kill -9).
        deadline = time.monotonic() + 120
        while not (run / "config.json").exists() and p.poll() is None and time.monotonic() < deadline:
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
