"""A ground station with the vehicle's signing key, with pymavlink over loopback UDP.

Usage: signing_check.py PORT KEYFILE [setup]

KEYFILE holds the 32-byte key as 64 hexadecimal characters (`sitl --signing-key KEYFILE`);
it is read here, never put on a command line. Listens as a ground station does
(`udpin:127.0.0.1:PORT`) with pymavlink's signing set up (`setup_signing`: it signs what it
sends and drops incoming frames that are unsigned or wrongly signed, so every message this
script sees proves the vehicle signs correctly). Then, on the one socket (so the vehicle reads
them in this order):
  1. a signed MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION), whose frame is kept; answered;
  2. an unsigned MAV_CMD_REQUEST_PROTOCOL_VERSION (519);
  3. a MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520) signed with another key;
  4. the frame of 1 sent again (a replay);
  5. a signed MAV_CMD_REQUEST_CAMERA_INFORMATION (521), the marker: once its answer is in,
     the vehicle has read 2-4, and none of them may have been answered.
With `setup` the vehicle starts without a key (no `--signing-key`) and is given KEYFILE's
key by an unsigned SETUP_SIGNING first (PX4's rule: the first one sets the key), then the
same checks run.
Prints `name: value` figures; fails if a figure is not what the vehicle must do.
"""

import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

m = mavutil.mavlink

PORT = int(sys.argv[1])
with open(sys.argv[2]) as f:
    KEY = bytes.fromhex(f.read().strip())
WRONG = bytes(b ^ 0x5A for b in KEY)

SETUP = len(sys.argv) > 3 and sys.argv[3] == "setup"

conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=255, source_component=190)
if SETUP:
    # Unsigned vehicle: hear it, then hand it the key as a ground station does over USB.
    first = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
    assert first is not None and not getattr(first, "_signed", False), "no unsigned heartbeat"
    stamp = int((time.time() - 1420070400) * 100 * 1000)
    conn.mav.setup_signing_send(1, 1, KEY, stamp)
conn.setup_signing(KEY, sign_outgoing=True, link_id=0)
TEXTS = []
ACKS = []
SEEN = set()


def recv(types, timeout, cond=None):
    end = time.time() + timeout
    while time.time() < end:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        t = msg.get_type()
        SEEN.add(t)
        if t == "STATUSTEXT":
            TEXTS.append(msg.text)
        if t == "COMMAND_ACK":
            ACKS.append(msg.command)
        if t in types and (cond is None or cond(msg)):
            return msg
    return None


def command(cmd, p1=0.0):
    return conn.mav.command_long_encode(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, 0)


def gcs_heartbeat():
    conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)


# The vehicle sends to the ground-station port before anyone talks: its heartbeat, signed
# (pymavlink now drops unsigned frames, so only a signed one is seen).
hb = recv(["HEARTBEAT"], 30)
assert hb is not None, "no (correctly signed) heartbeat from the vehicle"
assert hb._signed, "the heartbeat was not signed"
gcs_heartbeat()

# 1. signed, obeyed; its bytes kept for the replay
kept = command(m.MAV_CMD_REQUEST_MESSAGE, 148).pack(conn.mav)
conn.write(kept)
conn.mav.seq = (conn.mav.seq + 1) % 256
ack = recv(["COMMAND_ACK"], 10, lambda a: a.command == m.MAV_CMD_REQUEST_MESSAGE)
assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED, f"signed command not obeyed: {ack}"
if "AUTOPILOT_VERSION" not in SEEN:
    assert recv(["AUTOPILOT_VERSION"], 10) is not None, "no AUTOPILOT_VERSION for the signed request"
print("signed_command_obeyed: 1")

# 2. unsigned
conn.mav.signing.sign_outgoing = False
conn.mav.send(command(519))
conn.mav.signing.sign_outgoing = True
# 3. another key (pymavlink signs with whatever key it holds; put ours back at once)
conn.mav.signing.secret_key = WRONG
conn.mav.send(command(520))
conn.mav.signing.secret_key = KEY
# 4. replay
conn.write(kept)
# 5. the marker
conn.mav.send(command(521))
marker = recv(["COMMAND_ACK"], 10, lambda a: a.command == 521)
assert marker is not None, "no answer to the signed marker command"
refused_answered = [c for c in ACKS if c in (519, 520)]
replays_answered = ACKS.count(m.MAV_CMD_REQUEST_MESSAGE) - 1
print(f"refused_commands_answered: {len(refused_answered) + replays_answered}")
assert not refused_answered and replays_answered == 0, f"refused frames were answered: {ACKS}"

# The operator is told (on the 1st and 2nd refusal; the 3rd is not a power of two).
recv(["STATUSTEXT"], 5, lambda t: "2 frames refused by signing" in t.text)
told = [t for t in TEXTS if "frames refused by signing" in t]
print(f"refusal_texts: {len(told)}")
assert len(told) >= 2, f"texts: {TEXTS}"
print("ok: 1")
