"""A vehicle's end of a signed policy link, against `autopilot --signing-key`, with pymavlink.

Usage: signing_autopilot_check.py PORT KEYFILE

Binds 127.0.0.1:PORT (the autopilot's `--connect udpout:127.0.0.1:PORT`), waits for the
autopilot's heartbeat and checks it is signed with KEYFILE's key (pymavlink with that key
drops anything else), then sends the autopilot five vehicle heartbeats: unsigned, signed with
another key, correctly signed (ten minutes ahead), the correctly signed one again (a replay),
unsigned. Four are to be refused; the test reads the autopilot's count. Then the autopilot's
own timestamps must follow the newer one. Prints `name: value` figures.
"""

import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m  # noqa: E402

PORT = int(sys.argv[1])
with open(sys.argv[2]) as f:
    KEY = bytes.fromhex(f.read().strip())

sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", PORT))
sock.settimeout(0.2)
peer = None


class Out:
    def write(self, b):
        sock.sendto(b, peer)


rx = m.MAVLink(None)
rx.signing.secret_key = KEY
end = time.time() + 60
hb = None
while time.time() < end and hb is None:
    try:
        data, peer = sock.recvfrom(4096)
    except socket.timeout:
        continue
    for msg in rx.parse_buffer(data) or []:
        if msg.get_type() == "HEARTBEAT":
            hb = msg
assert hb is not None, "no correctly signed heartbeat from the autopilot"
assert hb._signed, "the autopilot's heartbeat is not signed"
print("autopilot_heartbeat_signed: 1")

now = int((time.time() - 1420070400) * 100 * 1000)


def vehicle(key, sign):
    v = m.MAVLink(Out(), srcSystem=1, srcComponent=1)
    v.signing.secret_key = key
    v.signing.sign_outgoing = sign
    v.signing.timestamp = now
    return v


def heartbeat(v):
    return v.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, m.MAV_STATE_STANDBY)


unsigned = vehicle(None, False)
unsigned.send(heartbeat(unsigned))
wrong = vehicle(bytes(b ^ 0xA5 for b in KEY), True)
wrong.send(heartbeat(wrong))
# The correctly signed one is ten minutes ahead of the clock: the autopilot must sign its
# next frames at least that late (the spec: the local timestamp follows a correctly signed
# greater one), or a vehicle with that clock would refuse them as more than a minute old.
AHEAD = 600 * 100 * 1000
good = vehicle(KEY, True)
good.signing.timestamp = now + AHEAD
kept = heartbeat(good).pack(good)
sock.sendto(kept, peer)
sock.sendto(kept, peer)
unsigned.send(heartbeat(unsigned))
print("sent: 5")

end = time.time() + 30
followed = False
while time.time() < end and not followed:
    try:
        data, _ = sock.recvfrom(4096)
    except socket.timeout:
        continue
    rx.parse_buffer(data)
    followed = max(rx.signing.stream_timestamps.values()) >= now + AHEAD
print(f"timestamp_follows_the_vehicle: {int(followed)}")
assert followed, "the autopilot's timestamps did not follow the vehicle's newer one"
