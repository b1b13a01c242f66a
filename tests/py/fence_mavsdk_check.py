"""MAVSDK (PyPI's `mavsdk` 4.x, native binding) uploads a geofence to `sitl` and sees it enforced.

Usage: fence_mavsdk_check.py PORT

As a MAVSDK user: `Geofence.upload_geofence` with an inclusion square of 30 m around home (read
back with `download_geofence`), GF_ACTION = 3 (return) with `set_param_int`, arm, take off,
`goto_location` 70 m north. The vehicle must switch to RETURN_TO_LAUNCH near the fence line, say
PX4's "Geofence violation" (MAVSDK's status text), return and land at home, and disarm. Prints
`mavsdk_fence NAME: ok` per step; fails with what was seen otherwise.
"""

import math
import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.geofence.geofence import FenceType, Geofence, GeofenceData, Point, Polygon
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

# Metres per degree of latitude on PX4's sphere (6 371 000 m).
M_PER_DEG = 6_371_000.0 * math.pi / 180.0


def wait(pred, timeout, what):
    end = time.time() + timeout
    while time.time() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}; texts: {TEXTS[-8:]}")


def ok(name):
    print(f"mavsdk_fence {name}: ok", flush=True)


TEXTS = []
MODES = []
lock = threading.Lock()

port = int(sys.argv[1])
sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
system = wait(lambda: sdk.first_autopilot(1.0), 15, "an autopilot")
tel = Telemetry(system)
act = Action(system)
fence = Geofence(system)
par = Param(system)
wait(lambda: (lambda h: h.is_armable and h.is_home_position_ok)(tel.health()), 30, "armable with a home")
ok("connected")


def on_text(t, _ud):
    with lock:
        TEXTS.append(t.text)


def on_mode(mo, _ud):
    with lock:
        if not MODES or MODES[-1] != mo:
            MODES.append(mo)


tel.subscribe_status_text(on_text)
tel.subscribe_flight_mode(on_mode)

home = tel.home()
lat0, lon0 = home.latitude_deg, home.longitude_deg
dlon = 1.0 / (M_PER_DEG * math.cos(math.radians(lat0)))


def at(north_m, east_m):
    return Point(lat0 + north_m / M_PER_DEG, lon0 + east_m * dlon)


H = 30.0
square = Polygon([at(-H, -H), at(H, -H), at(H, H), at(-H, H)], FenceType.INCLUSION)
fence.upload_geofence(GeofenceData([square], []))
back = fence.download_geofence()
assert len(back.polygons) == 1 and len(back.polygons[0].points) == 4, str(back)
assert back.polygons[0].fence_type == FenceType.INCLUSION, str(back)
ok("upload_download")

par.set_param_int("GF_ACTION", 3)
assert par.get_param_int("GF_ACTION") == 3
par.set_param_float("RTL_RETURN_ALT", 5.0)
act.set_takeoff_altitude(3.0)
act.arm()
act.takeoff()
wait(lambda: tel.position().relative_altitude_m > 2.6, 30, "take-off to 3 m")
ok("takeoff")

target = at(70.0, 0.0)
act.goto_location(target.latitude_deg, target.longitude_deg, home.absolute_altitude_m + 3.0, float("nan"))
wait(lambda: FlightMode.RETURN_TO_LAUNCH in MODES, 60, "RETURN_TO_LAUNCH after the breach")
p = tel.position()
north = (p.latitude_deg - lat0) * M_PER_DEG
assert 28.0 < north < 40.0, f"returned {north:.1f} m north; the fence is at {H} m"
wait(lambda: any(t == "Geofence violation: approaching or outside geofence" for t in TEXTS), 5,
     "PX4's geofence violation text")
ok("breach_return")

wait(lambda: not tel.armed(), 90, "the return to land and disarm")
p = tel.position()
d = math.hypot((p.latitude_deg - lat0) * M_PER_DEG, (p.longitude_deg - lon0) / dlon)
assert d < 1.5, f"landed {d:.1f} m from home"
ok("landed_home")
print(f"mavsdk_fence_landing_from_home_m: {d:.2f} m", flush=True)
