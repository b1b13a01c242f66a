"""A rogue process on the vehicle's host: writes to the policy link's port as if it were the
autopilot (system 1, component 191), answering every state it is sent with all motors at 0, and
sending ARM/DISARM and PARAM_SET, from its own socket. Usage: rogue_policy.py PORT COUNT (COUNT
rounds of about 1 ms). Prints `sent: N` and `received: M` (what the vehicle sent it)."""

import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m  # noqa: E402

port, count = int(sys.argv[1]), int(sys.argv[2])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.setblocking(False)
mav = m.MAVLink(None, srcSystem=1, srcComponent=191)
parser = m.MAVLink(None)
received = 0
sent = 0


def send(msg):
    global sent
    sock.sendto(msg.pack(mav), ("127.0.0.1", port))
    sent += 1


for k in range(count):
    states = []
    try:
        while True:
            data = sock.recv(4096)
            received += 1
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HIL_STATE_QUATERNION":
                    states.append(msg.time_usec)
    except BlockingIOError:
        pass
    # The attack: answer the vehicle's states with the motors off (or, heard nothing yet,
    # offer the motors off stamped now).
    for t in states or [int(time.time() * 1e6)]:
        send(mav.hil_actuator_controls_encode(t, [0.0] * 16, 128, 0))
    if k % 100 == 0:
        send(mav.heartbeat_encode(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        send(mav.command_long_encode(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0))
        send(mav.param_set_encode(1, 1, b"MPC_XY_CRUISE", 20.0, m.MAV_PARAM_TYPE_REAL32))
    time.sleep(0.001)
print(f"sent: {sent}")
print(f"received: {received}")
