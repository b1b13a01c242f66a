#!/usr/bin/env bash
# px4_compare.sh: run the same QGroundControl/MAVSDK-style ground-station checks (parameter download,
# AUTOPILOT_VERSION, HOME_POSITION at boot and after arming 5 m away, a QGC mission flown, DO_ORBIT,
# DO_CHANGE_SPEED / DO_FLIGHTTERMINATION / SET_MESSAGE_INTERVAL acks, REQUEST_MESSAGE(SYSTEM_TIME),
# geofence upload and breach, and a second run: a fence breach flown in OFFBOARD with velocity setpoints) against a real PX4 SITL (SIH) and against our `sitl`, and print a
# table `check | PX4 | ours | same?`. Builds nothing.
#
# usage: scripts/px4_compare.sh [OUTDIR]
#   PX4_WORK  where /work/shared/px4-sih/build.sh built PX4 (default /tmp/px4-sih; must be under /tmp)
#   PX4_RUN   PX4's run.sh (default /work/shared/px4-sih/run.sh; needs root: it unshares a netns)
#   SITL      our binary (default target/release/sitl), run with --speed $SPEED
#   SPEED     sim speed factor of both (default 2)
#   GCS_PORT / AP_PORT  ports of our sitl (default 34550 / 34540)
#   PY        a python with pymavlink (default $PX4_WORK/venv/bin/python3)
#   ONLY      px4 | ours | table (run one side only, or nothing; the table uses the previous output of what is not run)
set -u
HERE=$(cd "$(dirname "$0")/.." && pwd)
OUT=${1:-/tmp/px4-compare}
PX4_WORK=${PX4_WORK:-/tmp/px4-sih}
PX4_RUN=${PX4_RUN:-/work/shared/px4-sih/run.sh}
SITL=${SITL:-$HERE/target/release/sitl}
SPEED=${SPEED:-2}
GCS_PORT=${GCS_PORT:-34550}
AP_PORT=${AP_PORT:-34540}
PY=${PY:-$PX4_WORK/venv/bin/python3}
ONLY=${ONLY:-}
mkdir -p "$OUT"
CLIENT=$PX4_WORK/gcs_checks.py   # under PX4_WORK: run.sh remounts /tmp, PX4_WORK stays visible
LINK=$PX4_WORK/gcs_link.py   # the start both clients share: written once, put before each
cat > "$LINK" <<'LINK_PY'
#!/usr/bin/env python3
"""Ground-station checks, QGC/MAVSDK style, against a PX4-like autopilot on a GCS UDP link.
Prints `name: value` lines on stdout (diagnostics on stderr). Timeouts are in the autopilot's
simulated time (time_boot_ms), with a wall-clock cap."""
import argparse
import math
import os
import struct
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--url", default="udpin:0.0.0.0:14550")
ap.add_argument("--speed", type=float, default=1.0, help="nominal sim speed (wall cap only)")
args = ap.parse_args()
mav = mavutil.mavlink
NAN = float("nan")
R_E = 6371000.0
PARAMS = ["SYS_AUTOSTART", "MAV_SYS_ID", "CAL_ACC0_ID", "CAL_GYRO0_ID", "CAL_MAG0_ID", "COM_RC_IN_MODE",
          "RC_MAP_ROLL", "COM_FLTMODE1", "BAT1_SOURCE", "BAT1_N_CELLS", "SDLOG_MODE", "NAV_DLL_ACT",
          "COM_LOW_BAT_ACT", "RTL_RETURN_ALT", "RTL_DESCEND_ALT", "NAV_ACC_RAD", "MIS_TAKEOFF_ALT",
          "COM_DL_LOSS_T", "GF_ACTION", "GF_PREDICT", "MC_ORBIT_RAD_MAX", "MPC_XY_CRUISE"]
T0 = time.time()


def out(name, value):
    print(f"{name}: {value}", flush=True)


def log(*a):
    print(f"[{time.time()-T0:7.1f}w {L.t_sim:8.2f}s]", *a, file=sys.stderr, flush=True)


def mode_name(cm):
    main, sub = (cm >> 16) & 0xff, (cm >> 24) & 0xff
    mains = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
             9: "TERMINATION"}
    autos = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW",
             9: "PRECLAND"}
    posc = {0: "POSCTL", 1: "ORBIT", 2: "SLOW"}
    n = mains.get(main, str(main))
    if main == 4:
        n += "." + autos.get(sub, str(sub))
    elif main == 3:
        n += "." + posc.get(sub, str(sub))
    return f"{n}({main}/{sub})"


