"""MAVLink FTP checks of a running `sitl`, with pymavlink's own FTP client (pymavlink.mavftp)
and with hand-made FILE_TRANSFER_PROTOCOL messages, over loopback UDP.

Usage: ftp_check.py PORT STORAGE_DIR CHECK [CHECK...]

Listens as a ground station does (`udpin:127.0.0.1:PORT`), waits for the vehicle's heartbeat,
then runs each named check; prints `check NAME: ok` or fails with an assertion naming what was
expected and what was seen. STORAGE_DIR is the vehicle's `--storage` (what the server writes is
compared with what is on disk there). Checks: capability, transfer, hostile, resend, ulog.
"""

import os
import struct
import sys
import tempfile
import time
import zlib

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink import mavftp  # noqa: E402

m = mavutil.mavlink

PORT = int(sys.argv[1])
STORAGE = sys.argv[2]
conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=255, source_component=190)

# The spec's opcodes and NAK codes (mavlink-devguide en/services/ftp.md).
OP_TERMINATE, OP_RESET, OP_LIST, OP_OPEN_RO, OP_READ, OP_CREATE, OP_WRITE = 1, 2, 3, 4, 5, 6, 7
OP_MKDIR, OP_ACK, OP_NAK = 9, 128, 129
ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 9, 10


def mavlink_crc32(data):
    """The MAVLink CRC32 (no initial or final inversion), as MAVProxy computes it."""
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


def ftp_client():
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
    return mavftp.MAVFTP(conn, target_system=conn.target_system, target_component=1, settings=settings)


def listing(ftp, path):
    ret = ftp.cmd_list([path])
    assert ret.error_code == mavftp.FtpError.Success, f"list {path}: error {ret.error_code}"
    return {e.name: e for e in (ret.directory_listing or [])}


