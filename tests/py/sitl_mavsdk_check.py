"""MAVSDK (the C++ library that PyPI's `mavsdk` 4.x carries, native binding) against `sitl`.

Usage: sitl_mavsdk_check.py PORT

Connects as MAVSDK users do (`udpin://...:PORT`, loopback here), waits until MAVSDK reports the
vehicle healthy and armable, reads the flight mode and parameters, arms, takes off, goes to a
point (DO_REPOSITION), orbits (DO_ORBIT), lands, and waits for the auto-disarm. Prints `mavsdk NAME: ok` per step; fails with what was seen otherwise.
"""

import math
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action, OrbitYawBehavior
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import Telemetry


def wait(pred, timeout, what):
    end = time.time() + timeout
    while time.time() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


port = int(sys.argv[1])
sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
res = sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
print(f"mavsdk add_connection: {res}", flush=True)
system = wait(lambda: sdk.first_autopilot(1.0), 15, "an autopilot")
print("mavsdk connected: ok", flush=True)
tel = Telemetry(system)
act = Action(system)
health = wait(lambda: (lambda h: h if h.is_armable and h.is_global_position_ok and h.is_home_position_ok else None)(tel.health()), 30,
              "health: armable, global position and home ok")
print("mavsdk health_armable: ok", flush=True)
print(f"mavsdk flight_mode: {tel.flight_mode().name}", flush=True)
# Integer parameters as a PX4 user's MAVSDK reads and writes them (bytewise on the wire).
par = Param(system)
cells = par.get_param_int("BAT1_N_CELLS")
assert cells == 4, f"BAT1_N_CELLS read as {cells}"
par.set_param_int("NAV_DLL_ACT", 2)
assert par.get_param_int("NAV_DLL_ACT") == 2
par.set_param_int("NAV_DLL_ACT", 0)
assert abs(par.get_param_float("MIS_TAKEOFF_ALT") - 2.5) < 1e-6
# The setup parameters QGroundControl reads, with a PX4 x500 SITL's values.
assert par.get_param_int("SYS_AUTOSTART") == 4001
assert par.get_param_int("CAL_ACC0_ID") == 1310988
assert par.get_param_int("COM_DL_LOSS_T") == 10
print("mavsdk param_int: ok", flush=True)
act.set_takeoff_altitude(3.0)
act.arm()
print("mavsdk arm: ok", flush=True)
act.takeoff()
wait(lambda: tel.position().relative_altitude_m > 2.6, 30, "take-off to 3 m")
print("mavsdk takeoff: ok", flush=True)
# goto_location is DO_REPOSITION (COMMAND_INT, yaw in degrees here, radians on the wire).
home = tel.home()
north = home.latitude_deg + 8 / 111_111
act.goto_location(north, home.longitude_deg, home.absolute_altitude_m + 5.0, 90.0)
wait(lambda: abs(tel.position().latitude_deg - north) * 111_111 < 0.7
     and abs(tel.position().relative_altitude_m - 5.0) < 0.5, 40, "goto 8 m north, 5 m up")
print("mavsdk goto_location: ok", flush=True)
# do_orbit is DO_ORBIT: circling home at 4 m.
act.do_orbit(4.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, home.latitude_deg,
             home.longitude_deg, home.absolute_altitude_m + 5.0)


def on_circle():
    p = tel.position()
    dn = (p.latitude_deg - home.latitude_deg) * 111_111
    de = (p.longitude_deg - home.longitude_deg) * 111_111 * math.cos(math.radians(home.latitude_deg))
    mode = tel.flight_mode().name
    seen.append((round(math.hypot(dn, de), 1), mode))
    # MAVSDK names PX4's POSCTL.ORBIT by its main mode.
    return abs(math.hypot(dn, de) - 4.0) < 0.7 and mode == "POSCTL"


seen = []
try:
    wait(on_circle, 40, "orbiting home at 4 m in POSCTL (ORBIT)")
except AssertionError:
    print("mavsdk orbit_seen:", seen[-5:], flush=True)
    raise
print("mavsdk do_orbit: ok", flush=True)
act.land()
wait(lambda: not tel.armed(), 60, "landing and auto-disarm")
print("mavsdk land_disarm: ok", flush=True)