class Link:
    def __init__(self, url):
        self.t_sim = 0.0
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.cv = threading.Condition()
        self.msgs = []
        self.pos = None
        self.armed = False
        self.cm = None
        self.modes = []  # (t_sim, cm, armed)
        self.texts = []  # (t_sim, severity, text)
        self.sys = None
        self.comp = None
        self.stop = False
        self.hb_count = 0
        self.last_hb_wall = None

    def start(self):
        hb = self.m.wait_heartbeat(timeout=60)
        if hb is None:
            out("heartbeat", "none within 60 s")
            sys.exit(1)
        self.sys, self.comp = hb.get_srcSystem(), hb.get_srcComponent()
        out("heartbeat", f"sys={self.sys} comp={self.comp} type={hb.type} autopilot={hb.autopilot}")
        threading.Thread(target=self._rx, daemon=True).start()
        threading.Thread(target=self._hb, daemon=True).start()

    def _hb(self):
        while not self.stop:
            self.m.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(1.0)

    def _rx(self):
        while not self.stop:
            msg = self.m.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            t = msg.get_type()
            if t == "BAD_DATA" or msg.get_srcSystem() != self.sys:
                continue
            with self.cv:
                tb = getattr(msg, "time_boot_ms", None)
                if tb is not None and msg.get_srcComponent() == self.comp and tb / 1000.0 > self.t_sim:
                    self.t_sim = tb / 1000.0
                if t == "GLOBAL_POSITION_INT":
                    self.pos = msg
                elif t == "HEARTBEAT" and msg.get_srcComponent() == self.comp:
                    self.hb_count += 1
                    self.last_hb_wall = time.time()
                    armed = bool(msg.base_mode & 128)
                    if msg.custom_mode != self.cm or armed != self.armed:
                        self.modes.append((self.t_sim, msg.custom_mode, armed))
                        log("MODE", mode_name(msg.custom_mode), "armed" if armed else "disarmed")
                    self.cm, self.armed = msg.custom_mode, armed
                elif t == "STATUSTEXT":
                    sid = getattr(msg, "id", 0)
                    if sid and self.texts and self.texts[-1][3] == sid:
                        t_, sev_, txt_, _ = self.texts[-1]
                        self.texts[-1] = (t_, sev_, txt_ + msg.text, sid)
                    else:
                        self.texts.append((self.t_sim, msg.severity, msg.text, sid))
                    log("STATUSTEXT", msg.severity, msg.text)
                self.msgs.append(msg)
                self.cv.notify_all()

    def mark(self):
        with self.cv:
            return (id(self.msgs[-1]) if self.msgs else None), len(self.msgs), self.t_sim

    def wait(self, pred, timeout, since=None):
        """wait for a message (after `since` = self.mark()) satisfying pred; timeout in sim-s."""
        t_start_sim = self.t_sim
        wall_end = time.time() + timeout / max(args.speed, 0.1) * 3 + 5
        # scan from the position of 'since'
        with self.cv:
            idx = len(self.msgs)
            if since is not None:
                idx = max(0, min(len(self.msgs), since[1]))
                # adjust for trimming
                if since[0] is not None:
                    for i in range(len(self.msgs) - 1, -1, -1):
                        if id(self.msgs[i]) == since[0]:
                            idx = i + 1
                            break
            while True:
                while idx < len(self.msgs):
                    msg = self.msgs[idx]
                    idx += 1
                    if pred(msg):
                        return msg
                if self.t_sim - t_start_sim > timeout or time.time() > wall_end:
                    return None
                if idx > len(self.msgs):
                    idx = len(self.msgs)
                self.cv.wait(0.1)

    def sleep_sim(self, s):
        t0 = self.t_sim
        wall_end = time.time() + s / max(args.speed, 0.1) * 3 + 5
        while self.t_sim - t0 < s and time.time() < wall_end:
            time.sleep(0.02)

    # ---- commands
    def cmd_long(self, command, *p, timeout=3.0, retries=3):
        p = list(p) + [0] * (7 - len(p))
        for attempt in range(retries):
            mk = self.mark()
            self.m.mav.command_long_send(self.sys, self.comp, command, attempt, *p)
            ack = self.wait(lambda x: x.get_type() == "COMMAND_ACK" and x.command == command and x.result != 5,
                            timeout, mk)
            if ack is not None:
                return ack.result
        return None

    def cmd_int(self, command, frame, p1, p2, p3, p4, x, y, z, timeout=3.0, retries=3):
        for attempt in range(retries):
            mk = self.mark()
            self.m.mav.command_int_send(self.sys, self.comp, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
            ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command and m.result != 5,
                            timeout, mk)
            if ack is not None:
                return ack.result
        return None

    def cmd_int_qgc(self, name, command, p1, p2, p3, p4, x, y, z):
        """as QGC: COMMAND_INT in MAV_FRAME_GLOBAL; if not accepted, again in MAV_FRAME_GLOBAL_INT"""
        r = self.cmd_int(command, mav.MAV_FRAME_GLOBAL, p1, p2, p3, p4, x, y, z)
        out(f"{name}.ack_frame_GLOBAL(0)", r)
        if r != 0:
            r = self.cmd_int(command, mav.MAV_FRAME_GLOBAL_INT, p1, p2, p3, p4, x, y, z)
            out(f"{name}.ack_frame_GLOBAL_INT(5)", r)
        return r

    def request(self, msgid, typ, timeout=3.0):
        mk = self.mark()
        res = self.cmd_long(mav.MAV_CMD_REQUEST_MESSAGE, msgid, timeout=timeout, retries=1)
        msg = self.wait(lambda m: m.get_type() == typ, timeout, mk)
        return res, msg

    def param_set(self, name, value, ptype):
        if ptype == mav.MAV_PARAM_TYPE_INT32:
            fv = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            fv = float(value)
        for _ in range(3):
            mk = self.mark()
            self.m.mav.param_set_send(self.sys, self.comp, name.encode(), fv, ptype)
            pv = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3.0, mk)
            if pv is not None:
                return decode(pv)
        return None


