"""A ground station's checks of a running `sitl`, with pymavlink over loopback UDP.

Usage: sitl_gcs_check.py PORT CHECK [CHECK...]

Listens as a ground station does (`udpin:127.0.0.1:PORT`), waits for the vehicle's heartbeat,
then runs each named check; prints `check NAME: ok` or fails with an assertion naming what was
expected and what was seen. Checks: heartbeat, telemetry, params, mission, unsupported,
prearm, takeoff_land, qgc_takeoff, reposition, long_text, services, kill_fall, rtl, gcs_loss, malformed,
fleet_home (needs `sitl --vehicles 2`), qgc_setup, qgc_plan, orbit.
"""

import math
import re
import os
import socket
import struct
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

m = mavutil.mavlink

PORT = int(sys.argv[1])
conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=255, source_component=190)
TEXTS = []


def recv(types, timeout=5.0, cond=None):
    end = time.time() + timeout
    while time.time() < end:
        msg = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            TEXTS.append(msg.text)
        if cond is None or cond(msg):
            return msg
    return None


def int_field(v):
    """An int32 parameter value as PX4's bytewise encoding puts it in the float field."""
    return struct.unpack("<f", struct.pack("<i", v))[0]


def field_int(f):
    """The int32 a bytewise-encoded float field carries."""
    return struct.unpack("<i", struct.pack("<f", f))[0]


def gcs_heartbeat():
    conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)


def pump(seconds):
    """Keeps the link alive (GCS heartbeat at 1 Hz) while time passes; returns messages."""
    out = []
    end = time.time() + seconds
    last = 0.0
    while time.time() < end:
        if time.time() - last > 1.0:
            gcs_heartbeat()
            last = time.time()
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None:
            if msg.get_type() == "STATUSTEXT":
                TEXTS.append(msg.text)
            out.append(msg)
    return out


def command(cmd, *params, timeout=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, cmd, 0, *p)
    ack = recv("COMMAND_ACK", timeout, lambda a: a.command == cmd)
    assert ack is not None, f"no COMMAND_ACK for command {cmd}"
    return ack.result


def wait_for(pred, timeout, what):
    end = time.time() + timeout
    last = 0.0
    while time.time() < end:
        if time.time() - last > 1.0:
            gcs_heartbeat()
            last = time.time()
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            TEXTS.append(msg.text)
        if pred(msg):
            return msg
    raise AssertionError(f"timed out after {timeout} s waiting for {what}; texts: {TEXTS[-8:]}")


def rel_alt(msg):
    return msg.relative_alt / 1000.0


def armed(hb):
    return bool(hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)


def check_heartbeat():
    hb = recv("HEARTBEAT", 5, lambda h: h.get_srcSystem() == conn.target_system)
    assert hb is not None, "no heartbeat"
    assert hb.type == m.MAV_TYPE_QUADROTOR, hb
    assert hb.autopilot == m.MAV_AUTOPILOT_PX4, hb
    assert hb.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hb
    assert not armed(hb), hb
    assert hb.system_status == m.MAV_STATE_STANDBY, hb
    main_mode = (hb.custom_mode >> 16) & 0xFF
    sub_mode = (hb.custom_mode >> 24) & 0xFF
    assert (main_mode, sub_mode) == (4, 3), f"expected AUTO.LOITER (4, 3), got {(main_mode, sub_mode)}"
    assert hb.get_srcComponent() == 1
    # AUTOPILOT_VERSION on request.
    assert command(m.MAV_CMD_REQUEST_MESSAGE, 148) == m.MAV_RESULT_ACCEPTED
    av = recv("AUTOPILOT_VERSION", 3)
    assert av is not None, "no AUTOPILOT_VERSION"
    for cap in ("MAVLINK2", "MISSION_INT", "COMMAND_INT", "PARAM_ENCODE_BYTEWISE"):
        assert av.capabilities & getattr(m, "MAV_PROTOCOL_CAPABILITY_" + cap), cap
    assert av.uid != 0


def attitude_interval_ms(n):
    """The mean interval of the next `n` ATTITUDE messages on the vehicle's own clock
    (time_boot_ms), so a slow test machine does not change the figure."""
    stamps = []
    wait_for(lambda x: x.get_type() == "ATTITUDE" and stamps.append(x.time_boot_ms) is None
             and len(stamps) >= n, 30, f"{n} ATTITUDE messages")
    return (stamps[-1] - stamps[0]) / (len(stamps) - 1)


