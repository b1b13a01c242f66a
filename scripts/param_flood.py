"""Amplification check (issue 16, item 4): starts SITL_BINARY with its GCS link on PORT, sends
N PARAM_REQUEST_LISTs in a burst, and prints the datagrams that came back in the next 3 s and
the process's resident memory before and after, as `name: value` lines.

Usage: .venv/bin/python scripts/param_flood.py SITL_BINARY PORT N
"""

import os
import socket
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m  # noqa: E402

binary, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", port))
sock.settimeout(10)
p = subprocess.Popen([binary, "--udp", str(port), "--autopilot-port", str(port + 1)],
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def rss_kib():
    with open(f"/proc/{p.pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1])


try:
    # The vehicle is up when its first datagram (a heartbeat) arrives; it says where it is.
    _, vehicle = sock.recvfrom(4096)
    before = rss_kib()
    mav = m.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mav.param_request_list_encode(1, 1).pack(mav)
    for _ in range(n):
        sock.sendto(frame, vehicle)
    got = 0
    sock.settimeout(0.05)
    end = time.time() + 3.0
    while time.time() < end:
        try:
            sock.recv(4096)
            got += 1
        except socket.timeout:
            pass
    after = rss_kib()
    print(f"requests: {n}")
    print(f"datagrams_back_3s: {got}")
    print(f"rss_before_kib: {before}")
    print(f"rss_after_kib: {after}")
finally:
    p.terminate()
    p.wait()