def decode(pv):
    if pv.param_type in (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_REAL64):
        return ("FLOAT", round(pv.param_value, 6))
    raw = struct.pack("<f", pv.param_value)
    if pv.param_type in (mav.MAV_PARAM_TYPE_INT32,):
        return ("INT32", struct.unpack("<i", raw)[0])
    if pv.param_type == mav.MAV_PARAM_TYPE_UINT32:
        return ("UINT32", struct.unpack("<I", raw)[0])
    return (f"type{pv.param_type}", struct.unpack("<i", raw)[0])
LINK_PY
cat "$LINK" - > "$CLIENT" <<'CLIENT_PY'
L = Link(args.url)
L.start()
mk0 = L.mark()

# ---- throttle streams (sim-time intervals), keep HEARTBEAT as it is --------------------------------
seen = {}
end = time.time() + 1.5
while time.time() < end:
    time.sleep(0.1)
with L.cv:
    for msg in L.msgs:
        seen[msg.get_msgId()] = msg.get_type()
NOT_STREAMS = {0, 22, 77, 253, 44, 47, 51, 40, 39, 73, 148, 242, 245, 111, 110, 2, 147, 36}
rates = {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 100000, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 500000,
         mav.MAVLINK_MSG_ID_MISSION_CURRENT: 500000}
for mid in sorted(seen):
    if mid in NOT_STREAMS:
        continue
    L.cmd_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, rates.get(mid, 1000000), timeout=1.0, retries=1)
if mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT not in seen:
    L.cmd_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000)
log("throttled", len(seen), "stream types:", sorted(seen.values()))

# ---- AUTOPILOT_VERSION ------------------------------------------------------------------------------
res, av = L.request(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION")
out("autopilot_version.request_ack", res)
if av:
    v = av.flight_sw_version
    out("autopilot_version.flight_sw_version", f"0x{v:08x} ({v>>24}.{(v>>16)&0xff}.{(v>>8)&0xff} type {v&0xff})")
    out("autopilot_version.capabilities", f"0x{av.capabilities:x}")
    out("autopilot_version.flight_custom_version", bytes(av.flight_custom_version).hex())
    out("autopilot_version.vendor_product", f"{av.vendor_id}/{av.product_id} uid={av.uid}")
else:
    out("autopilot_version", "none")

# ---- parameter download -----------------------------------------------------------------------------
mk = L.mark()
t_pd = time.time()
L.m.mav.param_request_list_send(L.sys, L.comp)
got = {}
count = None
last_new = time.time()
with L.cv:
    idx = len(L.msgs)
idx = mk[1]
while time.time() - last_new < 3.0 and time.time() - t_pd < 120:
    with L.cv:
        new = L.msgs[idx:]
        idx = len(L.msgs)
    for pv in new:
        if pv.get_type() == "PARAM_VALUE":
            count = pv.param_count
            if pv.param_index not in got:
                got[pv.param_index] = pv
                last_new = time.time()
    if count is not None and len(got) >= count:
        break
    time.sleep(0.05)
# re-request missing indices
for _ in range(3):
    if count is None:
        break
    missing = [i for i in range(count) if i not in got]
    if not missing:
        break
    log("re-requesting", len(missing), "params")
    for i in missing:
        mk = L.mark()
        L.m.mav.param_request_read_send(L.sys, L.comp, b"", i)
        pv = L.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == i, 1.0, mk)
        if pv:
            got[i] = pv
out("params.count", count)
out("params.received", f"{len(got)} in {time.time()-t_pd:.1f} s wall")
byname = {pv.param_id: pv for pv in got.values()}
for n in PARAMS:
    pv = byname.get(n)
    out(f"param.{n}", "absent" if pv is None else "%s %s" % decode(pv))