def check_telemetry():
    wanted = {"ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
              "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS", "EXTENDED_SYS_STATE", "BATTERY_STATUS",
              "HOME_POSITION", "MISSION_CURRENT"}
    seen = set()
    wait_for(lambda x: seen.add(x.get_type()) is None and wanted <= seen, 30,
             f"every stream of {sorted(wanted)}")
    # PX4's normal-mode rate: ATTITUDE at 15 Hz (67 ms).
    dt = attitude_interval_ms(16)
    assert 55 <= dt <= 80, f"ATTITUDE every {dt:.0f} ms, expected 67 (15 Hz)"
    ss = recv("SYS_STATUS", 3)
    # No extended sensors and no battery fault (not the dialect's defaults).
    assert ss.onboard_control_sensors_present_extended == 0, ss
    bs = recv("BATTERY_STATUS", 5)
    assert bs is not None and bs.fault_bitmask == 0, bs
    assert ss.onboard_control_sensors_health & m.MAV_SYS_STATUS_PREARM_CHECK, "pre-arm check bit not healthy"
    assert ss.voltage_battery > 10000, ss
    gp = recv("GLOBAL_POSITION_INT", 3)
    assert abs(gp.lat / 1e7 - 47.397742) < 1e-3 and abs(gp.lon / 1e7 - 8.545594) < 1e-3, gp
    es = recv("EXTENDED_SYS_STATE", 3)
    assert es.landed_state == m.MAV_LANDED_STATE_ON_GROUND, es
    # SET_MESSAGE_INTERVAL changes a rate: ATTITUDE at 50 Hz.
    assert command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20000) == m.MAV_RESULT_ACCEPTED
    attitude_interval_ms(3)  # the ones already on their way at the old rate
    dt = attitude_interval_ms(50)
    assert 15 <= dt <= 25, f"ATTITUDE every {dt:.0f} ms after asking for 20 (50 Hz)"
    assert command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0) == m.MAV_RESULT_ACCEPTED


def check_params():
    conn.mav.param_request_list_send(conn.target_system, conn.target_component)
    got = {}
    count = None
    end = time.time() + 10
    while time.time() < end and (count is None or len(got) < count):
        p = recv("PARAM_VALUE", 2)
        if p is None:
            break
        count = p.param_count
        got[p.param_index] = (p.param_id, p.param_value)
    assert count and len(got) == count, f"got {len(got)} of {count} parameters"
    names = {v[0]: v[1] for v in got.values()}
    assert "MIS_TAKEOFF_ALT" in names and "COM_DL_LOSS_T" in names and "MPC_XY_P" in names, sorted(names)
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"MIS_TAKEOFF_ALT", 4.0,
                            m.MAV_PARAM_TYPE_REAL32)
    p = recv("PARAM_VALUE", 3, lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert p is not None and abs(p.param_value - 4.0) < 1e-6, p
    # Out of range: answered with the value in force.
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"MIS_TAKEOFF_ALT", -3.0,
                            m.MAV_PARAM_TYPE_REAL32)
    p = recv("PARAM_VALUE", 3, lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert p is not None and abs(p.param_value - 4.0) < 1e-6, p
    conn.mav.param_request_read_send(conn.target_system, conn.target_component, b"MIS_TAKEOFF_ALT", -1)
    p = recv("PARAM_VALUE", 3, lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert p is not None and abs(p.param_value - 4.0) < 1e-6, p
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"MIS_TAKEOFF_ALT", 2.5,
                            m.MAV_PARAM_TYPE_REAL32)
    recv("PARAM_VALUE", 3, lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    # Integers bytewise, as PX4 sends them: BAT1_N_CELLS is 4 (not 1082130432, the bytes of 4.0f).
    ints = {v[0]: field_int(v[1]) for v in got.values()}
    assert ints["BAT1_N_CELLS"] == 4 and ints["NAV_DLL_ACT"] == 0, ints
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"NAV_DLL_ACT", int_field(2),
                            m.MAV_PARAM_TYPE_INT32)
    p = recv("PARAM_VALUE", 3, lambda p: p.param_id == "NAV_DLL_ACT")
    assert p is not None and p.param_type == m.MAV_PARAM_TYPE_INT32 and field_int(p.param_value) == 2, p
    # A write of the wrong type is refused as PX4 refuses it: a STATUSTEXT, no PARAM_VALUE.
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"NAV_DLL_ACT", 3.0,
                            m.MAV_PARAM_TYPE_REAL32)
    t = recv("STATUSTEXT", 3, lambda t: "mismatch" in t.text)
    assert t is not None, TEXTS
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"NAV_DLL_ACT", int_field(0),
                            m.MAV_PARAM_TYPE_INT32)
    p = recv("PARAM_VALUE", 3, lambda p: p.param_id == "NAV_DLL_ACT")
    assert p is not None and field_int(p.param_value) == 0, p
    # AUTOPILOT_VERSION says so.
    conn.mav.command_long_send(conn.target_system, conn.target_component,
                               m.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    v = recv("AUTOPILOT_VERSION", 3)
    assert v is not None and v.capabilities & m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, v
    assert not v.capabilities & m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST, v
    # The build's git hash where PX4 puts its own, as QGroundControl reads it (bytes reversed).
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.abspath(__file__)))
    # PX4's layout: the whole hash in middleware_custom_version; in flight_custom_version the
    # hash's first 10 hex digits and, in bytes 2, 1, 0, the vendor version QGC shows (0.1.0).
    full = bytes(v.middleware_custom_version)[::-1].hex()
    shown = bytes(v.flight_custom_version)[::-1].hex()
    if head.returncode == 0:
        assert full == head.stdout.strip()[:16], (full, head.stdout)
        assert shown[:10] == head.stdout.strip()[:10], (shown, head.stdout)
    cv = v.flight_custom_version
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    with open(os.path.join(root, "Cargo.toml")) as f:
        ours = re.search(r'^version = "(\d+)\.(\d+)\.(\d+)"', f.read(), re.M).groups()
    assert (cv[2], cv[1], cv[0]) == tuple(int(x) for x in ours), (cv, ours)
    for cap in (m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET, m.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION,
                m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT, m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT):
        assert v.capabilities & cap, (cap, v.capabilities)
    assert (v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF) == (1, 15), v


