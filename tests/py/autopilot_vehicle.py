"""Plays the vehicle's side of the policy link with pymavlink, for the autopilot's tests.

usage: autopilot_vehicle.py --port P [--sysid S] [--states N] [--realtime HZ]
                            [--switch-at K] [--answer-timeout S] [--airframe KIND]

Listens on udpin:127.0.0.1:P (the autopilot connects with udpout: and talks first), answers its
SET_MESSAGE_INTERVAL, sends HEARTBEAT (PX4 quadrotor in Neural Control, the policy's mode),
HOME_POSITION and MISSION_CURRENT at 1 Hz, serves a 2-item mission over the mission protocol,
then sends N HIL_STATE_QUATERNION (+ HIL_SENSOR) of a level, still vehicle 1 m above home. In
lockstep (the default) it waits for each state's HIL_ACTUATOR_CONTROLS before the next; with
--realtime HZ it streams states at HZ and collects whatever answers come. From state K on
(--switch-at) the current mission item is 1. Prints `name: value` lines; exits non-zero when the
link never came up.

The handshake (issue 17): the vehicle answers PARAM_REQUEST_READ of its airframe parameters
(SYS_AUTOSTART, SIH_*, SIM_GZ_EC_*) and MAV_CMD_REQUEST_MESSAGE(MESSAGE_INTERVAL) as PX4 does.
--airframe test (default) describes the airframe of the test models (px4_quad, rotors 150-1000
rad/s, autopilot_make_model.py); crazyflie a Crazyflie; none answers no parameter (a PX4 without
SIH), so the autopilot refuses it.

Mission: item 0 = gate 10 m north of home at 5 m, facing north; item 1 = gate 10 m north and
10 m east at 6 m, facing east; both 3 m wide (param2 = 1.5) and 2 m high (param3 = 1.0).
"""
import argparse
import math
import os
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

# PX4 SITL's default home (mission::PX4_SITL_HOME).
HOME_LAT, HOME_LON, HOME_ALT_M = 47.397742, 8.545594, 488.0
# PX4's CONSTANTS_RADIUS_OF_EARTH (src/lib/geo/geo.h), m.
EARTH_RADIUS_M = 6371000.0
AUTOPILOT_COMPID = 191
# The mode in which a policy flies: AUTO (4) sub mode EXTERNAL1 (11), "Neural Control" as PX4's
# mc_nn_control registers it (px4_custom_mode.h); OFFBOARD (6) is the ground station's setpoints.
PX4_NEURAL_CONTROL_MODE = (4 << 16) | (11 << 24)


def offset_e7(north_m, east_m):
    """degE7 of a point north/east of home (small offsets: spherical Earth, PX4's radius)."""
    lat = HOME_LAT + math.degrees(north_m / EARTH_RADIUS_M)
    lon = HOME_LON + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT))))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


# The airframe parameters (policy_wire::airframe): name -> (value, int32).
X500 = {
    "SYS_AUTOSTART": (4001, True), "SIH_MASS": (2.0643, False), "SIH_IXX": (0.023891, False),
    "SIH_IYY": (0.023891, False), "SIH_IZZ": (0.044, False), "SIH_T_MAX": (8.54858, False),
    "SIH_Q_MAX": (0.1367773, False), "SIH_L_ROLL": (0.174, False), "SIH_L_PITCH": (0.174, False),
    "SIH_T_TAU": (0.0125, False),
}
AIRFRAMES = {
    # The test models' rotor limits: 150-1000 rad/s.
    "test": dict(X500, **{f"SIM_GZ_EC_MIN{i}": (150, True) for i in range(1, 5)},
                 **{f"SIM_GZ_EC_MAX{i}": (1000, True) for i in range(1, 5)}),
    "crazyflie": dict(
        {"SYS_AUTOSTART": (4901, True), "SIH_MASS": (0.027, False), "SIH_IXX": (3.85e-6, False),
         "SIH_IYY": (3.85e-6, False), "SIH_IZZ": (5.9675e-6, False),
         "SIH_T_MAX": (0.148829, False), "SIH_Q_MAX": (8.877e-4, False),
         "SIH_L_ROLL": (0.028, False), "SIH_L_PITCH": (0.028, False),
         "SIH_T_TAU": (0.15, False)},
        **{f"SIM_GZ_EC_MIN{i}": (0, True) for i in range(1, 5)},
        **{f"SIM_GZ_EC_MAX{i}": (2273, True) for i in range(1, 5)}),
    "none": {},
}