# ---- home at boot ----------------------------------------------------------------------------------
L.sleep_sim(1.0)
boot = L.pos
lat0, lon0 = boot.lat, boot.lon


def ne(lat, lon):
    dn = (lat - lat0) * 1e-7 * math.pi / 180 * R_E
    de = (lon - lon0) * 1e-7 * math.pi / 180 * R_E * math.cos(lat0 * 1e-7 * math.pi / 180)
    return dn, de


def offs(lat, lon, dn, de):
    return (int(round(lat + dn / R_E * 180 / math.pi * 1e7)),
            int(round(lon + de / (R_E * math.cos(lat * 1e-7 * math.pi / 180)) * 180 / math.pi * 1e7)))


def fmt_home(h):
    if h is None:
        return "none"
    dn, de = ne(h.latitude, h.longitude)
    return f"lat={h.latitude} lon={h.longitude} alt={h.altitude/1000:.2f} m AMSL; {dn:+.2f} m N {de:+.2f} m E of boot"


out("boot.position", f"lat={boot.lat} lon={boot.lon} alt={boot.alt/1000:.2f} m AMSL rel={boot.relative_alt/1000:.2f}")
res, home = L.request(mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")
out("home.boot.request_ack", res)
out("home.boot", fmt_home(home))
home_amsl = (home.altitude / 1000.0) if home else boot.alt / 1000.0 - boot.relative_alt / 1000.0
home_lat, home_lon = (home.latitude, home.longitude) if home else (boot.lat, boot.lon)

# ---- SYSTEM_TIME via REQUEST_MESSAGE(2) --------------------------------------------------------------
res, st = L.request(mav.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME")
out("request_message.system_time", f"ack={res} answered={'yes' if st else 'no'}"
    + (f" (time_unix_usec={st.time_unix_usec} time_boot_ms={st.time_boot_ms})" if st else ""))

# ---- DO_CHANGE_SPEED while disarmed ---------------------------------------------------------------
out("do_change_speed.disarmed.ack", L.cmd_long(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 3, -1, 0))


# ---- arming helper -----------------------------------------------------------------------------------
def arm(deadline_sim=60.0):
    t0s, t0w = L.t_sim, time.time()
    res = None
    n = 0
    while L.t_sim - t0s < deadline_sim and time.time() - t0w < deadline_sim / max(args.speed, .1) * 3 + 10:
        n += 1
        res = L.cmd_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=2.0, retries=1)
        if res == mav.MAV_RESULT_ACCEPTED:
            break
        L.sleep_sim(1.0)
    log(f"arm: result {res} after {n} tries, {L.t_sim-t0s:.1f} sim-s")
    return res, n, L.t_sim - t0s


def wait_disarmed(timeout):
    t0 = L.t_sim
    wall_end = time.time() + timeout / max(args.speed, .1) * 3 + 10
    while L.t_sim - t0 < timeout and time.time() < wall_end:
        if not L.armed:
            return True
        time.sleep(0.05)
    return False


def gs(p):
    return math.hypot(p.vx, p.vy) / 100.0


# ---- mission ---------------------------------------------------------------------------------------
def upload(items, mtype):
    mk = L.mark()
    L.m.mav.mission_count_send(L.sys, L.comp, len(items), mtype)
    sent = set()
    while True:
        msg = L.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                     and getattr(m, "mission_type", 0) == mtype, 5.0, mk)
        if msg is None:
            return f"timeout (items requested {sorted(sent)})"
        mk = L.mark()
        if msg.get_type() == "MISSION_ACK":
            return f"{msg.type} ({mavutil.mavlink.enums['MAV_MISSION_RESULT'][msg.type].name})"
        s = msg.seq
        sent.add(s)
        it = items[s]
        L.m.mav.mission_item_int_send(L.sys, L.comp, s, it["frame"], it["cmd"], 0, 1,
                                      *it["p"], it["x"], it["y"], it["z"], mtype)


def item(cmd, frame, p=(0, 0, 0, 0), x=0, y=0, z=0.0):
    return dict(cmd=cmd, frame=frame, p=[float(v) for v in p], x=x, y=y, z=float(z))


REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MF = mav.MAV_FRAME_MISSION
wp1 = offs(home_lat, home_lon, 12, 0)
wp2 = offs(home_lat, home_lon, 24, 0)
items = [
    item(mav.MAV_CMD_NAV_TAKEOFF, REL, (0, 0, 0, NAN), home_lat, home_lon, 10),
    item(mav.MAV_CMD_DO_CHANGE_SPEED, MF, (1, 3, -1, 0)),
    item(mav.MAV_CMD_NAV_WAYPOINT, REL, (0, 0, 0, NAN), wp1[0], wp1[1], 10),
    item(mav.MAV_CMD_NAV_WAYPOINT, REL, (0, 0, 0, NAN), wp2[0], wp2[1], 10),
    item(mav.MAV_CMD_IMAGE_START_CAPTURE, MF, (0, 0, 1, NAN)),
    item(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MF, (-45, 0, NAN, NAN), 0, 0, 0),
    item(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, MF),
]
out("mission.upload.ack", upload(items, mav.MAV_MISSION_TYPE_MISSION))
res, ntries, t_arm = arm()
out("mission.arm", f"ack={res} after {ntries} tries / {t_arm:.1f} sim-s")
mk = L.mark()
out("mission.mission_start.ack", L.cmd_long(mav.MAV_CMD_MISSION_START, 0, 0))
res, h = L.request(mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")
out("mission.home_after_arming", fmt_home(h))
max_alt_before_wp1 = 0.0
max_alt = 0.0
max_gs = 0.0
max_gs_legs = 0.0
reached = []
phase = 0  # 0: before wp1 reached, 1: wp1 reached, 2: wp2 reached
modes_after_last = []
t_ms = L.t_sim
t_wall = time.time()
last_p = None
idx = mk[1]
while L.t_sim - t_ms < 300 and time.time() - t_wall < 300 / max(args.speed, .1) * 2 + 20:
    with L.cv:
        new = L.msgs[idx:]
        idx = len(L.msgs)
    for msg in new:
        t = msg.get_type()
        if t == "GLOBAL_POSITION_INT":
            last_p = msg
            a = msg.relative_alt / 1000.0
            max_alt = max(max_alt, a)
            if phase == 0:
                max_alt_before_wp1 = max(max_alt_before_wp1, a)
            max_gs = max(max_gs, gs(msg))
            if phase < 2:
                max_gs_legs = max(max_gs_legs, gs(msg))
        elif t == "MISSION_ITEM_REACHED":
            if msg.seq not in reached:
                reached.append(msg.seq)
            if msg.seq >= 2 and phase == 0:
                phase = 1
            if msg.seq >= 3:
                phase = 2
        elif t == "MISSION_CURRENT":
            if msg.seq > 2 and phase == 0:
                phase = 1
            if msg.seq > 3 and phase < 2:
                phase = 2
                log("phase 2 from MISSION_CURRENT", msg.seq)
        elif t == "HEARTBEAT" and msg.get_srcComponent() == L.comp and phase == 2:
            mn = mode_name(msg.custom_mode)
            if not modes_after_last or modes_after_last[-1] != mn:
                modes_after_last.append(mn)
    if L.t_sim - t_ms > 5 and not L.armed:
        break
    time.sleep(0.05)
out("mission.items_reached", reached)
out("mission.max_rel_alt_before_wp1", f"{max_alt_before_wp1:.2f} m")
out("mission.max_rel_alt_overall", f"{max_alt:.2f} m")
out("mission.max_ground_speed", f"{max_gs:.2f} m/s")
out("mission.max_ground_speed_before_last_wp_done", f"{max_gs_legs:.2f} m/s")
out("mission.modes_after_last_wp", " -> ".join(modes_after_last) or "n/a")
out("mission.duration", f"{L.t_sim - t_ms:.1f} sim-s, disarmed={not L.armed}")
if last_p:
    dn, de = ne(last_p.lat, last_p.lon)
    out("mission.landed_at", f"{dn:+.2f} m N {de:+.2f} m E of boot/home, rel_alt {last_p.relative_alt/1000:.2f}")
if L.armed:
    L.cmd_long(mav.MAV_CMD_NAV_LAND)
    wait_disarmed(60)

# ---- orbit ------------------------------------------------------------------------------------------
L.sleep_sim(2.0)
res, ntries, t_arm = arm()
out("orbit.arm", f"ack={res} after {ntries} tries / {t_arm:.1f} sim-s")
out("orbit.takeoff.ack", L.cmd_long(mav.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, NAN, NAN, NAN, NAN))
t0 = L.t_sim
while L.t_sim - t0 < 20 and (L.pos.relative_alt / 1000.0) < 2.0:
    time.sleep(0.05)
L.sleep_sim(3)
out("do_change_speed.in_flight.ack", L.cmd_long(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 3, -1, 0))
c_lat, c_lon = offs(home_lat, home_lon, 10, 0)
mk = L.mark()
L.cmd_int_qgc("orbit", mav.MAV_CMD_DO_ORBIT, 4, 2, 0, NAN, c_lat, c_lon, home_amsl + 5)
L.sleep_sim(1.5)
out("orbit.mode", mode_name(L.cm))
L.sleep_sim(12)
samples = []
t0 = L.t_sim
while L.t_sim - t0 < 16:
    p = L.pos
    dn, de = ne(p.lat, p.lon)
    samples.append((math.hypot(dn - 10, de), gs(p), p.alt / 1000.0 - home_amsl, math.atan2(de, dn - 10)))
    time.sleep(0.1)
rs = [s[0] for s in samples]
# angle covered
ang = 0.0
for a, b in zip(samples, samples[1:]):
    d = b[3] - a[3]
    d = (d + math.pi) % (2 * math.pi) - math.pi
    ang += d
out("orbit.radius_flown", f"mean {sum(rs)/len(rs):.2f} m (min {min(rs):.2f}, max {max(rs):.2f}) over 16 sim-s")
out("orbit.speed", f"mean {sum(s[1] for s in samples)/len(samples):.2f} m/s")
out("orbit.alt_above_home", f"mean {sum(s[2] for s in samples)/len(samples):.2f} m")
out("orbit.direction", f"{math.degrees(ang):+.0f} deg in 16 s ({'clockwise' if ang > 0 else 'counter-clockwise'} seen from above)")
out("orbit.mode_during", mode_name(L.cm))
ntext = len(L.texts)
L.cmd_int_qgc("orbit5000", mav.MAV_CMD_DO_ORBIT, 5000, 2, 0, NAN, c_lat, c_lon, home_amsl + 5)
L.sleep_sim(3)
out("orbit5000.statustext", " | ".join(t[2] for t in L.texts[ntext:]) or "none")
out("orbit5000.mode_after", mode_name(L.cm))

# ---- move 5 m north of boot, land, re-arm: home -----------------------------------------------------
t5 = offs(lat0, lon0, 5, 0)
L.cmd_int_qgc("reposition5", mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, t5[0], t5[1], home_amsl + 5)
L.sleep_sim(12)
out("land.ack", L.cmd_long(mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN))
out("land.disarmed", wait_disarmed(60))
p = L.pos
dn, de = ne(p.lat, p.lon)
out("land.position", f"{dn:+.2f} m N {de:+.2f} m E of boot")
L.sleep_sim(2)
res, h = L.request(mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")
out("home.after_landing_before_arming", fmt_home(h))

# ---- fence ------------------------------------------------------------------------------------------
p = L.pos
fh_lat, fh_lon = p.lat, p.lon
FV = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
G = mav.MAV_FRAME_GLOBAL
a = offs(fh_lat, fh_lon, 20, -20)
b = offs(fh_lat, fh_lon, 20, 20)
out("fence.two_vertex.ack", upload([item(FV, G, (2, 0, 0, 0), a[0], a[1], 0),
                                    item(FV, G, (2, 0, 0, 0), b[0], b[1], 0)], mav.MAV_MISSION_TYPE_FENCE))
corners = [offs(fh_lat, fh_lon, n_, e_) for n_, e_ in ((20, -20), (20, 20), (-20, 20), (-20, -20))]
out("fence.square.ack", upload([item(FV, G, (4, 0, 0, 0), c[0], c[1], 0) for c in corners],
                               mav.MAV_MISSION_TYPE_FENCE))
out("fence.GF_ACTION=3", L.param_set("GF_ACTION", 3, mav.MAV_PARAM_TYPE_INT32))
res, ntries, t_arm = arm()
out("fence.arm", f"ack={res} after {ntries} tries / {t_arm:.1f} sim-s")
res, h = L.request(mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")
out("home.after_arming_5m_north", fmt_home(h))
out("fence.takeoff.ack", L.cmd_long(mav.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, NAN, NAN, NAN, NAN))
t0 = L.t_sim
while L.t_sim - t0 < 20 and (L.pos.relative_alt / 1000.0) < 2.0:
    time.sleep(0.05)
L.sleep_sim(3)
ntext = len(L.texts)
nmode = len(L.modes)
tg = offs(fh_lat, fh_lon, 60, 0)
tr = L.t_sim
L.cmd_int_qgc("fence.reposition60", mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, tg[0], tg[1], home_amsl + 5)
maxn = -1e9
t0 = L.t_sim
while L.t_sim - t0 < 40:
    p = L.pos
    dn, de = ne(p.lat, p.lon)
    maxn = max(maxn, dn - ne(fh_lat, fh_lon)[0])
    time.sleep(0.05)
out("fence.modes_after", " -> ".join(f"{mode_name(cm)}@{t-tr:.1f}s" for t, cm, armd in L.modes[nmode:]) or "none")
out("fence.statustext_after", " | ".join(f"{t-tr:.1f}s {x}" for t, s, x, _ in L.texts[ntext:]) or "none")
out("fence.max_north_of_fence_centre", f"{maxn:.2f} m (fence edge at 20 m)")
out("fence.mode_at_end", mode_name(L.cm))
L.cmd_long(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
ok = wait_disarmed(120)
if not ok:
    L.cmd_long(mav.MAV_CMD_NAV_LAND)
    ok = wait_disarmed(60)
out("fence.rtl_disarmed", ok)

# ---- SET_MESSAGE_INTERVAL(HEARTBEAT, -1) -------------------------------------------------------------
hb0 = L.hb_count
out("set_message_interval.heartbeat_-1.ack", L.cmd_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, -1))
hb1 = L.hb_count
L.sleep_sim(5)
out("set_message_interval.heartbeat_-1.heartbeats_in_next_5_sim_s", L.hb_count - hb1)

# ---- DO_FLIGHTTERMINATION while disarmed (last: PX4 latches termination) -----------------------------
ntext = len(L.texts)
out("do_flighttermination.disarmed.ack", L.cmd_long(mav.MAV_CMD_DO_FLIGHTTERMINATION, 1))
L.sleep_sim(2)
out("do_flighttermination.statustext", " | ".join(t[2] for t in L.texts[ntext:]) or "none")
out("do_flighttermination.mode_after", mode_name(L.cm) if L.cm is not None else None)
res = L.cmd_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=2.0, retries=1)
out("do_flighttermination.arm_after.ack", res)
if res == 0:
    L.cmd_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
out("all_statustext_count", len(L.texts))
L.stop = True
out("done", f"{time.time()-T0:.0f} s wall")
CLIENT_PY
OFFB=$PX4_WORK/fence_offboard.py
cat "$LINK" - > "$OFFB" <<'OFFB_PY'
L = Link(args.url)
L.start()
time.sleep(1.5)
for mid in (30, 31, 32, 1, 24, 74, 147, 245, 230, 231, 83, 85, 141, 241, 29, 132):
    L.cmd_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1000000, timeout=1.0, retries=1)
L.cmd_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100000, timeout=1.0, retries=1)
L.sleep_sim(2)
p = L.pos
lat0, lon0 = p.lat, p.lon
def ne(lat, lon):
    dn = (lat - lat0) * 1e-7 * math.pi / 180 * R_E
    de = (lon - lon0) * 1e-7 * math.pi / 180 * R_E * math.cos(lat0 * 1e-7 * math.pi / 180)
    return dn, de