def all_params():
    conn.mav.param_request_list_send(conn.target_system, conn.target_component)
    got = {}
    count = None
    end = time.time() + 15
    while time.time() < end and (count is None or len(got) < count):
        p = recv("PARAM_VALUE", 2)
        if p is None:
            break
        count = p.param_count
        got[p.param_id] = p
    assert count and len(got) == count, f"got {len(got)} of {count} parameters"
    return got


# The parameters QGroundControl's PX4 plugin reads without checking that they exist (a missing
# one is reported as "Parameters are missing from firmware"): its setup pages
# (src/AutoPilotPlugins/PX4/: Airframe, Sensors, Radio, Flight Modes, Power, Safety, Tuning) and
# its toolbar indicators (src/FirmwarePlugin/PX4/PX4*Indicator.qml).
QGC_READS = (
    "SYS_AUTOSTART SYS_AUTOCONFIG MAV_SYS_ID CAL_ACC0_ID CAL_GYRO0_ID CAL_MAG0_ID CAL_MAG1_ID "
    "CAL_MAG2_ID CAL_MAG0_ROT CAL_MAG1_ROT CAL_MAG2_ROT SENS_BOARD_ROT SENS_DPRES_OFF COM_RC_IN_MODE "
    "RC_MAP_ROLL RC_MAP_PITCH RC_MAP_YAW RC_MAP_THROTTLE RC_MAP_FLAPS RC_MAP_AUX1 RC_MAP_AUX2 "
    "RC_MAP_PARAM1 RC_MAP_PARAM2 RC_MAP_PARAM3 RC_MAP_PAY_SW RC_MAP_FLTMODE RC_MAP_ARM_SW "
    "RC_MAP_GEAR_SW RC_MAP_KILL_SW RC_MAP_LOITER_SW RC_MAP_OFFB_SW RC_MAP_RETURN_SW RC_ARMSWITCH_TH "
    "RC_GEAR_TH RC_KILLSWITCH_TH RC_LOITER_TH RC_OFFB_TH RC_RETURN_TH "
    + " ".join(f"COM_FLTMODE{k}" for k in range(1, 7)) + " "
    + " ".join(f"RC{c}_{f}" for c in range(1, 19) for f in ("MIN", "MAX", "TRIM", "REV")) + " "
    "BAT1_SOURCE BAT1_N_CELLS BAT1_V_CHARGED BAT1_V_EMPTY SDLOG_MODE GF_ACTION GF_MAX_HOR_DIST "
    "GF_MAX_VER_DIST RTL_LAND_DELAY COM_LOW_BAT_ACT NAV_RCL_ACT NAV_DLL_ACT COM_DISARM_LAND CP_DIST "
    "BAT_LOW_THR BAT_CRIT_THR BAT_EMERGEN_THR COM_RC_LOSS_T COM_DL_LOSS_T RTL_RETURN_ALT "
    "RTL_DESCEND_ALT MC_ROLLRATE_K MC_ROLLRATE_I MC_ROLLRATE_D MC_PITCHRATE_K MC_PITCHRATE_I "
    "MC_PITCHRATE_D MC_YAWRATE_K MC_YAWRATE_I MC_ROLL_P MC_PITCH_P MC_YAW_P MPC_XY_VEL_P_ACC "
    "MPC_XY_VEL_I_ACC MPC_XY_VEL_D_ACC MPC_Z_VEL_P_ACC MPC_Z_VEL_I_ACC MPC_Z_VEL_D_ACC MPC_XY_P MPC_Z_P"
).split()


