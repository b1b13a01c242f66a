"""OFFBOARD from a ground station, as a MAVSDK (PyPI `mavsdk` 4.x, native binding) and a
pymavlink user flies it against `sitl`.

Usage: offboard_check.py mavsdk PORT | offboard_check.py pymavlink PORT

mavsdk: takes off, checks that `offboard.start()` without a setpoint fails (MAVSDK's own check,
as against PX4), starts OFFBOARD on a velocity setpoint, flies a velocity leg, a 6 m square of
position setpoints and a global position setpoint (altitude above home), each checked reached
through MAVSDK's telemetry (LOCAL_POSITION_NED), then `offboard.stop()` and lands. With an
autopilot streaming on the policy link, it also asserts that the vehicle never announced
"Policy in control" (OFFBOARD is the ground station's).

pymavlink: armed and flying, DO_SET_MODE OFFBOARD without a setpoint stream is refused
(TEMPORARILY_REJECTED, "Switching to Offboard is currently not available"); with a stream it is
accepted; when the stream stops, "Failsafe activated" and COM_OBL_RC_ACT's Position mode follow.

Prints `offboard NAME: ok` per step; fails with what was seen otherwise. No fixed waits: every
wait is a condition polled until a deadline.
"""

import math
import sys
import time


def wait(pred, timeout, what):
    end = time.time() + timeout
    while time.time() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def ok(name):
    print(f"offboard {name}: ok", flush=True)


def run_mavsdk(port):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import (
        Offboard,
        OffboardError,
        OffboardResult,
        PositionGlobalYaw,
        PositionNedYaw,
        VelocityNedYaw,
    )
    from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = wait(lambda: sdk.first_autopilot(1.0), 15, "an autopilot")
    tel = Telemetry(system)
    act = Action(system)
    off = Offboard(system)
    texts = []
    tel.subscribe_status_text(lambda t, _ud: texts.append(t.text))
    wait(lambda: (lambda h: h.is_armable and h.is_local_position_ok)(tel.health()), 30,
         "health: armable, local position ok")
    ok("connected")

    act.set_takeoff_altitude(3.0)
    act.arm()
    act.takeoff()
    wait(lambda: tel.position().relative_altitude_m > 2.7, 30, "take-off to 3 m")
    ok("takeoff")

    try:
        off.start()
        raise AssertionError("offboard.start() without a setpoint succeeded")
    except OffboardError as e:
        assert e.result == OffboardResult.NO_SETPOINT_SET, e
    ok("start_needs_a_setpoint")

    def ned():
        return tel.position_velocity_ned()

    # A velocity leg: 1 m/s north, heading north; checked flown at that speed on the way.
    off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    off.start()
    wait(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 10, "flight mode OFFBOARD")
    ok("start")
    n0 = ned().position.north_m
    pv = wait(lambda: (lambda p: p if p.position.north_m > n0 + 3.0 else None)(ned()), 30,
              "3 m north at 1 m/s")
    v = pv.velocity
    assert abs(v.north_m_s - 1.0) < 0.2 and abs(v.east_m_s) < 0.2 and abs(v.down_m_s) < 0.2, v
    ok("velocity_ned")

    # A 6 m square of position setpoints at 4 m, each corner reached and held.
    square = [(0.0, 0.0), (6.0, 0.0), (6.0, 6.0), (0.0, 6.0), (0.0, 0.0)]
    for north, east in square:
        yaw = math.degrees(math.atan2(east, north)) if (north, east) != (0.0, 0.0) else 0.0
        off.set_position_ned(PositionNedYaw(north, east, -4.0, yaw))

        def there(north=north, east=east):
            p = ned()
            d = math.dist((p.position.north_m, p.position.east_m, p.position.down_m),
                          (north, east, -4.0))
            speed = math.hypot(p.velocity.north_m_s, p.velocity.east_m_s)
            return p if d < 0.3 and speed < 0.3 else None

        p = wait(there, 40, f"the corner ({north}, {east}, -4)")
        print(f"offboard corner: {p.position.north_m:.2f} {p.position.east_m:.2f} "
              f"{p.position.down_m:.2f}", flush=True)
    ok("position_square")

    # A global setpoint (SET_POSITION_TARGET_GLOBAL_INT, altitude above home): 5 m north of
    # home at 5 m, checked reached in the local frame.
    home = tel.home()
    north_deg = 5.0 / 111_195.0  # metres to degrees of latitude (mean Earth radius)
    off.set_position_global(PositionGlobalYaw(home.latitude_deg + north_deg, home.longitude_deg,
                                              5.0, 0.0, PositionGlobalYaw.AltitudeType.REL_HOME))

    def there_global():
        p = ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), (5.0, 0.0, -5.0)) < 0.3

    wait(there_global, 40, "5 m north of home at 5 m (global setpoint)")
    ok("position_global")

    off.stop()
    wait(lambda: tel.flight_mode() != FlightMode.OFFBOARD, 10, "OFFBOARD left after stop()")
    ok("stop")
    act.land()
    wait(lambda: not tel.armed(), 60, "landing and auto-disarm")
    ok("land")
    assert not any("Policy in control" in t for t in texts), texts
    ok("never_the_policy")


