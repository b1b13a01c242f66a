"""A ground station's geofence and rally-point checks of a running `sitl`, with pymavlink.

Usage: fence_check.py PORT CHECK [CHECK...]

Checks:
  prearm   arming with home outside an inclusion circle is refused with PX4's text; once the
           fence is cleared (MISSION_CLEAR_ALL) it is not present and arming succeeds.
  refused  a fence whose polygon has 2 vertices, and one whose vertex counts disagree, are
           refused (MISSION_ACK MAV_MISSION_ERROR / INVALID_PARAM1) with a STATUSTEXT naming
           the item and the field; the fence stored before stays.
  breach   an inclusion square of 40 m around home and a rally point 25 m north are uploaded
           (fence and rally plan types), GF_ACTION = 3; SYS_STATUS shows the fence present and
           healthy; arm, take off, DO_REPOSITION 80 m north (outside): the vehicle switches to
           Return with PX4's "Geofence violation" text, SYS_STATUS's GEOFENCE health bit clears,
           and the return lands at the rally point (closer than home), then disarms.
Prints `check NAME: ok` for each, or fails with what was expected and what was seen.
"""

import math
import os
import struct
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

m = mavutil.mavlink

PORT = int(sys.argv[1])
conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=255, source_component=190)
# STATUSTEXTs reassembled from their MAVLink 2 chunks (same `id`, `chunk_seq` 0, 1, ...).
TEXTS = []
_partial = {}
_last_hb = [0.0]

# Metres per degree of latitude on PX4's sphere (6 371 000 m); longitude scaled by cos(lat).
M_PER_DEG = 6_371_000.0 * math.pi / 180.0


def note(msg):
    if msg.get_type() != "STATUSTEXT":
        return
    text = msg.text
    _partial.setdefault(msg.id, "")
    _partial[msg.id] += text
    if len(text) < 50:
        TEXTS.append(_partial.pop(msg.id))


def recv(types=None, timeout=5.0, cond=None):
    """The next message of `types` meeting `cond` within `timeout` s (GCS heartbeat kept at
    1 Hz meanwhile), or None."""
    end = time.time() + timeout
    while time.time() < end:
        if time.time() - _last_hb[0] > 1.0:
            conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
            _last_hb[0] = time.time()
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        note(msg)
        if types is not None and msg.get_type() not in types:
            continue
        if cond is None or cond(msg):
            return msg
    return None


def wait_for(types, cond, timeout, what):
    msg = recv(types, timeout, cond)
    assert msg is not None, f"timed out after {timeout} s waiting for {what}; texts: {TEXTS[-10:]}"
    return msg


def int_field(v):
    """An int32 parameter value as PX4's bytewise encoding puts it in the float field."""
    return struct.unpack("<f", struct.pack("<i", v))[0]


def set_param(name, value, int_type=False):
    ptype = m.MAV_PARAM_TYPE_INT32 if int_type else m.MAV_PARAM_TYPE_REAL32
    field = int_field(value) if int_type else float(value)
    conn.mav.param_set_send(conn.target_system, conn.target_component, name.encode(), field, ptype)
    pv = wait_for(["PARAM_VALUE"], lambda p: p.param_id == name, 3, f"PARAM_VALUE {name}")
    assert pv.param_value == field, (name, pv)


def command(cmd, *params, timeout=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, cmd, 0, *p)
    ack = wait_for(["COMMAND_ACK"], lambda a: a.command == cmd, timeout, f"COMMAND_ACK {cmd}")
    return ack.result


def home():
    assert command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_HOME_POSITION) == m.MAV_RESULT_ACCEPTED
    h = wait_for(["HOME_POSITION"], None, 3, "HOME_POSITION")
    return h.latitude / 1e7, h.longitude / 1e7, h.altitude / 1000.0


def at(h, north_m, east_m):
    """degE7 latitude and longitude `north_m`, `east_m` from home `h` (small distances)."""
    lat = h[0] + north_m / M_PER_DEG
    lon = h[1] + east_m / (M_PER_DEG * math.cos(math.radians(h[0])))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def item(seq, t, cmd, p1, x, y, z=0.0):
    return m.MAVLink_mission_item_int_message(
        conn.target_system, conn.target_component, seq, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        cmd, 0, 1, p1, 0.0, 0.0, 0.0, x, y, z, t)