def check_qgc_setup():
    got = all_params()
    missing = [n for n in QGC_READS if n not in got]
    assert not missing, f"QGroundControl would report missing parameters: {missing}"
    # Types as PX4 has them (QGC builds its facts from PARAM_VALUE's type).
    for n in ("SYS_AUTOSTART", "CAL_ACC0_ID", "COM_RC_IN_MODE", "RC_MAP_ROLL", "COM_FLTMODE1", "COM_DL_LOSS_T"):
        assert got[n].param_type == m.MAV_PARAM_TYPE_INT32, (n, got[n])
    for n in ("SENS_DPRES_OFF", "RC1_MIN", "RC_OFFB_TH", "MC_ROLLRATE_K"):
        assert got[n].param_type == m.MAV_PARAM_TYPE_REAL32, (n, got[n])
    v = {n: (field_int(p.param_value) if p.param_type == m.MAV_PARAM_TYPE_INT32 else p.param_value)
         for n, p in got.items()}
    # QGC's setupComplete() of each page, on a PX4 x500 SITL's values.
    assert v["SYS_AUTOSTART"] == 4001, "Airframe page incomplete"
    assert v["CAL_GYRO0_ID"] == 1310988 and v["CAL_ACC0_ID"] == 1310988 and v["CAL_MAG0_ID"] == 197388, \
        "Sensors page incomplete"
    assert v["COM_RC_IN_MODE"] == 1, "Radio page requires setup"
    assert v["BAT1_SOURCE"] == 0 and v["BAT1_N_CELLS"] != 0 and v["BAT1_V_CHARGED"] != 0 and v["BAT1_V_EMPTY"] != 0, \
        "Power page incomplete"
    assert v["MAV_SYS_ID"] == conn.target_system, v["MAV_SYS_ID"]
    assert [v[f"COM_FLTMODE{k}"] for k in range(1, 7)] == [-1] * 6
    assert (v["RTL_RETURN_ALT"], v["RTL_DESCEND_ALT"], v["COM_LOW_BAT_ACT"]) == (30.0, 10.0, 3)
    # A device id beyond f32's exact integers (2^24) is stored and served exactly.
    big = 0x7A00_1234
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"CAL_MAG2_ID", int_field(big),
                            m.MAV_PARAM_TYPE_INT32)
    p = recv("PARAM_VALUE", 3, lambda p: p.param_id == "CAL_MAG2_ID")
    assert p is not None and field_int(p.param_value) == big, p


def mission_items(n=3):
    items = []
    lat0, lon0 = 47.397742, 8.545594
    for i in range(n):
        items.append(m.MAVLink_mission_item_int_message(
            conn.target_system, conn.target_component, i, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            m.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 2.0, 1.5, 0.0,
            int((lat0 + 1e-4 * (i + 1)) * 1e7), int(lon0 * 1e7), 5.0 + i, m.MAV_MISSION_TYPE_MISSION))
    return items


def upload(items):
    conn.mav.mission_count_send(conn.target_system, conn.target_component, len(items),
                                m.MAV_MISSION_TYPE_MISSION)
    while True:
        req = recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 3)
        assert req is not None, "vehicle stopped asking for items"
        if req.get_type() == "MISSION_ACK":
            return req.type
        conn.mav.send(items[req.seq])


def download():
    conn.mav.mission_request_list_send(conn.target_system, conn.target_component, m.MAV_MISSION_TYPE_MISSION)
    cnt = recv("MISSION_COUNT", 3)
    assert cnt is not None, "no MISSION_COUNT"
    out = []
    for i in range(cnt.count):
        conn.mav.mission_request_int_send(conn.target_system, conn.target_component, i, m.MAV_MISSION_TYPE_MISSION)
        it = recv("MISSION_ITEM_INT", 3, lambda x, i=i: x.seq == i)
        assert it is not None, f"no item {i}"
        out.append(it)
    conn.mav.mission_ack_send(conn.target_system, conn.target_component, m.MAV_MISSION_ACCEPTED,
                              m.MAV_MISSION_TYPE_MISSION)
    return out


def check_mission():
    items = mission_items(3)
    assert upload(items) == m.MAV_MISSION_ACCEPTED
    got = download()
    assert len(got) == 3
    for a, b in zip(items, got):
        assert (a.x, a.y, a.command) == (b.x, b.y, b.command), (a, b)
        assert abs(a.z - b.z) < 1e-4 and abs(a.param2 - b.param2) < 1e-6
    mc = recv("MISSION_CURRENT", 3)
    assert mc is not None and mc.seq == 0, mc
    # A bad upload (unknown command) is refused and leaves the old mission in place.
    bad = mission_items(2)
    bad[1].command = 31000
    assert upload(bad) != m.MAV_MISSION_ACCEPTED
    assert len(download()) == 3
    conn.mav.mission_clear_all_send(conn.target_system, conn.target_component, m.MAV_MISSION_TYPE_MISSION)
    ack = recv("MISSION_ACK", 3)
    assert ack is not None and ack.type == m.MAV_MISSION_ACCEPTED, ack
    assert len(download()) == 0


