"""contract.wait: the lockstep peers' wait (spin, then sleep in poll)."""
import select
import socket
import threading
import time

import pytest

from contract.wait import wait_readable


@pytest.fixture()
def pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    poller = select.poll()
    poller.register(rx, select.POLLIN)
    yield rx, tx, poller
    rx.close()
    tx.close()


@pytest.mark.parametrize("spin_s", [0.0, 0.001])
def test_a_queued_datagram_is_ready_at_once(pair, spin_s):
    rx, tx, poller = pair
    tx.sendto(b"x", rx.getsockname())
    ready = wait_readable(poller, 5.0, spin_s)
    assert ready == [(rx.fileno(), select.POLLIN)]
    assert rx.recv(10) == b"x"


def test_nothing_comes_empty_after_the_whole_timeout_not_just_the_spin(pair):
    _, _, poller = pair
    t0 = time.perf_counter()
    assert wait_readable(poller, 0.05, spin_s=0.005) == []
    assert time.perf_counter() - t0 >= 0.049   # the spin is part of the timeout, not all of it


def test_a_datagram_after_the_spin_wakes_the_sleeping_poll(pair):
    rx, tx, poller = pair
    sender = threading.Timer(0.05, lambda: tx.sendto(b"late", rx.getsockname()))
    sender.start()
    try:
        ready = wait_readable(poller, 10.0, spin_s=0.001)   # spins 1 ms, then sleeps
    finally:
        sender.join()
    assert ready and rx.recv(10) == b"late"