def square(h, half_m, cmd, count=4):
    pts = [(-half_m, -half_m), (half_m, -half_m), (half_m, half_m), (-half_m, half_m)]
    return [item(i, m.MAV_MISSION_TYPE_FENCE, cmd, count, *at(h, n, e)) for i, (n, e) in enumerate(pts)]


def upload(t, items):
    """The mission protocol's upload as QGroundControl runs it; returns the MISSION_ACK type."""
    conn.mav.mission_count_send(conn.target_system, conn.target_component, len(items), t)
    while True:
        req = wait_for(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                       lambda r: r.mission_type == t, 3, "the vehicle's next request")
        if req.get_type() == "MISSION_ACK":
            return req.type
        conn.mav.send(items[req.seq])


def download_count(t):
    conn.mav.mission_request_list_send(conn.target_system, conn.target_component, t)
    c = wait_for(["MISSION_COUNT"], lambda c: c.mission_type == t, 3, "MISSION_COUNT")
    return c.count


def texts_since(n):
    return TEXTS[n:]


def geofence_bits():
    st = wait_for(["SYS_STATUS"], None, 3, "SYS_STATUS")
    g = m.MAV_SYS_STATUS_GEOFENCE
    return (bool(st.onboard_control_sensors_present & g), bool(st.onboard_control_sensors_enabled & g),
            bool(st.onboard_control_sensors_health & g))


def is_vehicle_hb(x):
    return x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system


def armed(hb):
    return bool(hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)


def px4_mode(hb):
    return ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF)


def check_refused():
    h = home()
    fence = m.MAV_MISSION_TYPE_FENCE
    good = square(h, 40.0, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)
    assert upload(fence, good) == m.MAV_MISSION_ACCEPTED
    n = len(TEXTS)
    two = square(h, 40.0, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, count=2)[:2]
    r = upload(fence, two)
    assert r == m.MAV_MISSION_ERROR, f"2 vertices answered {r}"
    wait_for(None, lambda _: any(t.startswith("Geofence upload refused: item 0: param1 (vertex count)")
                                 for t in texts_since(n)), 3, "the refusal's STATUSTEXT")
    bad = square(h, 40.0, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)
    bad[2].param1 = 5
    r = upload(fence, bad)
    assert r == m.MAV_MISSION_INVALID_PARAM1, f"vertex counts 4, 4, 5, 4 answered {r}"
    wait_for(None, lambda _: any("item 2: param1" in t for t in texts_since(n)), 3, "item 2 named")
    assert download_count(fence) == 4, "the fence stored before is gone"
    conn.mav.mission_ack_send(conn.target_system, conn.target_component, m.MAV_MISSION_ACCEPTED, fence)


def check_prearm():
    h = home()
    fence = m.MAV_MISSION_TYPE_FENCE
    # An inclusion circle of 20 m, 100 m north: home is outside it.
    circle = [item(0, fence, m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 20.0, *at(h, 100.0, 0.0))]
    assert upload(fence, circle) == m.MAV_MISSION_ACCEPTED
    n = len(TEXTS)
    r = command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert r == m.MAV_RESULT_DENIED, f"arming outside the inclusion circle answered {r}"
    wait_for(None, lambda _: "Arming denied: Geofence violation: approaching or outside geofence"
             in texts_since(n), 3, "the pre-arm check's text")
    # Cleared, the vehicle arms (and is disarmed again).
    conn.mav.mission_clear_all_send(conn.target_system, conn.target_component, fence)
    ack = wait_for(["MISSION_ACK"], lambda a: a.mission_type == fence, 3, "MISSION_CLEAR_ALL's ACK")
    assert ack.type == m.MAV_MISSION_ACCEPTED, ack
    assert geofence_bits()[0] is False, "a cleared fence is not present"
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == m.MAV_RESULT_ACCEPTED