def check_unsupported():
    assert command(m.MAV_CMD_DO_SET_SERVO, 1, 1500) == m.MAV_RESULT_UNSUPPORTED
    conn.mav.command_int_send(conn.target_system, conn.target_component, 0, m.MAV_CMD_DO_SET_SERVO, 0, 0,
                              1, 1500, 0, 0, 0, 0, 0)
    ack = recv("COMMAND_ACK", 3, lambda a: a.command == m.MAV_CMD_DO_SET_SERVO)
    assert ack is not None and ack.result == m.MAV_RESULT_UNSUPPORTED


def check_prearm():
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"SYS_FAILURE_EN", int_field(1),
                            m.MAV_PARAM_TYPE_INT32)
    recv("PARAM_VALUE", 3, lambda p: p.param_id == "SYS_FAILURE_EN")
    # MAV_CMD_INJECT_FAILURE: unit GPS (3), type OFF (1).
    assert command(420, 3, 1) == m.MAV_RESULT_ACCEPTED
    TEXTS.clear()
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_DENIED
    pump(0.5)
    assert any("Arming denied" in t for t in TEXTS), TEXTS
    ss = recv("SYS_STATUS", 3)
    assert not ss.onboard_control_sensors_health & m.MAV_SYS_STATUS_PREARM_CHECK
    assert command(420, 3, 0) == m.MAV_RESULT_ACCEPTED
    hb = recv("HEARTBEAT", 3, lambda h: h.get_srcSystem() == conn.target_system)
    assert not armed(hb)


def takeoff():
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and abs(rel_alt(x) - 2.5) < 0.3, 30,
             "the take-off altitude MIS_TAKEOFF_ALT (2.5 m)")


def check_qgc_takeoff():
    """QGroundControl's Takeoff slider, as PX4 answers it: NAV_TAKEOFF with the height AMSL in
    param7 while disarmed switches to Takeoff mode; QGC arms once it is accepted, and the vehicle
    climbs to that height."""
    g = wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT", 5, "a position")
    home_amsl_m = (g.alt - g.relative_alt) / 1000.0
    assert command(m.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                   home_amsl_m + 6.0) == m.MAV_RESULT_ACCEPTED
    hb = wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system
                  and (x.custom_mode >> 16) & 0xFF == 4 and (x.custom_mode >> 24) & 0xFF == 2, 5,
                  "AUTO.TAKEOFF in the heartbeat")
    assert not armed(hb), hb
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and abs(rel_alt(x) - 6.0) < 0.3, 40,
             "the height of the takeoff command (6 m)")
    assert command(m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system and not armed(x), 60,
             "landing and auto-disarm")


def check_reposition():
    """DO_REPOSITION as QGroundControl's "change altitude" and MAVSDK send it: COMMAND_INT with
    x = y = INT32_MAX (position not given: stay here), z the altitude AMSL, param4 the yaw in
    radians (PX4's navigator)."""
    takeoff()
    g0 = wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT", 5, "a position")
    home_amsl_m = (g0.alt - g0.relative_alt) / 1000.0
    conn.mav.command_int_send(conn.target_system, conn.target_component, m.MAV_FRAME_GLOBAL,
                              m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.pi / 2,
                              2**31 - 1, 2**31 - 1, home_amsl_m + 5.0)
    ack = recv("COMMAND_ACK", 3, lambda a: a.command == m.MAV_CMD_DO_REPOSITION)
    assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED, ack
    g = wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and abs(rel_alt(x) - 5.0) < 0.3
                 and abs(x.hdg - 9000) < 300, 40, "5 m above home, heading east (pi/2 rad)")
    moved_m = math.hypot((g.lat - g0.lat) * 1.113e-2, (g.lon - g0.lon) * 1.113e-2 * math.cos(math.radians(g.lat * 1e-7)))
    assert moved_m < 1.0, f"flew {moved_m:.1f} m away: x/y INT32_MAX means 'stay here'"


def check_long_text():
    """A STATUSTEXT over 50 characters arrives whole, in chunks numbered as PX4 numbers them
    (same `id`, `chunk_seq` 0, 1, ...): asking for the policy's mode (Neural Control, AUTO
    sub mode 11) without a policy stream is refused with a 66-character reason."""
    assert command(m.MAV_CMD_DO_SET_MODE, 1, 4, 11) == m.MAV_RESULT_DENIED
    chunks = {}
    end = time.time() + 5
    while time.time() < end:
        t = recv("STATUSTEXT", 1)
        if t is None:
            continue
        chunks.setdefault(t.id, []).append((t.chunk_seq, t.text))
        for parts in chunks.values():
            whole = "".join(text for _, text in sorted(parts))
            if whole.startswith("Switching to Neural Control denied") and len(parts) >= 2:
                assert [seq for seq, _ in sorted(parts)] == list(range(len(parts))), parts
                assert whole == "Switching to Neural Control denied: no steady policy command stream", whole
                return
    raise AssertionError(f"no chunked STATUSTEXT: {chunks}")