GATES = [  # (north m, east m, altitude above home m, yaw deg)
    (10.0, 0.0, 5.0, 0.0),
    (10.0, 10.0, 6.0, 90.0),
]


class Vehicle:
    def __init__(self, port, sysid, airframe="test"):
        self.m = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=1,
            dialect="common",
        )
        self.sysid = sysid
        self.current = 0
        self.interval_us = None
        self.mission_requests = 0
        self.mission_acked = 0
        self.statustexts = []
        self.answers = {}  # time_usec -> msg
        self.releases = []  # time_usec of each release
        self.answer_order = []
        self.other_heartbeat = None
        self.next_1hz = 0.0
        self.params = AIRFRAMES[airframe]
        self.param_reads = 0

    def from_autopilot(self, msg):
        return (msg.get_srcSystem() == self.sysid
                and msg.get_srcComponent() == AUTOPILOT_COMPID)

    def send_1hz(self, force=False):
        now = time.monotonic()
        if not force and now < self.next_1hz:
            return
        self.next_1hz = now + 1.0
        mav = self.m.mav
        mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4,
            mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            PX4_NEURAL_CONTROL_MODE, mavutil.mavlink.MAV_STATE_ACTIVE,
        )
        mav.home_position_send(
            int(HOME_LAT * 1e7), int(HOME_LON * 1e7), int(HOME_ALT_M * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        )
        self.send_current()

    def send_current(self):
        # pymavlink's common.xml predates MISSION_CURRENT.mission_id: the autopilot sees 0
        # and follows `total`.
        self.m.mav.mission_current_send(
            self.current, len(GATES), mavutil.mavlink.MISSION_STATE_ACTIVE, 0,
        )

    def item(self, seq):
        north, east, alt, yaw = GATES[seq]
        lat, lon = offset_e7(north, east)
        self.m.mav.mission_item_int_send(
            self.sysid_of_peer, AUTOPILOT_COMPID, seq,
            mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, int(seq == self.current), 1,
            0.0, 1.5, 1.0, yaw, lat, lon, alt, mavutil.mavlink.MAV_MISSION_TYPE_MISSION,
        )

    sysid_of_peer = 1

    def pump(self, timeout):
        """Handles what arrives within `timeout` s."""
        end = time.monotonic() + timeout
        while True:
            self.send_1hz()
            left = end - time.monotonic()
            msg = self.m.recv_match(blocking=True, timeout=max(0.0, min(left, 0.05)))
            if msg is not None:
                self.handle(msg)
            if time.monotonic() >= end:
                return

    def handle(self, msg):
        t = msg.get_type()
        if not self.from_autopilot(msg):
            return
        self.sysid_of_peer = msg.get_srcSystem()
        mav = self.m.mav
        if t == "HEARTBEAT":
            self.other_heartbeat = msg
        elif t == "COMMAND_LONG" and msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if int(msg.param1) == 115:
                self.interval_us = msg.param2
            mav.command_ack_send(
                msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                msg.get_srcSystem(), msg.get_srcComponent(),
            )
        elif t == "PARAM_REQUEST_READ":
            self.param_reads += 1
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            if name in self.params:  # an unknown name is not answered (PX4 the same)
                value, is_int = self.params[name]
                if is_int:  # int32 bytewise, as PX4 sends it
                    field = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                    ptype = mavutil.mavlink.MAV_PARAM_TYPE_INT32
                else:
                    field, ptype = float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
                mav.param_value_send(name.encode(), field, ptype, len(self.params), 0)
        elif t == "COMMAND_LONG" and msg.command == mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE:
            mav.command_ack_send(
                msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                msg.get_srcSystem(), msg.get_srcComponent(),
            )
            if int(msg.param1) == 244 and int(msg.param2) == 115:  # MESSAGE_INTERVAL
                mav.message_interval_send(115, int(self.interval_us or 10_000))
        elif t == "MISSION_REQUEST_LIST":
            self.mission_requests += 1
            mav.mission_count_send(
                msg.get_srcSystem(), msg.get_srcComponent(), len(GATES),
                mavutil.mavlink.MAV_MISSION_TYPE_MISSION,
            )
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if msg.seq < len(GATES):
                self.item(msg.seq)
        elif t == "MISSION_ACK":
            if msg.type == mavutil.mavlink.MAV_MISSION_ACCEPTED:
                self.mission_acked += 1
        elif t == "STATUSTEXT":
            self.statustexts.append(msg.text)
        elif t == "HIL_ACTUATOR_CONTROLS":
            if not msg.mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                # A release: the autopilot's policy no longer commands (policy_wire::actuator).
                self.releases.append(msg.time_usec)
                return
            self.answers[msg.time_usec] = msg
            self.answer_order.append(msg.time_usec)

    def send_state(self, time_usec):
        lat, lon = offset_e7(0.0, 0.0)
        alt_mm = int((HOME_ALT_M + 1.0) * 1000)
        mav = self.m.mav
        mav.hil_state_quaternion_send(
            time_usec, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, lat, lon, alt_mm,
            0, 0, 0, 0, 0, 0, 0, -1000,
        )
        mav.hil_sensor_send(
            time_usec, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 955.0, 0.0, 488.0, 20.0,
            0x1FFF, 0,
        )


def fmt(controls):
    return ",".join(f"{c:.4f}" for c in controls[:4])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--realtime", type=float, default=0.0, metavar="HZ")
    ap.add_argument("--switch-at", type=int, default=-1)
    ap.add_argument("--answer-timeout", type=float, default=1.0)
    ap.add_argument("--airframe", choices=sorted(AIRFRAMES), default="test")
    a = ap.parse_args()
    v = Vehicle(a.port, a.sysid, a.airframe)

    # The autopilot talks first; then the setup: interval, home, mission download.
    deadline = time.monotonic() + 15.0
    while v.other_heartbeat is None and time.monotonic() < deadline:
        msg = v.m.recv_match(blocking=True, timeout=0.1)
        if msg is not None:
            v.handle(msg)
    if v.other_heartbeat is None:
        print("error: no HEARTBEAT from the autopilot", file=sys.stderr)
        return 2
    v.send_1hz(force=True)
    while (v.interval_us is None or v.mission_acked == 0) and time.monotonic() < deadline:
        v.pump(0.05)
    if v.mission_acked == 0:
        print("error: the autopilot did not download the mission", file=sys.stderr)
        return 3
    # Give the autopilot a moment to convert the mission before the states start.
    v.pump(0.1)

    sent = []
    last_gate0 = None
    # The states' time steps are the stream's own (the autopilot measures its rate from them).
    dt_us = int(round(1e6 / a.realtime)) if a.realtime > 0 else 10_000
    period = 1.0 / a.realtime if a.realtime > 0 else 0.0
    t_next = time.monotonic()
    for i in range(a.states):
        if i == a.switch_at:
            v.current = 1
            v.send_current()
            if v.answer_order:
                last_gate0 = v.answers[v.answer_order[-1]]
        time_usec = (i + 1) * dt_us
        v.send_state(time_usec)
        sent.append(time_usec)
        if a.realtime > 0:
            t_next += period
            v.pump(max(0.0, t_next - time.monotonic()))
        else:
            end = time.monotonic() + a.answer_timeout
            while time_usec not in v.answers and time.monotonic() < end:
                v.pump(0.002)
    v.pump(0.3)

    answers = [v.answers[t] for t in v.answer_order]
    sent_set = set(sent)
    print(f"autopilot_type: {v.other_heartbeat.type}")
    print(f"autopilot_autopilot: {v.other_heartbeat.autopilot}")
    print(f"autopilot_status: {v.other_heartbeat.system_status}")
    print(f"interval_us: {v.interval_us}")
    print(f"mission_downloads: {v.mission_acked}")
    print(f"param_reads: {v.param_reads}")
    print(f"states_sent: {len(sent)}")
    print(f"answers: {len(answers)}")
    print(f"releases: {len(v.releases)}")
    print(f"answered_states: {len(sent_set & set(v.answers))}")
    print(f"unknown_answers: {sum(1 for t in v.answer_order if t not in sent_set)}")
    dup = len(v.answer_order) - len(set(v.answer_order))
    print(f"duplicate_answers: {dup}")
    if answers:
        allc = [c for m in answers for c in m.controls[:4]]
        print(f"control_min: {min(allc):.6f}")
        print(f"control_max: {max(allc):.6f}")
        print(f"extra_nonzero: {sum(1 for m in answers for c in m.controls[4:] if c != 0.0)}")
        print(f"flags: {','.join(sorted({str(m.flags) for m in answers}))}")
        print(f"mode: {','.join(sorted({str(m.mode) for m in answers}))}")
        print(f"controls_first: {fmt(answers[0].controls)}")
        print(f"controls_last: {fmt(answers[-1].controls)}")
        if last_gate0 is not None:
            print(f"controls_gate0: {fmt(last_gate0.controls)}")
    for s in v.statustexts:
        print(f"statustext: {s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