def offs(lat, lon, dn, de):
    return (int(round(lat + dn / R_E * 180 / math.pi * 1e7)),
            int(round(lon + de / (R_E * math.cos(lat * 1e-7 * math.pi / 180)) * 180 / math.pi * 1e7)))
def item(cmd, frame, p=(0, 0, 0, 0), x=0, y=0, z=0.0):
    return dict(cmd=cmd, frame=frame, p=[float(v) for v in p], x=x, y=y, z=float(z))
def upload(items, mtype):
    mk = L.mark()
    L.m.mav.mission_count_send(L.sys, L.comp, len(items), mtype)
    while True:
        msg = L.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                     and getattr(m, "mission_type", 0) == mtype, 5.0, mk)
        if msg is None:
            return "timeout"
        mk = L.mark()
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        it = items[msg.seq]
        L.m.mav.mission_item_int_send(L.sys, L.comp, msg.seq, it["frame"], it["cmd"], 0, 1, *it["p"], it["x"], it["y"], it["z"], mtype)
# clear the mission (PX4 checks stored mission waypoints against the fence)
out("offb.mission_clear", L.cmd_long(0) if False else upload([], 0))
FV = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
corners = [offs(lat0, lon0, n_, e_) for n_, e_ in ((20, -20), (20, 20), (-20, 20), (-20, -20))]
out("offb.fence.square.ack", upload([item(FV, 0, (4, 0, 0, 0), c[0], c[1], 0) for c in corners], 1))
out("offb.GF_ACTION=3", L.param_set("GF_ACTION", 3, mav.MAV_PARAM_TYPE_INT32))
t0 = L.t_sim
while True:
    r = L.cmd_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=2.0, retries=1)
    if r == 0 or L.t_sim - t0 > 30:
        break
    L.sleep_sim(1)