def check_kill_fall():
    """A kill in the air (a forced disarm, MAVProxy's `disarm force`): the vehicle falls and its
    impact counts as a crash."""
    takeoff()
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "STATUSTEXT" and "hard impact" in x.text, 20,
             "the crash of the fall")


def check_services():
    """Services PX4 answers that clients ask for: GET_MESSAGE_INTERVAL (MESSAGE_INTERVAL after the
    ACK), TIMESYNC, REQUEST_PROTOCOL_VERSION, SYSTEM_TIME and DO_FLIGHTTERMINATION."""
    assert command(m.MAV_CMD_GET_MESSAGE_INTERVAL, 30) == m.MAV_RESULT_ACCEPTED
    mi = recv("MESSAGE_INTERVAL", 3, lambda x: x.message_id == 30)
    assert mi is not None and mi.interval_us == 66666, mi
    # TIMESYNC (MAVSDK and MAVROS estimate the clock offset with it): stamped and returned.
    conn.mav.timesync_send(0, 987654321)
    ts = recv("TIMESYNC", 3, lambda x: x.ts1 == 987654321 and x.tc1 != 0)
    assert ts is not None, "no TIMESYNC answer"
    # Accepted; the PROTOCOL_VERSION it sends is checked by sitl's unit test, since pymavlink's
    # common dialect no longer has that message and cannot decode it.
    assert command(m.MAV_CMD_REQUEST_PROTOCOL_VERSION) == m.MAV_RESULT_ACCEPTED
    # SYSTEM_TIME on request: the host's clock at start plus simulated time (real time here).
    assert command(m.MAV_CMD_REQUEST_MESSAGE, 2) == m.MAV_RESULT_ACCEPTED
    st = recv("SYSTEM_TIME", 3)
    assert st is not None and abs(st.time_unix_usec / 1e6 - time.time()) < 120, st
    # DO_FLIGHTTERMINATION is denied on the ground, as PX4 denies it disarmed.
    assert command(m.MAV_CMD_DO_FLIGHTTERMINATION, 1) == m.MAV_RESULT_DENIED


def check_takeoff_land():
    takeoff()
    wait_for(lambda x: x.get_type() == "EXTENDED_SYS_STATE" and x.landed_state == m.MAV_LANDED_STATE_IN_AIR, 5, "in air")
    assert command(m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "EXTENDED_SYS_STATE" and x.landed_state == m.MAV_LANDED_STATE_ON_GROUND, 40,
             "landed state ON_GROUND")
    wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system and not armed(x), 20,
             "auto-disarm")


def check_rtl():
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"RTL_RETURN_ALT", 6.0, m.MAV_PARAM_TYPE_REAL32)
    recv("PARAM_VALUE", 3, lambda p: p.param_id == "RTL_RETURN_ALT")
    takeoff()
    # Reposition 15 m north, then return.
    conn.mav.command_int_send(conn.target_system, conn.target_component, m.MAV_FRAME_GLOBAL,
                              m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan,
                              int((47.397742 + 15 / 111_111) * 1e7), int(8.545594 * 1e7), 488.0 + 4)
    ack = recv("COMMAND_ACK", 3, lambda a: a.command == m.MAV_CMD_DO_REPOSITION)
    assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED, ack
    wait_for(lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.x > 12, 40, "15 m north")
    assert command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system and not armed(x), 90,
             "RTL to land and disarm")
    lp = recv("LOCAL_POSITION_NED", 3)
    assert math.hypot(lp.x, lp.y) < 1.5, f"landed {math.hypot(lp.x, lp.y):.1f} m from home"
    # Disarmed, PX4 is back in a mode one may arm in: Hold (AUTO.LOITER), as PX4 SIH showed.
    wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system
             and ((x.custom_mode >> 16) & 0xFF, (x.custom_mode >> 24) & 0xFF) == (4, 3), 5,
             "Hold after the disarm")


def check_gcs_loss():
    # NAV_DLL_ACT 2 (return), COM_DL_LOSS_T 5 s; then stop sending heartbeats.
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"NAV_DLL_ACT", int_field(2),
                            m.MAV_PARAM_TYPE_INT32)
    recv("PARAM_VALUE", 3, lambda p: p.param_id == "NAV_DLL_ACT")
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"COM_DL_LOSS_T", int_field(5),
                            m.MAV_PARAM_TYPE_INT32)
    recv("PARAM_VALUE", 3, lambda p: p.param_id == "COM_DL_LOSS_T")
    takeoff()
    TEXTS.clear()
    end = time.time() + 12
    rtl = False
    while time.time() < end and not rtl:
        hb = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.2)
        if hb is None:
            continue
        if hb.get_type() == "STATUSTEXT":
            TEXTS.append(hb.text)
            continue
        if hb.get_srcSystem() == conn.target_system:
            rtl = ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF) == (4, 5)
    assert rtl, f"no RTL after GCS heartbeat loss; texts {TEXTS}"
    assert any("connection to ground station lost" in t for t in TEXTS), TEXTS