def check_breach():
    h = home()
    fence, rally = m.MAV_MISSION_TYPE_FENCE, m.MAV_MISSION_TYPE_RALLY
    assert upload(fence, square(h, 40.0, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)) == m.MAV_MISSION_ACCEPTED
    assert upload(rally, [item(0, rally, m.MAV_CMD_NAV_RALLY_POINT, 0, *at(h, 25.0, 0.0))]) \
        == m.MAV_MISSION_ACCEPTED
    assert geofence_bits() == (True, True, True), "a stored fence is present, enabled and healthy"
    set_param("GF_ACTION", 3, int_type=True)
    # The return climbs 7.5 m where it is, outside the fence (5 s at MPC_TKO_SPEED).
    set_param("RTL_RETURN_ALT", 10.0)
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert command(m.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == m.MAV_RESULT_ACCEPTED
    wait_for(["GLOBAL_POSITION_INT"], lambda g: g.relative_alt > 2200, 30, "the takeoff to 2.5 m")
    n = len(TEXTS)
    x, y = at(h, 80.0, 0.0)
    conn.mav.command_int_send(conn.target_system, conn.target_component, m.MAV_FRAME_GLOBAL,
                              m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan, x, y, h[2] + 2.5)
    ack = wait_for(["COMMAND_ACK"], lambda a: a.command == m.MAV_CMD_DO_REPOSITION, 3, "DO_REPOSITION's ACK")
    assert ack.result == m.MAV_RESULT_ACCEPTED, ack
    # PX4's AUTO.RTL: main mode 4, sub mode 5. SYS_STATUS at 10 Hz (SET_MESSAGE_INTERVAL) so
    # that one is seen while the vehicle is beyond the fence line: the return starts where the
    # breach was seen, on the line, and the vehicle's overshoot past it lasts about a second.
    assert command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_SYS_STATUS, 100_000) == m.MAV_RESULT_ACCEPTED
    # LOCAL_POSITION_NED at 20 Hz: the position seen with the mode switch (CURRENT_MODE) is at
    # most 50 ms (wall) old.
    assert command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000) \
        == m.MAV_RESULT_ACCEPTED
    seen = {"rtl": None, "unhealthy": False, "lp": None}

    def watch(x):
        if x.get_type() == "LOCAL_POSITION_NED":
            seen["lp"] = x
        # CURRENT_MODE goes out at the switch itself (HEARTBEAT only at 1 Hz).
        switched = (is_vehicle_hb(x) or x.get_type() == "CURRENT_MODE") and px4_mode(x) == (4, 5)
        if switched and seen["rtl"] is None:
            seen["rtl"] = seen["lp"]
        if x.get_type() == "SYS_STATUS" and not x.onboard_control_sensors_health & m.MAV_SYS_STATUS_GEOFENCE:
            seen["unhealthy"] = True
        return seen["rtl"] is not None and seen["unhealthy"]

    wait_for(None, watch, 60, f"the switch to Return and SYS_STATUS's GEOFENCE health bit clear: {seen}")
    lp = lp_switch = seen["rtl"]
    # At 5 m/s and --speed 2, 50 ms of wall time is 0.5 m; 3 m leaves room for a busy machine
    # (the unit test in sitl's core/fence.rs checks the place exactly, in simulated time).
    assert lp is not None and 37.0 < lp.x < 50.0, f"returned at {lp}; the fence is at 40 m"
    wait_for(None, lambda _: "Geofence violation: approaching or outside geofence" in texts_since(n), 3,
             "PX4's geofence violation text")
    wait_for(None, lambda x: is_vehicle_hb(x) and not armed(x), 90, "the return to land and disarm")
    lp = wait_for(["LOCAL_POSITION_NED"], None, 3, "LOCAL_POSITION_NED")
    d = math.hypot(lp.x - 25.0, lp.y)
    assert d < 2.0, f"landed at ({lp.x:.1f}, {lp.y:.1f}), {d:.1f} m from the rally point (25, 0)"
    assert texts_since(n).count("Geofence violation: approaching or outside geofence") == 1, texts_since(n)
    assert geofence_bits() == (True, True, True)
    print(f"fence_return_started_north_m: {lp_switch.x:.2f} m", flush=True)
    print(f"fence_landing_from_rally_m: {d:.2f} m", flush=True)


hb = conn.wait_heartbeat(timeout=10)
assert hb is not None, "no heartbeat from the vehicle in 10 s"
for name in sys.argv[2:]:
    globals()["check_" + name]()
    print(f"check {name}: ok", flush=True)
