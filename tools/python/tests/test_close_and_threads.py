"""A client's ports are released by close() or its `with` block, not only when the object is
collected; one client may be used from several threads (each publish gets its own seq, a port is
created once, a worker thread may open one)."""

from __future__ import annotations

import sys
import threading
import time

import pytest

import weaver_client as wc


def test_close_frees_the_publisher_port_for_the_next_client(domain):
    policy = wc.WeaverClient(domain, node_name="policy")
    policy.output(wc.Stream.Batches)
    policy.input(wc.Stream.Decisions)
    policy.close()
    policy.close()  # idempotent
    # In the same process, while the first object is still alive.
    successor = wc.WeaverClient(domain, node_name="successor")
    successor.output(wc.Stream.Batches)


def test_a_closed_client_refuses_every_call(domain):
    with wc.WeaverClient(domain, node_name="camera") as camera:
        assert camera.publish_task(1, "reach", [0.5] * 8) == 1
        camera.input(wc.Stream.Status)
    with pytest.raises(wc.ClientClosed):
        camera.publish_task(2, "reach", [0.5] * 8)
    with pytest.raises(wc.ClientClosed):
        camera.receive_status(timeout_s=0)
    with pytest.raises(wc.ClientClosed):
        camera.output(wc.Stream.Frames)
    # The `with` block released the task port.
    wc.WeaverClient(domain, node_name="next").output(wc.Stream.Task)


def test_close_from_another_thread_ends_a_waiting_receive(domain):
    client = wc.WeaverClient(domain, node_name="watcher")
    client.input(wc.Stream.Status)
    outcome: list[BaseException | object] = []

    def wait() -> None:
        try:
            outcome.append(client.receive_status(timeout_s=30))
        except BaseException as e:  # noqa: BLE001 - the test inspects what the thread saw
            outcome.append(e)

    waiter = threading.Thread(target=wait)
    waiter.start()
    time.sleep(0.5)  # the receive is in its wait slices by now
    assert waiter.is_alive() and not outcome, outcome
    client.close()
    waiter.join(timeout=5)
    assert not waiter.is_alive(), "the receive kept waiting after close"
    assert len(outcome) == 1 and isinstance(outcome[0], wc.ClientClosed), outcome


def _publish_from_threads(client: wc.WeaverClient, threads: int, per_thread: int) -> tuple[list[int], list[BaseException]]:
    seqs: list[int] = []
    errors: list[BaseException] = []
    start = threading.Barrier(threads)
    lock = threading.Lock()

    def publish() -> None:
        try:
            start.wait()
            mine = [client.publish_task(1, "reach", [0.25] * 4) for _ in range(per_thread)]
            with lock:
                seqs.extend(mine)
        except BaseException as e:  # noqa: BLE001 - the test inspects what the threads saw
            with lock:
                errors.append(e)

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as the interpreter can
    try:
        workers = [threading.Thread(target=publish) for _ in range(threads)]
        for w in workers:
            w.start()
        for w in workers:
            w.join(timeout=60)
    finally:
        sys.setswitchinterval(interval)
    return seqs, errors


def test_threads_publishing_on_one_client_get_distinct_sequence_numbers(domain):
    # Signal handlers are another test's subject (a worker thread opening the first port).
    client = wc.WeaverClient(domain, node_name="threads", keep_signal_handlers=False)
    client.output(wc.Stream.Task)
    seqs, errors = _publish_from_threads(client, threads=4, per_thread=300)
    assert not errors, errors
    assert sorted(seqs) == list(range(1, 4 * 300 + 1))


def test_threads_racing_to_open_a_stream_share_its_one_port(domain):
    client = wc.WeaverClient(domain, node_name="racers", keep_signal_handlers=False)
    seqs, errors = _publish_from_threads(client, threads=4, per_thread=5)
    assert not errors, errors
    assert sorted(seqs) == list(range(1, 4 * 5 + 1))


def test_a_worker_thread_may_open_the_first_port(domain):
    client = wc.WeaverClient(domain, node_name="worker")  # main thread: handlers remembered
    errors: list[BaseException] = []

    def open_port() -> None:
        try:
            client.output(wc.Stream.Frames)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    worker = threading.Thread(target=open_port)
    worker.start()
    worker.join(timeout=30)
    assert not errors, errors
