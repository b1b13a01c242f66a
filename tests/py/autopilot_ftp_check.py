"""The autopilot as a MAVLink component, reached through the vehicle's GCS link (the vehicle
routes by target to component 191), with pymavlink as a ground station.

usage: autopilot_ftp_check.py GCS_PORT POLICIES_DIR CHECK [CHECK...]

Checks (each prints `check NAME: ok` or fails naming what was expected and what was seen):
  list     AUTOPILOT_VERSION of component 191 says MAV_PROTOCOL_CAPABILITY_FTP (the spec's
           protocol discovery); pymavlink's own FTP client (pymavlink.mavftp) lists the
           autopilot's `/`: the policies directory's files with their sizes, as on disk
  params   PARAM_REQUEST_LIST to (S, 191): the AP_* parameters from component 191 only;
           PARAM_EXT_REQUEST_READ AP_POLICY: the active policy's name; PARAM_SET of a
           read-only one: PARAM_ERROR READ_ONLY; an unknown command: COMMAND_ACK UNSUPPORTED
  silent   the autopilot's HEARTBEAT does not reach the ground station (PX4 forwards no
           heartbeats), so a client locks onto the flight controller (component 1)
"""
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavftp, mavutil  # noqa: E402

m = mavutil.mavlink
AP = 191
PORT = int(sys.argv[1])
DIR = sys.argv[2]
conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=255, source_component=190)


def gcs_heartbeat():
    conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)


def wait(types, pred, timeout, what):
    end = time.time() + timeout
    while time.time() < end:
        r = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if r is not None and pred(r):
            return r
    raise AssertionError(f"waited {timeout} s for {what}")


def vehicle():
    end = time.time() + 30
    while time.time() < end:
        gcs_heartbeat()
        r = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if r is not None and r.get_srcComponent() == 1:
            return r.get_srcSystem()
    raise AssertionError("no HEARTBEAT of the flight controller")


SYS = vehicle()


def check_list():
    conn.mav.command_long_send(SYS, AP, m.MAV_CMD_REQUEST_MESSAGE, 0, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    v = wait("AUTOPILOT_VERSION", lambda r: r.get_srcComponent() == AP, 5, "AUTOPILOT_VERSION of component 191")
    assert v.capabilities & m.MAV_PROTOCOL_CAPABILITY_FTP, f"capabilities {v.capabilities:#x} lack FTP"
    settings = mavftp.MAVFTPSettings(
        [
            ("debug", int, 0),
            ("pkt_loss_tx", int, 0),
            ("pkt_loss_rx", int, 0),
            ("max_backlog", int, 5),
            ("burst_read_size", int, 239),
            ("write_size", int, 239),
            ("write_qsize", int, 5),
            ("idle_detection_time", float, 1.2),
            ("read_retry_time", float, 1.0),
            ("retry_time", float, 0.5),
        ]
    )
    ftp = mavftp.MAVFTP(conn, target_system=SYS, target_component=AP, settings=settings)
    ret = ftp.cmd_list(["/"])
    assert ret.error_code == mavftp.FtpError.Success, f"list /: error {ret.error_code}"
    got = {e.name: e.size_b for e in (ret.directory_listing or []) if not e.is_dir}
    want = {n: os.path.getsize(os.path.join(DIR, n)) for n in os.listdir(DIR) if os.path.isfile(os.path.join(DIR, n))}
    assert got == want, f"listed {got}, on disk {want}"


def check_params():
    conn.mav.param_request_list_send(SYS, AP)
    names = {}
    end = time.time() + 10
    while time.time() < end and len(names) < 6:
        r = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if r is None:
            continue
        assert r.get_srcComponent() == AP, f"PARAM_VALUE {r.param_id} from component {r.get_srcComponent()}"
        names[r.param_id] = r.param_value
    want = {"AP_RATE_HZ", "AP_LOCKSTEP", "AP_FAULT_RUN", "AP_STALE_MS", "AP_POL_CRC", "AP_POL_SWAPS"}
    assert set(names) == want, f"parameters {sorted(names)}, expected {sorted(want)}"
    assert names["AP_RATE_HZ"] == 50.0, f"AP_RATE_HZ {names['AP_RATE_HZ']}"
    conn.mav.param_ext_request_read_send(SYS, AP, b"AP_POLICY", -1)
    r = wait("PARAM_EXT_VALUE", lambda r: r.param_id == "AP_POLICY", 5, "PARAM_EXT_VALUE AP_POLICY")
    assert r.param_value.split("\0")[0] == "uav.onnx", f"AP_POLICY {r.param_value!r}"
    conn.mav.param_set_send(SYS, AP, b"AP_RATE_HZ", 10.0, m.MAV_PARAM_TYPE_REAL32)
    r = wait("PARAM_ERROR", lambda r: r.get_srcComponent() == AP, 5, "PARAM_ERROR")
    assert r.error == m.MAV_PARAM_ERROR_READ_ONLY, f"PARAM_ERROR {r.error}"
    conn.mav.command_long_send(SYS, AP, m.MAV_CMD_DO_SET_MODE, 0, 0, 0, 0, 0, 0, 0, 0)
    r = wait("COMMAND_ACK", lambda r: r.get_srcComponent() == AP, 5, "COMMAND_ACK of component 191")
    assert r.result == m.MAV_RESULT_UNSUPPORTED, f"result {r.result}"
    assert (r.target_system, r.target_component) == (255, 190), f"ACK for {r.target_system}/{r.target_component}"


def check_silent():
    end = time.time() + 3.5
    comps = set()
    while time.time() < end:
        r = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if r is not None:
            comps.add(r.get_srcComponent())
    assert comps == {1}, f"heartbeats from components {sorted(comps)}"


for name in sys.argv[3:]:
    globals()[f"check_{name}"]()
    print(f"check {name}: ok", flush=True)