def check_capability():
    """AUTOPILOT_VERSION advertises FTP (the spec's "Protocol Discovery")."""
    conn.mav.command_long_send(conn.target_system, 1, m.MAV_CMD_REQUEST_MESSAGE, 0,
                               m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    v = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
    assert v is not None, "no AUTOPILOT_VERSION"
    assert v.capabilities & m.MAV_PROTOCOL_CAPABILITY_FTP, f"capabilities {v.capabilities:#x} lack FTP"


def check_transfer():
    """pymavlink's client: mkdir, put (CreateFile/WriteFile), list, CRC32, get (burst read),
    rename, rm, rmdir; contents and CRC compared with the local file and the vehicle's disk."""
    ftp = ftp_client()
    # 50 000 bytes: not a whole number of 239-byte chunks, more than one 35 000-byte burst.
    data = bytes((i * 131 + i // 239) & 0xFF for i in range(50_000))
    tmp = tempfile.mkdtemp(prefix="ftp_check_")
    local = os.path.join(tmp, "up.bin")
    with open(local, "wb") as f:
        f.write(data)
    ret = ftp.cmd_mkdir(["/policies"])
    assert ret.error_code in (mavftp.FtpError.Success, mavftp.FtpError.FileExists), f"mkdir: {ret.error_code}"
    ftp.cmd_put([local, "/policies/up.bin"])
    ret = ftp.process_ftp_reply("CreateFile", timeout=60)
    assert ret.error_code == mavftp.FtpError.Success, f"put: error {ret.error_code}"
    on_disk = open(os.path.join(STORAGE, "policies", "up.bin"), "rb").read()
    assert on_disk == data, f"the vehicle stored {len(on_disk)} bytes, not the {len(data)} sent"
    entries = listing(ftp, "/policies")
    assert "up.bin" in entries and entries["up.bin"].size_b == len(data), f"list: {entries}"
    assert "policies" in listing(ftp, "/"), "list / lacks policies"
    crc = ftp.cmd_crc(["/policies/up.bin"])
    assert crc.error_code == mavftp.FtpError.Success, f"crc: error {crc.error_code}"
    # The client only logs the number: ask again by hand to read it.
    got = raw_crc("/policies/up.bin")
    assert got == mavlink_crc32(data), f"CRC32 {got:#010x}, local {mavlink_crc32(data):#010x}"
    back = os.path.join(tmp, "down.bin")
    ftp.cmd_get(["/policies/up.bin", back])
    ret = ftp.process_ftp_reply("OpenFileRO", timeout=60)
    assert ret.error_code == mavftp.FtpError.Success, f"get: error {ret.error_code}"
    down = open(back, "rb").read()
    assert down == data, f"got {len(down)} bytes back, differing from the {len(data)} put"
    ret = ftp.cmd_rename(["/policies/up.bin", "/policies/moved.bin"])
    assert ret.error_code == mavftp.FtpError.Success, f"rename: {ret.error_code}"
    assert os.path.exists(os.path.join(STORAGE, "policies", "moved.bin"))
    ret = ftp.cmd_rm(["/policies/moved.bin"])
    assert ret.error_code == mavftp.FtpError.Success, f"rm: {ret.error_code}"
    assert "moved.bin" not in listing(ftp, "/policies")
    ret = ftp.cmd_rmdir(["/policies"])
    assert ret.error_code == mavftp.FtpError.Success, f"rmdir: {ret.error_code}"
    assert not os.path.exists(os.path.join(STORAGE, "policies"))


SEQ = [1000]


def request(opcode, data=b"", session=0, offset=0, size=None, target_system=None, target_component=1, seq=None):
    """Sends one request; returns its sequence number."""
    if seq is None:
        SEQ[0] = (SEQ[0] + 1) & 0xFFFF
        seq = SEQ[0]
    if size is None:
        size = len(data)
    hdr = struct.pack("<HBBBBBBI", seq, session, opcode, size, 0, 0, 0, offset)
    payload = list(hdr + data) + [0] * (251 - len(hdr) - len(data))
    ts = conn.target_system if target_system is None else target_system
    conn.mav.file_transfer_protocol_send(0, ts, target_component, payload)
    return seq


def reply(timeout=5.0):
    """The next FTP reply addressed to us: (seq, opcode, req_opcode, session, data)."""
    end = time.time() + timeout
    while time.time() < end:
        r = conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.2)
        if r is None or r.target_system != 255 or r.target_component != 190:
            continue
        p = bytes(r.payload)
        seq, session, opcode, size, req_opcode, _bc, _pad, _offset = struct.unpack("<HBBBBBBI", p[:12])
        return seq, opcode, req_opcode, session, p[12:12 + size]
    raise AssertionError("no FTP reply")


def raw_crc(path):
    seq = request(14, path.encode())
    s, opcode, _req, _session, data = reply(10)
    assert s == (seq + 1) & 0xFFFF and opcode == OP_ACK, f"CRC of {path}: {opcode} {data}"
    return struct.unpack("<I", data[:4])[0]


def check_hostile():
    """Paths that leave the root are refused with FileProtected; a request for another system or
    component gets no answer (the one after it is the next answer)."""
    outside = os.path.join(os.path.dirname(os.path.abspath(STORAGE)), "outside_secret")
    with open(outside, "w") as f:
        f.write("secret")
    for path in ["../outside_secret", "/../outside_secret", "log/../../outside_secret"]:
        for op in (OP_OPEN_RO, OP_CREATE, OP_LIST):
            seq = request(op, path.encode())
            s, opcode, req, _session, data = reply()
            assert s == (seq + 1) & 0xFFFF and req == op, f"{path}: reply {s} to {req}, asked {seq}"
            assert opcode == OP_NAK and data[:1] == bytes([ERR_FILE_PROTECTED]), f"{path} op {op}: {opcode} {data}"
    assert open(outside).read() == "secret"
    # Not ours: another system, another component.
    request(OP_LIST, b"/", target_system=(conn.target_system % 250) + 1)
    request(OP_LIST, b"/", target_component=191)
    seq = request(OP_LIST, b"/nope")
    s, opcode, req, _session, data = reply()
    assert s == (seq + 1) & 0xFFFF, f"answered a request that was not for us: {s} (ours {seq})"
    assert opcode == OP_NAK and data[:1] == bytes([ERR_FILE_NOT_FOUND]), f"/nope: {opcode} {data}"
    # A size past the payload.
    seq = request(OP_LIST, b"/", size=250)
    s, opcode, req, _session, data = reply()
    assert opcode == OP_NAK and data[:1] == bytes([3]), f"size 250: {opcode} {data}"


def check_resend():
    """A request sent again (its answer lost) gets the same answer and is not done twice: a
    repeated CreateDirectory is acknowledged, not refused with FileExists."""
    request(OP_RESET)
    reply()
    seq = request(OP_MKDIR, b"/resent")
    first = reply()
    request(OP_MKDIR, b"/resent", seq=seq)
    again = reply()
    assert first == again and first[1] == OP_ACK, f"first {first}, again {again}"
    assert os.path.isdir(os.path.join(STORAGE, "resent"))
    request(OP_MKDIR, b"/resent")
    s, opcode, _req, _session, data = reply()
    assert opcode == OP_NAK and data[:1] == bytes([8]), f"a new CreateDirectory: {opcode} {data}"
    request(10, b"/resent")
    assert reply()[1] == OP_ACK


def gcs_heartbeat():
    conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)


def command(cmd, *params, timeout=5.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, 1, cmd, 0, *p)
    end = time.time() + timeout
    while time.time() < end:
        a = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if a is not None and a.command == cmd:
            return a.result
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def wait_for(pred, timeout, what, types=None):
    end = time.time() + timeout
    last_hb = 0.0
    while time.time() < end:
        if time.time() - last_hb > 1.0:
            gcs_heartbeat()
            last_hb = time.time()
        msg = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and pred(msg):
            return msg
    raise AssertionError(f"waited {timeout} s for {what}")


def log_entries():
    """LOG_REQUEST_LIST of every log: the LOG_ENTRY messages, up to the last one."""
    conn.mav.log_request_list_send(conn.target_system, 1, 0, 0xFFFF)
    entries = []
    while True:
        e = wait_for(lambda x: True, 10, "LOG_ENTRY", types="LOG_ENTRY")
        entries.append(e)
        if e.num_logs == 0 or e.id >= e.last_log_num:
            return entries


def download_log(log_id, size):
    """LOG_REQUEST_DATA of the whole log, then of any part that did not arrive."""
    data = bytearray(size)
    have = set()
    for attempt in range(20):
        missing = [o for o in range(0, size, 90) if o not in have]
        if not missing:
            return bytes(data)
        start = missing[0]
        conn.mav.log_request_data_send(conn.target_system, 1, log_id, start, size - start)
        end = time.time() + 10
        while time.time() < end:
            d = conn.recv_match(type="LOG_DATA", blocking=True, timeout=0.5)
            if d is None:
                break
            if d.id != log_id:
                continue
            data[d.ofs:d.ofs + d.count] = bytes(d.data[:d.count])
            have.add(d.ofs)
            if d.count < 90 or d.ofs + d.count >= size:
                break
    raise AssertionError(f"log {log_id}: parts missing after 20 requests")


def check_ulog():
    """A flight (arm, take off, land, auto-disarm) leaves a ULog in log/ that the log protocol
    lists and downloads byte for byte, that pyulog reads (topics, parameters, logged strings), and
    that LOG_ERASE removes."""
    import pyulog

    gcs_heartbeat()
    assert command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED, "arming refused"
    assert command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                   float("nan")) == m.MAV_RESULT_ACCEPTED, "takeoff refused"
    wait_for(lambda x: x.z < -1.5, 60, "a height of 1.5 m", types="LOCAL_POSITION_NED")
    assert command(m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_ACCEPTED, "land refused"
    wait_for(lambda x: x.get_srcSystem() == conn.target_system and x.type != m.MAV_TYPE_GCS
             and not (x.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED), 90, "disarmed", types="HEARTBEAT")
    entries = log_entries()
    assert entries[-1].num_logs >= 1, f"no log listed: {entries}"
    on_disk = sorted(
        os.path.join(dp, f) for dp, _dn, fs in os.walk(os.path.join(STORAGE, "log")) for f in fs if f.endswith(".ulg")
    )
    assert len(on_disk) == entries[-1].num_logs, f"{len(on_disk)} files, {entries[-1].num_logs} listed"
    last = entries[-1]
    data = download_log(last.id, last.size)
    assert data == open(on_disk[last.id], "rb").read(), "the downloaded log differs from the file"
    conn.mav.log_request_end_send(conn.target_system, 1)
    path = os.path.join(tempfile.mkdtemp(prefix="ftp_check_ulog_"), "flight.ulg")
    with open(path, "wb") as f:
        f.write(data)
    log = pyulog.ULog(path)
    names = {d.name for d in log.data_list}
    for topic in ("vehicle_local_position", "vehicle_attitude", "vehicle_status", "battery_status"):
        assert topic in names, f"{topic} not in the log: {names}"
    lpos = log.get_dataset("vehicle_local_position")
    z = lpos.data["z"]
    assert z.min() < -1.4, f"the log's highest point is {-z.min():.2f} m"
    t = lpos.data["timestamp"]
    assert (t[1:] > t[:-1]).all(), "timestamps do not increase"
    assert "MPC_XY_CRUISE" in log.initial_parameters, "parameters missing"
    assert any("[logger]" in msg.message for msg in log.logged_messages), "no logged strings"
    # The same log over FTP, in the spec's @MAV_LOG virtual directory.
    seq = request(OP_LIST, b"@MAV_LOG")
    s_, opcode, _req, _session, listed = reply()
    assert opcode == OP_ACK and b"Dsess" in listed, f"@MAV_LOG lists {listed!r}"
    print(f"ulog_bytes: {len(data)}")
    print(f"ulog_samples: {len(t)}")
    # LOG_ERASE: no log left.
    conn.mav.log_erase_send(conn.target_system, 1)
    entries = wait_for_erased()
    assert entries[-1].num_logs == 0, f"logs left after LOG_ERASE: {entries}"


def wait_for_erased():
    end = time.time() + 10
    while time.time() < end:
        entries = log_entries()
        if entries[-1].num_logs == 0:
            return entries
    return entries


CHECKS = {
    "capability": check_capability,
    "transfer": check_transfer,
    "hostile": check_hostile,
    "resend": check_resend,
    "ulog": check_ulog,
}


def main():
    hb = conn.wait_heartbeat(timeout=30)
    assert hb is not None, "no heartbeat from the vehicle"
    for name in sys.argv[3:]:
        CHECKS[name]()
        print(f"check {name}: ok", flush=True)


if __name__ == "__main__":
    main()
