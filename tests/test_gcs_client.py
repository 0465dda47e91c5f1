"""The harness's ground station (``mpflight.gcs_client.GcsClient``): it keeps what a burst of
telemetry brings while it is not polling (a stalled test process on a loaded machine)."""
from __future__ import annotations

import socket
import sys
from pathlib import Path

from pymavlink.dialects.v20 import common as M

import contract.mavlink as contract
from mpflight.gcs_client import RECEIVE_BUFFER_BYTES, GcsClient

#: kernel bytes a small datagram takes in a receive buffer (its payload plus the sk_buff; about
#: 1 KiB for these ATTITUDE frames on Linux): the burst is sized to fill half the buffer
DATAGRAM_COST_BYTES = 2048


def _kernel_cap() -> int:
    """net.core.rmem_max: the largest receive buffer an unprivileged socket gets (bytes)."""
    path = Path("/proc/sys/net/core/rmem_max")
    return int(path.read_text()) if path.exists() else RECEIVE_BUFFER_BYTES


def assert_receive_buffer(sock: socket.socket) -> None:
    """``sock`` has the receive buffer the GCS client asks for, or the kernel's cap."""
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    want = min(RECEIVE_BUFFER_BYTES, _kernel_cap())
    if sys.platform.startswith("linux"):
        # Linux reports twice the size set (its bookkeeping share); a socket left at the
        # default reports net.core.rmem_default, at most the cap: below twice it
        assert got == 2 * want
    else:
        assert got >= want


def test_the_receive_buffer_is_as_large_as_asked_or_the_kernel_allows():
    client = GcsClient()
    try:
        assert_receive_buffer(client.sock)
    finally:
        client.close()


def test_a_burst_sent_while_the_client_is_not_polling_is_all_received():
    client = GcsClient()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # sized from the buffer asked for, not the one got: beyond a default buffer's share
    burst = min(RECEIVE_BUFFER_BYTES, _kernel_cap()) // DATAGRAM_COST_BYTES
    try:
        vehicle.bind((contract.LOOPBACK, 0))
        mav = M.MAVLink(None, srcSystem=contract.SYSTEM_ID, srcComponent=1)
        for k in range(burst):      # all sent before the client reads one
            vehicle.sendto(mav.attitude_encode(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav),
                           client.address)
        received = []
        while True:
            batch = client.poll(0.05)
            if not batch:
                break
            received += batch
        assert [m.time_boot_ms for m in received] == list(range(burst))
        print(f"burst of {burst} datagrams, all received")
    finally:
        vehicle.close()
        client.close()
