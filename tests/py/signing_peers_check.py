"""Refused senders cannot push a signed ground station out of the vehicle's peer list.

Usage: signing_peers_check.py PORT KEYFILE N

The vehicle (`sitl --signing-key KEYFILE`, its ground-station partner port PORT) answers at
most 8 ground stations besides its partner, replacing the one heard longest ago. A ground
station with the key on its own socket (not the partner) says one signed heartbeat and is
answered; then N unsigned senders, each on its own socket, say one unsigned heartbeat each.
They are refused; the vehicle tells it (STATUSTEXT on the 1st, 2nd, 4th, 8th... refusal) and
the signed ground station, still a peer, must get the text of refusal N (a power of two):
a peer pushed out gets nothing more. Prints `name: value` figures.
"""

import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m  # noqa: E402

PORT = int(sys.argv[1])
with open(sys.argv[2]) as f:
    KEY = bytes.fromhex(f.read().strip())
N = int(sys.argv[3])

# The partner port: where the vehicle sends first; tells us the vehicle's address.
partner = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=254, source_component=190)
partner.setup_signing(KEY, sign_outgoing=True, link_id=1)
hb = partner.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
assert hb is not None, "no signed heartbeat from the vehicle"
vehicle = next(iter(partner.clients))

gs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
gs.bind(("127.0.0.1", 0))
gs.settimeout(0.2)


class Out:
    def __init__(self, sock):
        self.sock = sock

    def write(self, b):
        self.sock.sendto(b, vehicle)


mav = m.MAVLink(Out(gs), srcSystem=255, srcComponent=190)
mav.signing.secret_key = KEY
mav.signing.link_id = 0
mav.signing.sign_outgoing = True
mav.signing.timestamp = int((time.time() - 1420070400) * 100 * 1000)


def texts_until(needle, timeout):
    """Reads the signed ground station's socket until a STATUSTEXT containing `needle`."""
    end = time.time() + timeout
    while time.time() < end:
        try:
            data, _ = gs.recvfrom(4096)
        except socket.timeout:
            continue
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:
            continue
        for msg in msgs:
            if msg.get_type() == "STATUSTEXT" and needle in msg.text:
                return True
    return False


mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
# Answered: the vehicle's own frames reach this socket (any signed one will do).
end = time.time() + 10
answered = False
while time.time() < end and not answered:
    try:
        data, _ = gs.recvfrom(4096)
        answered = bool(mav.parse_buffer(data))
    except socket.timeout:
        pass
assert answered, "the signed ground station is not answered"
print("signed_peer_answered: 1")

senders = []
for i in range(N):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    rogue = m.MAVLink(Out(s), srcSystem=200, srcComponent=190)
    rogue.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
    senders.append(s)

got = texts_until(f"GCS link: {N} frames refused by signing", 15)
print(f"signed_peer_told_of_refusal_{N}: {int(got)}")
assert got, "the signed ground station was pushed out of the peer list by refused senders"
print("ok: 1")
