"""The policy link's datagrams as the autopilot receives them: a pretend autopilot (system 1,
component 191) talks to the vehicle's policy port and reads what comes back. Each state the
vehicle streams (HIL_STATE_QUATERNION) must arrive with its HIL_SENSOR in one datagram (issue
19: one sendto per state, not per frame), every frame of it whole. Usage:
policy_datagram_check.py PORT. Prints `packed_states: N` and `datagrams: M`; exits 1 when no
state came within the deadline or one came without its sensors."""

import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m  # noqa: E402

port = int(sys.argv[1])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.settimeout(0.2)
mav = m.MAVLink(None, srcSystem=1, srcComponent=191)
parser = m.MAVLink(None)
packed = 0
datagrams = 0
deadline = time.monotonic() + 60
next_heartbeat = 0.0
while packed < 20:
    now = time.monotonic()
    if now > deadline:
        print(f"packed_states: {packed}\ndatagrams: {datagrams}")
        sys.exit("no state with its HIL_SENSOR before the deadline")
    if now >= next_heartbeat:
        hb = mav.heartbeat_encode(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        sock.sendto(hb.pack(mav), ("127.0.0.1", port))
        next_heartbeat = now + 0.2
    try:
        data, _ = sock.recvfrom(65536)
    except socket.timeout:
        continue
    datagrams += 1
    types = [msg.get_type() for msg in parser.parse_buffer(data) or []]
    if "BAD_DATA" in types:
        sys.exit(f"a datagram with a cut or bad frame: {types}")
    if "HIL_STATE_QUATERNION" in types:
        if "HIL_SENSOR" not in types:
            sys.exit(f"a state without its HIL_SENSOR in the datagram: {types}")
        packed += 1
print(f"packed_states: {packed}\ndatagrams: {datagrams}")
