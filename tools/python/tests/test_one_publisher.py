"""Each stream admits one publisher process, as in Rust (shm_types PublisherTaken): iceoryx2 0.10's
subscriber reads its lowest connection first, so a second publisher that kept its queue full was the
only one the daemon read. A second one is refused; a publisher killed with SIGKILL is cleaned up, so
its restarted successor gets the port."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

import weaver_client as wc


def test_a_second_publisher_on_a_stream_is_refused(domain):
    policy = wc.WeaverClient(domain, node_name="policy")
    policy.output(wc.Stream.Batches)
    tool = wc.WeaverClient(domain, node_name="tool")
    with pytest.raises(wc.PublisherTaken, match="Batches stream already has its one publisher") as err:
        tool.output(wc.Stream.Batches)
    assert err.value.stream is wc.Stream.Batches
    # Other streams and subscribing are not affected.
    tool.output(wc.Stream.Frames)
    tool.input(wc.Stream.Batches)


def test_a_publisher_killed_with_sigkill_is_replaced_by_its_restart(domain):
    peer = textwrap.dedent(
        f"""
        import sys, time
        import weaver_client as wc
        camera = wc.WeaverClient({domain!r}, node_name="camera")
        camera.output(wc.Stream.Frames)
        print("ready", flush=True)
        time.sleep(120)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", peer], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with pytest.raises(wc.PublisherTaken):
            wc.WeaverClient(domain, node_name="second").output(wc.Stream.Frames)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    # The restarted camera (a new process, here a new client) takes over the dead one's port.
    restarted = wc.WeaverClient(domain, node_name="camera")
    restarted.output(wc.Stream.Frames)
