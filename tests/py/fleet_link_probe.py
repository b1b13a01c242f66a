"""The shared fleet link as an autopilot sees it (`sitl --vehicles 3 --fleet-port PORT`): one
socket speaks for systems 1-3 (component 191, a heartbeat of each packed into one datagram, with
a frame of system 77, no vehicle of the fleet), and reads what comes back; once, it sends a
datagram of garbage. A second socket, a rogue, then speaks as system 2's autopilot. Usage:
fleet_link_probe.py PORT. Prints `systems_heard` (systems whose states came), `mixed_datagrams`
(datagrams holding the states of several systems), `bad_frames` and `rogue_received` (what the
rogue was sent); exits 1 when the states of the three systems did not come within the
deadline."""

import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m  # noqa: E402

port = int(sys.argv[1])
to = ("127.0.0.1", port)


def sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    return s


ours, rogue = sock(), sock()
links = {sys_id: m.MAVLink(None, srcSystem=sys_id, srcComponent=191) for sys_id in (1, 2, 3, 77)}
parser = m.MAVLink(None)


def heartbeats(systems):
    out = b""
    for sys_id in systems:
        mav = links[sys_id]
        out += mav.heartbeat_encode(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
    return out


states = {}
mixed = bad = 0
ours.sendto(b"\x55garbage, no frame", to)
deadline = time.monotonic() + 60
next_heartbeat = 0.0
while not (len(states) == 3 and min(states.values()) >= 10 and mixed >= 5):
    now = time.monotonic()
    if now > deadline:
        print(f"systems_heard: {len(states)}\nmixed_datagrams: {mixed}")
        sys.exit(f"the fleet's states did not come: {states}")
    if now >= next_heartbeat:
        ours.sendto(heartbeats((1, 2, 3, 77)), to)
        next_heartbeat = now + 0.2
    try:
        data = ours.recv(65536)
    except socket.timeout:
        continue
    systems = set()
    for msg in parser.parse_buffer(data) or []:
        if msg.get_type() == "BAD_DATA":
            bad += 1
        elif msg.get_type() == "HIL_STATE_QUATERNION":
            s = msg.get_srcSystem()
            systems.add(s)
            states[s] = states.get(s, 0) + 1
    mixed += len(systems) > 1

# The rogue, as system 2's autopilot, while ours still talks: refused, never answered.
rogue_received = 0
end = time.monotonic() + 1.0
while time.monotonic() < end:
    ours.sendto(heartbeats((1, 2, 3)), to)
    rogue.sendto(heartbeats((2,)), to)
    try:
        rogue.recv(65536)
        rogue_received += 1
    except socket.timeout:
        pass
print(f"systems_heard: {len(states)}")
print(f"mixed_datagrams: {mixed}")
print(f"bad_frames: {bad}")
print(f"rogue_received: {rogue_received}")