def run_pymavlink(port):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190)
    m = mavutil.mavlink
    conn.wait_heartbeat(timeout=30)
    last = {"t": 0.0}

    def beat():
        # A ground station's 1 Hz heartbeat, so the vehicle knows one is there.
        if time.time() - last["t"] > 1.0:
            last["t"] = time.time()
            conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv_until(pred, timeout, what, each=None):
        end = time.time() + timeout
        while time.time() < end:
            beat()
            if each:
                each()
            msg = conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and pred(msg):
                return msg
        raise AssertionError(f"timed out waiting for {what}")

    def command(cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        conn.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = recv_until(lambda x: x.get_type() == "COMMAND_ACK" and x.command == cmd, 5,
                         f"COMMAND_ACK {cmd}")
        return ack.result

    def mode_of(hb):
        return ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF)

    hold_pos = 0b1001_1111_1000  # velocities, accelerations and yaw rate ignored

    def setpoint():
        conn.mav.set_position_target_local_ned_send(0, 1, 1, m.MAV_FRAME_LOCAL_NED, hold_pos,
                                                   2.0, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0.0, 0)

    recv_until(lambda x: x.get_type() == "SYS_STATUS", 10, "telemetry")
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert command(m.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == m.MAV_RESULT_ACCEPTED
    recv_until(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and x.relative_alt > 2000, 30,
               "take-off")
    ok("takeoff")

    assert command(m.MAV_CMD_DO_SET_MODE, 1, 6) == m.MAV_RESULT_TEMPORARILY_REJECTED
    recv_until(lambda x: x.get_type() == "STATUSTEXT"
               and x.text == "Switching to Offboard is currently not available", 5,
               "PX4's refusal")
    ok("refused_without_stream")

    # A 20 Hz stream (as MAVSDK sends), then the switch; the vehicle flies to (2, 0, -3).
    stream = {"next": 0.0, "on": True}

    def pump():
        if stream["on"] and time.time() >= stream["next"]:
            stream["next"] = time.time() + 0.05
            setpoint()

    end = time.time() + 0.5
    while time.time() < end:
        pump()
        conn.recv_match(blocking=True, timeout=0.02)
    assert command(m.MAV_CMD_DO_SET_MODE, 1, 6) == m.MAV_RESULT_ACCEPTED
    recv_until(lambda x: x.get_type() == "HEARTBEAT" and x.type != m.MAV_TYPE_GCS
               and mode_of(x) == (6, 0), 5, "OFFBOARD in the heartbeat", pump)
    recv_until(lambda x: x.get_type() == "LOCAL_POSITION_NED"
               and math.dist((x.x, x.y, x.z), (2.0, 0.0, -3.0)) < 0.3, 40,
               "the setpoint (2, 0, -3) reached", pump)
    ok("flies_setpoints")

    stream["on"] = False
    recv_until(lambda x: x.get_type() == "STATUSTEXT" and x.text == "Failsafe activated", 10,
               "the offboard loss failsafe")
    recv_until(lambda x: x.get_type() == "HEARTBEAT" and x.type != m.MAV_TYPE_GCS
               and mode_of(x)[0] == 3, 5, "POSCTL (COM_OBL_RC_ACT 0)")
    ok("loss_failsafe")


if __name__ == "__main__":
    which, port = sys.argv[1], int(sys.argv[2])
    {"mavsdk": run_mavsdk, "pymavlink": run_pymavlink}[which](port)
