"""weaverd with a private iceoryx2 root (``[ipc] root`` / ``root_mode``): a client given the same
``root=`` talks to it, a client on the default root sees no daemon at all."""

from __future__ import annotations

import json
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import weaver_client as wc
from conftest import REPO
from test_example_policy import weaverd

ASSETS = REPO / "tools" / "assets"


def config_with_root(tmp_path: Path, root: Path) -> Path:
    """weaverd-tiny.toml with absolute asset paths and `[ipc] root`."""
    text = (ASSETS / "weaverd-tiny.toml").read_text()
    text = text.replace('= "weaver-', f'= "{ASSETS}/weaver-')
    assert "[ipc]" in text
    text = text.replace("[ipc]", f'[ipc]\nroot = "{root}"\nroot_mode = 0o700', 1)
    path = tmp_path / "weaverd-root.toml"
    path.write_text(text)
    return path


def serving(client: wc.WeaverClient, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        report = client.status_report(timeout_s=0.5)
        if report is not None and report.state in (wc.DaemonState.WaitingForContext, wc.DaemonState.Ready):
            return True
    return False


def test_relative_root_is_refused():
    with pytest.raises(ValueError, match="absolute"):
        wc.WeaverIpc("x", root="relative/root")
    assert wc.WeaverIpc("x", root="/run/weaver/iceoryx2").root == "/run/weaver/iceoryx2/"


def test_a_client_with_the_daemons_root_talks_to_it_and_one_without_sees_nothing(domain, tmp_path):
    # Short: iceoryx2 puts unix sockets under the root (a socket path has at most 108 bytes), and
    # pytest's tmp_path is long. weaverd creates the root itself.
    short = Path(tempfile.mkdtemp(prefix="wvr", dir="/tmp"))
    root = short / "r"
    daemon_log = tmp_path / "weaverd.log"
    with daemon_log.open("w") as out:
        daemon = subprocess.Popen(
            [str(weaverd()), "--config", str(config_with_root(tmp_path, root)), "--domain", domain,
             "--log-dir", str(tmp_path / "mcap")],
            stdout=out, stderr=subprocess.STDOUT,
        )
    try:
        client = wc.WeaverClient(domain, node_name="probe", root=root)
        assert serving(client, 60.0), f"no Status under the private root: {daemon_log.read_text()}"
        assert daemon.poll() is None
        # weaverd created the root with the configured mode.
        assert stat.S_IMODE(root.stat().st_mode) == 0o700
        # Same domain, default root (/tmp/iceoryx2/): not one message.
        outsider = wc.WeaverClient(domain, node_name="outsider")
        assert not serving(outsider, 2.0), "a peer on another root must not see the daemon"
        run = subprocess.run(
            [sys.executable, str(REPO / "tools/python/examples/example_policy.py"), "--domain", domain,
             "--root", str(root), "--batches", "2", "--candidates", "2", "--budget-ms", "3000"],
            capture_output=True, text=True, timeout=120,
        )
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
        shutil.rmtree(short, ignore_errors=True)
    assert run.returncode == 0, f"example failed ({run.returncode}):\n{run.stdout}\n{run.stderr}"
    lines = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    assert [d["batch_seq"] for d in lines] == [1, 2]
    assert daemon.returncode == 0, daemon_log.read_text()
