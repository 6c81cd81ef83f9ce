"""Router + servers + trainers, each its own process, on loopback: disjoint groups, a server
killed mid-run, failover, a restart that gets its envs back, and `illc train` riding it out."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

DRIVER = Path(__file__).with_name("pool_driver.py")


def _lines(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line being written
    return out


def _until(cond, what: str, procs=(), timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        for p in procs:
            assert p.poll() is None, f"a trainer exited ({p.returncode}) before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_two_trainers_share_two_servers_through_a_kill_and_a_restart(cluster, tmp_path):
    cluster.serve("sys-a", "--max-envs-total", "8")
    cluster.serve("sys-b", "--max-envs-total", "8")
    stop = tmp_path / "stop"
    outs = [tmp_path / f"trainer{i}.jsonl" for i in (0, 1)]
    trainers = [
        subprocess.Popen(
            [sys.executable, str(DRIVER), cluster.endpoint, "--envs", "4", "--seed", "3", "--stop", str(stop)],
            stdout=open(out, "w"),
            stderr=open(out.with_suffix(".log"), "w"),
        )
        for out in outs
    ]
    try:
        _until(lambda: all(len(_lines(o)) >= 5 for o in outs), "5 steps each", trainers)
        cluster.kill("sys-a")
        lost_seen = lambda o: any(any(x["server_lost"]) for x in _lines(o))  # noqa: E731
        _until(lambda: all(lost_seen(o) for o in outs), "the loss, in both trainers", trainers)
        cluster.serve("sys-a", "--max-envs-total", "8")  # a restart: a new server id, the same scenes

        def moved_and_on(o: Path) -> bool:
            lines = _lines(o)
            at = next((i for i, x in enumerate(lines) if any(x["moved"])), None)
            return at is not None and len(lines) > at + 3

        _until(lambda: all(moved_and_on(o) for o in outs), "the move back, in both trainers", trainers)
        stop.touch()
        for p in trainers:
            assert p.wait(60) == 0, outs[0].with_suffix(".log").read_text()[-2000:]
    finally:
        for p in trainers:
            p.kill()

    runs = [_lines(o) for o in outs]
    for lines in runs:
        assert lines[-1]["done"]
    steps = [[x for x in lines if "step" in x] for lines in runs]
    before = [s[0]["where"] for s in steps]
    # Both trainers span both servers, each with groups of its own.
    for w in before:
        assert sorted({ns for ns, _, _ in w}) == ["sys-a", "sys-b"]
    groups = [{(sid, g) for _, sid, g in w} for w in before]
    assert not groups[0] & groups[1], groups
    # The same seed gives both the same episodes: their groups do not interfere.
    assert steps[0][0]["pose"] == steps[1][0]["pose"] and steps[0][4]["pose"] == steps[1][4]["pose"]
    for lines, s, w in zip(runs, steps, before, strict=True):
        on_a = [ns == "sys-a" for ns, _, _ in w]
        # The dead server's episodes, and only those, ended once with server_lost, the rest went on.
        lost_rows = [x for x in s if any(x["server_lost"])]
        assert len(lost_rows) == 1 and lost_rows[0]["server_lost"] == on_a
        after = s[s.index(lost_rows[0]) + 1]
        assert after["reset"] == on_a and all(ns == "sys-b" for ns, _, _ in after["where"])
        # The restart: one slot moved back (its episodes ended as `moved`), the envs span both again.
        moved_rows = [x for x in s if any(x["moved"])]
        assert len(moved_rows) == 1 and sum(moved_rows[0]["moved"]) == 2
        assert sorted({ns for ns, _, _ in s[-1]["where"]}) == ["sys-a", "sys-b"]
        done = lines[-1]
        assert len(done["lost"]) == 1 and done["lost"][0].startswith("sys-a/")
        assert len(done["moves"]) == 1 and "sys-b/" in done["moves"][0] and "→ sys-a/" in done["moves"][0]


def _train(cluster, out: Path, *extra: str) -> tuple[subprocess.Popen, list[str]]:
    cmd = [sys.executable, "-m", "ecmsim_agents.illc.cli", "train", "--preset", "tiny", "--server", cluster.endpoint,
           "--out", str(out), *extra]  # fmt: skip
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env={**os.environ, "TQDM_DISABLE": "1"})
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True).start()
    return p, lines


def test_illc_train_waits_for_its_restarted_server_and_goes_on(cluster, tmp_path):
    cluster.serve("solo")
    run = tmp_path / "run"
    val = ("--set", "val.episodes=1", "--set", "val.every=5")
    p, err = _train(cluster, run, "--set", "adversarial.iterations=60", "--grace", "60", *val)
    try:
        _until(lambda: any("[illc 3/60]" in line for line in err), "iteration 3", [p], timeout=240)
        cluster.kill("solo")
        time.sleep(1.0)
        cluster.serve("solo")
        assert p.wait(300) == 0, "".join(err)[-3000:]
    finally:
        p.kill()
    text = "".join(err)
    assert "waited for up to 60 s" in text and "lost server(s) solo/" in text, text[-3000:]
    rows = (run / "log.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(1, 61))  # the same run, every iteration
    assert (run / "policy.pt").exists()


def test_illc_train_ends_with_one_line_when_its_server_stays_away(cluster, tmp_path):
    cluster.serve("gone")
    p, err = _train(cluster, tmp_path / "run", "--set", "adversarial.iterations=1000", "--grace", "2")
    try:
        _until(lambda: any("[illc 2/1000]" in line for line in err), "iteration 2", [p], timeout=240)
        cluster.kill("gone")
        assert p.wait(120) == 1
    finally:
        p.kill()
    time.sleep(0.2)  # the reader thread's last lines
    text = "".join(err)
    assert "Traceback" not in text, text[-3000:]
    last = err[-1]
    assert last.startswith("illc train: ") and "within 2 s" in last and "resumes from" in last, last
