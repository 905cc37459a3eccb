"""The example policy process against a real weaverd (the demo's tiny model), each in its own
process, in a private domain: every batch gets its decision, and the model really chose."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import weaver_client as wc
from conftest import REPO


def weaverd() -> Path:
    """The weaverd binary: $WEAVERD, else target/{debug,release}/weaverd (tools/test.sh builds it)."""
    candidates = [os.environ.get("WEAVERD")] if os.environ.get("WEAVERD") else []
    candidates += [REPO / "target" / p / "weaverd" for p in ("debug", "release")]
    for c in candidates:
        if c and Path(c).is_file():
            return Path(c)
    pytest.fail("weaverd is not built: run tools/test.sh (or cargo build -p daemon), or set WEAVERD")


def wait_until_serving(domain: str, daemon: subprocess.Popen, log: Path, timeout_s: float) -> None:
    client = wc.WeaverClient(domain, node_name="probe")
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert daemon.poll() is None, f"weaverd exited early: {log.read_text()}"
        report = client.status_report(timeout_s=0.5)
        if report is not None and report.state in (wc.DaemonState.WaitingForContext, wc.DaemonState.Ready):
            return
    pytest.fail("weaverd published no serving Status in time")


def test_example_policy_gets_a_decision_for_every_batch(domain, tmp_path):
    log_dir = tmp_path / "mcap"
    daemon_log = tmp_path / "weaverd.log"
    # Output to a file, not a pipe nobody drains (a full pipe would stall the daemon).
    with daemon_log.open("w") as out:
        daemon = subprocess.Popen(
            [str(weaverd()), "--config", str(REPO / "tools/assets/weaverd-tiny.toml"),
             "--domain", domain, "--log-dir", str(log_dir)],
            stdout=out, stderr=subprocess.STDOUT,
        )
    try:
        wait_until_serving(domain, daemon, daemon_log, timeout_s=60.0)
        batches = 6
        run = subprocess.run(
            [sys.executable, str(REPO / "tools/python/examples/example_policy.py"), "--domain", domain,
             "--batches", str(batches), "--candidates", "4", "--budget-ms", "3000"],
            capture_output=True, text=True, timeout=120,
        )
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
    assert run.returncode == 0, f"example failed ({run.returncode}):\n{run.stdout}\n{run.stderr}"
    lines = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    assert [d["batch_seq"] for d in lines] == list(range(1, batches + 1))
    summary = json.loads(run.stdout.splitlines()[-1].removeprefix("summary "))
    assert summary["decisions"] == batches
    # Once the context has frames the model scores the candidates: at least one real choice,
    # with one finite advantage per evaluated candidate.
    chosen = [d for d in lines if d["reason"] in ("Best", "BestDegraded")]
    assert chosen, f"no decision was made by the model: {lines}"
    assert all(len(d["advantages"]) >= 1 for d in chosen)
    assert all(d["setpoints"][1] == 8 for d in lines)
    assert daemon.returncode == 0, daemon_log.read_text()
    assert list(log_dir.glob("*.mcap")), "the daemon wrote its decision log"


@pytest.mark.parametrize("arg", ["--frames-per-batch", "--candidates", "--steps"])
def test_example_policy_refuses_zero_counts(domain, arg):
    # --frames-per-batch 0 sent a batch naming a frame it never sent (a NameError at runtime).
    run = subprocess.run(
        [sys.executable, str(REPO / "tools/python/examples/example_policy.py"), "--domain", domain,
         "--batches", "1", arg, "0"],
        capture_output=True, text=True, timeout=60,
    )
    assert run.returncode == 2, run.stderr  # argparse's usage error
    assert f"argument {arg}: must be >= 1, got 0" in run.stderr