out("offb.arm", r)
out("offb.takeoff", L.cmd_long(mav.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, NAN, NAN, NAN, NAN))
L.sleep_sim(8)
stop_sp = [False]
def sp():
    while not stop_sp[0]:
        # velocity 3 m/s north, LOCAL_NED; type_mask: ignore pos, acc, yaw, yaw rate
        L.m.mav.set_position_target_local_ned_send(0, L.sys, L.comp, mav.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                   0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.05)
threading.Thread(target=sp, daemon=True).start()
L.sleep_sim(1)
ntext, nmode, tr = len(L.texts), len(L.modes), L.t_sim
out("offb.set_mode_offboard", L.cmd_long(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0))
maxn = -1e9
while L.t_sim - tr < 30:
    dn, de = ne(L.pos.lat, L.pos.lon)
    maxn = max(maxn, dn)
    time.sleep(0.05)
stop_sp[0] = True
out("offb.modes_after", " -> ".join(f"{mode_name(cm)}@{t-tr:.1f}s" for t, cm, a in L.modes[nmode:]) or "none")
out("offb.statustext_after", " | ".join(f"{t-tr:.1f}s {x.strip()}" for t, s_, x, _ in L.texts[ntext:]) or "none")
out("offb.max_north", f"{maxn:.2f} m (fence edge 20 m)")
out("offb.mode_at_end", mode_name(L.cm))
L.cmd_long(mav.MAV_CMD_NAV_LAND)
L.stop = True
OFFB_PY