def check_malformed():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # The vehicle's GCS socket is where its heartbeats come from.
    hb = recv("HEARTBEAT", 3, lambda h: h.get_srcSystem() == conn.target_system)
    assert hb is not None
    target = VEHICLE_ADDR[0]
    good = conn.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(conn.mav)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    TEXTS.clear()
    for payload in (bytes(bad), good[:5], b"\xfd\xff garbage", b"\x00"):
        sock.sendto(payload, target)
    pump(1.0)
    assert any("malformed" in t for t in TEXTS), TEXTS
    # Still alive and answering.
    assert command(m.MAV_CMD_REQUEST_MESSAGE, 148) == m.MAV_RESULT_ACCEPTED


def qgc_plan_items():
    """A plain QGroundControl plan as QGC writes it: TAKEOFF 10 m, DO_CHANGE_SPEED 3 m/s,
    waypoints 10 m up, a camera trigger and a gimbal item between them, RETURN_TO_LAUNCH
    (QGC's frames: global relative altitude for positions, MAV_FRAME_MISSION for the others)."""
    lat0, lon0 = 47.397742, 8.545594
    north = 1 / 111_111

    def item(seq, frame, cmd, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0):
        return m.MAVLink_mission_item_int_message(conn.target_system, conn.target_component, seq, frame, cmd,
                                                  0, 1, p1, p2, p3, p4, x, y, z, m.MAV_MISSION_TYPE_MISSION)
    rel, mis = m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_FRAME_MISSION
    e7 = lambda d: int(round(d * 1e7))  # noqa: E731
    return [
        item(0, rel, m.MAV_CMD_NAV_TAKEOFF, p4=math.nan, x=e7(lat0), y=e7(lon0), z=10.0),
        item(1, mis, m.MAV_CMD_DO_CHANGE_SPEED, 1.0, 3.0, -1.0),
        item(2, rel, m.MAV_CMD_NAV_WAYPOINT, p4=math.nan, x=e7(lat0 + 12 * north), y=e7(lon0), z=10.0),
        item(3, mis, m.MAV_CMD_IMAGE_START_CAPTURE, 0.0, 0.0, 1.0),
        item(4, mis, m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -45.0, 0.0, math.nan, math.nan),
        item(5, rel, m.MAV_CMD_NAV_WAYPOINT, p4=math.nan, x=e7(lat0 + 24 * north), y=e7(lon0), z=10.0),
        item(6, mis, m.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]


def check_qgc_plan():
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"RTL_RETURN_ALT", 12.0,
                            m.MAV_PARAM_TYPE_REAL32)
    assert recv("PARAM_VALUE", 3, lambda p: p.param_id == "RTL_RETURN_ALT")
    TEXTS.clear()
    assert upload(qgc_plan_items()) == m.MAV_MISSION_ACCEPTED
    pump(0.5)
    assert any("passed over" in t for t in TEXTS), TEXTS
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert command(m.MAV_CMD_MISSION_START, 0, 0) == m.MAV_RESULT_ACCEPTED
    # The take-off item's 10 m, not a gate mission's 2 m, before the first waypoint.
    wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and rel_alt(x) > 9.5, 40, "the climb to 10 m")
    fastest = 0.0
    end = time.time() + 60
    done = False
    while time.time() < end and not done:
        x = wait_for(lambda x: x.get_type() in ("VFR_HUD", "HEARTBEAT", "STATUSTEXT"), 5, "telemetry")
        if x.get_type() == "VFR_HUD":
            fastest = max(fastest, x.groundspeed)
        done = any("Mission finished, returning" in t for t in TEXTS)
    assert done, TEXTS
    assert 2.0 < fastest < 3.4, f"flew at {fastest:.1f} m/s, not the plan's 3 m/s"
    hb = wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system, 3, "heartbeat")
    assert ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF) == (4, 5), "not in Return mode"
    wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system and not armed(x), 90,
             "return, land and disarm")
    lp = recv("LOCAL_POSITION_NED", 3)
    assert math.hypot(lp.x, lp.y) < 1.5, f"landed {math.hypot(lp.x, lp.y):.1f} m from home"