if [ "$ONLY" != ours ] && [ "$ONLY" != table ]; then
	[ -x "$PX4_WORK/PX4-Autopilot/build/px4_sitl_sih/bin/px4" ] || { echo "no PX4 build under $PX4_WORK"; exit 1; }
	echo "== PX4 SITL (SIH) at speed $SPEED =="
	WORK=$PX4_WORK SMOKE=$CLIENT timeout 1200 bash "$PX4_RUN" "$SPEED" --speed "$SPEED" \
		> "$OUT/px4.out" 2> "$OUT/px4.err"
	echo "px4: rc=$? ($OUT/px4.out, client log $OUT/px4.err)"
	cp "$PX4_WORK/run_speed$SPEED/px4.log" "$OUT/px4.log" 2>/dev/null || true
	WORK=$PX4_WORK SMOKE=$OFFB timeout 600 bash "$PX4_RUN" "$SPEED" --speed "$SPEED" \
		> "$OUT/px4-offb.out" 2> "$OUT/px4-offb.err"
	echo "px4 (offboard fence breach): rc=$? ($OUT/px4-offb.out)"
fi
if [ "$ONLY" != px4 ] && [ "$ONLY" != table ]; then
	[ -x "$SITL" ] || { echo "no sitl binary at $SITL"; exit 1; }
	echo "== ours: $SITL --speed $SPEED =="
	rm -rf "$OUT/ours-storage"
	"$SITL" --udp "$GCS_PORT" --autopilot-port "$AP_PORT" --speed "$SPEED" --storage "$OUT/ours-storage" \
		> "$OUT/sitl.log" 2>&1 &
	SITL_PID=$!
	sleep 1
	timeout 1200 "$PY" "$CLIENT" --url "udpin:127.0.0.1:$GCS_PORT" --speed "$SPEED" > "$OUT/ours.out" 2> "$OUT/ours.err"
	echo "ours: rc=$? ($OUT/ours.out, client log $OUT/ours.err)"
	kill "$SITL_PID" 2>/dev/null; wait "$SITL_PID" 2>/dev/null
	rm -rf "$OUT/ours-storage"
	"$SITL" --udp "$GCS_PORT" --autopilot-port "$AP_PORT" --speed "$SPEED" --storage "$OUT/ours-storage" \
		> "$OUT/sitl-offb.log" 2>&1 &
	SITL_PID=$!
	sleep 1
	timeout 600 "$PY" "$OFFB" --url "udpin:127.0.0.1:$GCS_PORT" --speed "$SPEED" > "$OUT/ours-offb.out" 2> "$OUT/ours-offb.err"
	echo "ours (offboard fence breach): rc=$? ($OUT/ours-offb.out)"
	kill "$SITL_PID" 2>/dev/null; wait "$SITL_PID" 2>/dev/null
fi
cat "$OUT/px4.out" "$OUT/px4-offb.out" > "$OUT/px4.all" 2>/dev/null
cat "$OUT/ours.out" "$OUT/ours-offb.out" > "$OUT/ours.all" 2>/dev/null
"$PY" - "$OUT/px4.all" "$OUT/ours.all" <<'TABLE_PY' | tee "$OUT/table.md"
import sys
def load(p):
    d, order = {}, []
    try:
        for line in open(p):
            if ": " in line and not line.startswith(" "):
                k, v = line.rstrip("\n").split(": ", 1)
                if k not in d:
                    order.append(k)
                d[k] = v
    except FileNotFoundError:
        pass
    return d, order
a, oa = load(sys.argv[1]); b, ob = load(sys.argv[2])
keys = oa + [k for k in ob if k not in a]
print("| check | PX4 SITL (SIH) | ours | same? |")
print("|---|---|---|---|")
for k in keys:
    x, y = (d.get(k, "-").replace("\t", "").strip().replace("|", "\\|") for d in (a, b))
    print(f"| {k} | {x} | {y} | {'yes' if x == y else 'no'} |".replace("\n", " "))
TABLE_PY