def check_orbit():
    """QGroundControl's "Orbit at location": DO_ORBIT (COMMAND_INT, the centre in x/y, the
    altitude AMSL in z); PX4 switches to POSCTL.ORBIT and circles at the radius and speed."""
    # LOCAL_POSITION_NED at 10 Hz (1 Hz by default) to follow the circle.
    assert command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 100_000) == m.MAV_RESULT_ACCEPTED
    takeoff()
    lat0, lon0 = 47.397742, 8.545594
    centre = (lat0 + 10 / 111_111, lon0)
    conn.mav.command_int_send(conn.target_system, conn.target_component, m.MAV_FRAME_GLOBAL,
                              m.MAV_CMD_DO_ORBIT, 0, 0, 4.0, 2.0, 0, math.nan,
                              int(centre[0] * 1e7), int(centre[1] * 1e7), 488.0 + 5)
    ack = recv("COMMAND_ACK", 3, lambda a: a.command == m.MAV_CMD_DO_ORBIT)
    assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED, ack
    hb = wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == conn.target_system
                  and ((x.custom_mode >> 16) & 0xFF, (x.custom_mode >> 24) & 0xFF) == (3, 1), 5,
                  "Orbit mode (POSCTL, sub mode ORBIT)")
    assert hb is not None
    # On the circle (10 m north, radius 4 m) for a while.
    on = 0
    end = time.time() + 60
    while time.time() < end and on < 20:
        lp = wait_for(lambda x: x.get_type() == "LOCAL_POSITION_NED", 5, "position")
        r = math.hypot(lp.x - 10.0, lp.y)
        on = on + 1 if abs(r - 4.0) < 0.7 and abs(-lp.z - 5.0) < 0.5 else 0
    assert on >= 20, f"not circling: r = {r:.1f} m at {-lp.z:.1f} m"
    # Out of range: refused with PX4's text.
    assert command(m.MAV_CMD_DO_ORBIT, 5000.0, 1.0, 0, math.nan, math.nan, math.nan, math.nan) \
        == m.MAV_RESULT_DENIED
    pump(0.3)
    assert any("Orbit radius limit exceeded" in t for t in TEXTS), TEXTS


def command_to(sysid, cmd, *params, timeout=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = recv("COMMAND_ACK", timeout, lambda a: a.command == cmd and a.get_srcSystem() == sysid)
    assert ack is not None, f"no COMMAND_ACK from {sysid} for command {cmd}"
    return ack.result


def check_fleet_home():
    # Each vehicle's home is its own pad (vehicle 2 stands 3 m east of vehicle 1), and RTL of
    # vehicle 2 lands on its pad, not on vehicle 1's.
    homes = {}
    for sysid in (1, 2):
        assert command_to(sysid, m.MAV_CMD_REQUEST_MESSAGE, 242) == m.MAV_RESULT_ACCEPTED
        h = recv("HOME_POSITION", 5, lambda h, s=sysid: h.get_srcSystem() == s)
        assert h is not None, f"no HOME_POSITION from {sysid}"
        homes[sysid] = h
    lat = homes[1].latitude * 1e-7
    east = (homes[2].longitude - homes[1].longitude) * 1e-7 * 111_319.5 * math.cos(math.radians(lat))
    assert abs(east - 3.0) < 0.1 and homes[2].latitude == homes[1].latitude, (homes[1], homes[2])
    assert (homes[2].x, homes[2].y) == (0.0, 3.0), homes[2]
    conn.mav.param_set_send(2, 1, b"RTL_RETURN_ALT", 6.0, m.MAV_PARAM_TYPE_REAL32)
    assert recv("PARAM_VALUE", 3, lambda p: p.param_id == "RTL_RETURN_ALT" and p.get_srcSystem() == 2)
    wait_for(lambda x: x.get_type() == "SYS_STATUS" and x.get_srcSystem() == 2
             and x.onboard_control_sensors_health & m.MAV_SYS_STATUS_PREARM_CHECK, 20, "vehicle 2 ready to arm")
    assert command_to(2, m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert command_to(2, m.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and x.get_srcSystem() == 2 and x.relative_alt > 2000,
             30, "vehicle 2 in the air")
    north = homes[2].latitude + int(12 / 111_111 * 1e7)
    conn.mav.command_int_send(2, 1, m.MAV_FRAME_GLOBAL, m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan,
                              north, homes[2].longitude, homes[2].altitude / 1000 + 4)
    wait_for(lambda x: x.get_type() == "LOCAL_POSITION_NED" and x.get_srcSystem() == 2 and x.x > 10, 40,
             "vehicle 2 12 m north")
    assert command_to(2, m.MAV_CMD_NAV_RETURN_TO_LAUNCH) == m.MAV_RESULT_ACCEPTED
    wait_for(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 2 and not armed(x), 90,
             "vehicle 2 to return, land and disarm")
    lp = recv("LOCAL_POSITION_NED", 3, lambda x: x.get_srcSystem() == 2)
    assert math.hypot(lp.x - 0.0, lp.y - 3.0) < 1.0, f"vehicle 2 landed at {lp.x:.1f}, {lp.y:.1f}, its pad is 0, 3"


hb = conn.wait_heartbeat(timeout=10)
assert hb is not None, "no heartbeat from the vehicle in 10 s"
VEHICLE_ADDR = [next(iter(conn.port.clients)) if hasattr(conn.port, 'clients') else next(iter(conn.clients))]
gcs_heartbeat()
for name in sys.argv[2:]:
    globals()["check_" + name]()
    print(f"check {name}: ok", flush=True)
