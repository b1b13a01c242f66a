#!/usr/bin/env python3
"""Upload a policy to the autopilot of a flying vehicle and swap it in, from the ground station.

    python examples/upload_policy.py policies/uav_nominal.onnx [--connect udpin:127.0.0.1:14550]

What it does, over the vehicle's GCS link only (the vehicle routes to the autopilot, MAVLink
component 191, by target; see the README's "Swap the policy in flight"):

1. waits for the vehicle's HEARTBEAT (its system id);
2. uploads FILE.onnx into the autopilot's policies directory with pymavlink's MAVLink FTP
   client (CreateFile/WriteFile, retried by the client when a frame is lost);
3. asks the autopilot for the file's CalcFileCRC32 and compares it with the local file's;
4. PARAM_EXT_SET AP_POL_NEXT = the file name, then COMMAND_LONG 31010 (MAV_CMD_USER_1) with
   param1 = 1 and the CRC32 in param2 (upper 16 bits) and param3 (lower 16 bits), so that the
   autopilot loads only the bytes that were verified;
5. prints the command's progress (MAV_RESULT_IN_PROGRESS) and its result, with the
   autopilot's STATUSTEXT (joined from its chunks) saying why when it refuses.

Figures are printed as `name: value unit` lines (upload_s, upload_bytes, upload_rate_kB_s,
crc32, swap_s, swap_result). Exit status 0 when the swap was ACCEPTED (or, with --no-swap,
when the upload was verified), 1 when refused, 2 on a transfer or link failure.

--loss PCT drops that percentage of the FTP frames the client sends and receives (pymavlink's
own `pkt_loss_tx` / `pkt_loss_rx` settings), to measure the upload over a lossy link.
--name NAME stores the file under another name (e.g. to test a refusal).
"""

import argparse
import os
import struct
import sys
import time
import zlib

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavftp, mavutil  # noqa: E402

m = mavutil.mavlink

AUTOPILOT_COMPID = 191
SWAP_COMMAND = 31010  # MAV_CMD_USER_1
OP_CALC_CRC32, OP_ACK, OP_NAK = 14, 128, 129


def mavlink_crc32(data):
    """The MAVLink CRC32 of CalcFileCRC32 (no initial or final inversion)."""
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


class Texts:
    """STATUSTEXTs of the autopilot, their chunks joined by id (common.xml STATUSTEXT)."""

    def __init__(self):
        self.parts = {}
        self.done = []

    def add(self, msg):
        if msg.get_srcComponent() != AUTOPILOT_COMPID:
            return
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
        text = text.split("\0")[0]
        if getattr(msg, "id", 0) == 0:
            self.done.append(text)
            print(f"STATUSTEXT: {text}", flush=True)
            return
        self.parts.setdefault(msg.id, []).append((msg.chunk_seq, text))
        if len(text) < 50:
            whole = "".join(t for _, t in sorted(self.parts.pop(msg.id)))
            self.done.append(whole)
            print(f"STATUSTEXT: {whole}", flush=True)


def ftp_settings(loss_pct):
    return mavftp.MAVFTPSettings(
        [
            ("debug", int, 0),
            ("pkt_loss_tx", int, loss_pct),
            ("pkt_loss_rx", int, loss_pct),
            ("max_backlog", int, 5),
            ("burst_read_size", int, 239),
            ("write_size", int, 239),
            ("write_qsize", int, 5),
            ("idle_detection_time", float, 1.2),
            ("read_retry_time", float, 1.0),
            ("retry_time", float, 0.5),
        ]
    )


def remote_crc(conn, sysid, path, texts, timeout):
    """CalcFileCRC32 of `path` on the autopilot, sent again (same sequence number) until it is
    answered: the server answers a repeated request with its last reply."""
    seq = int(time.time() * 1000) & 0xFFFF
    data = path.encode()
    hdr = struct.pack("<HBBBBBBI", seq, 0, OP_CALC_CRC32, len(data), 0, 0, 0, 0)
    payload = list(hdr + data) + [0] * (251 - len(hdr) - len(data))
    end = time.time() + timeout
    next_send = 0.0
    while time.time() < end:
        if time.time() >= next_send:
            conn.mav.file_transfer_protocol_send(0, sysid, AUTOPILOT_COMPID, payload)
            next_send = time.time() + 0.5
        r = conn.recv_match(type=["FILE_TRANSFER_PROTOCOL", "STATUSTEXT"], blocking=True, timeout=0.1)
        if r is None:
            continue
        if r.get_type() == "STATUSTEXT":
            texts.add(r)
            continue
        if r.get_srcComponent() != AUTOPILOT_COMPID or r.target_system != conn.source_system:
            continue
        p = bytes(r.payload)
        rseq, _s, opcode, size, req_opcode = struct.unpack("<HBBBB", p[:6])
        if req_opcode != OP_CALC_CRC32 or rseq != (seq + 1) & 0xFFFF:
            continue
        if opcode == OP_ACK and size == 4:
            return struct.unpack("<I", p[12:16])[0]
        raise RuntimeError(f"CalcFileCRC32 {path}: NAK {list(p[12:12 + size])}")
    raise RuntimeError(f"CalcFileCRC32 {path}: no answer within {timeout} s")


def swap(conn, sysid, name, crc, texts, timeout):
    """AP_POL_NEXT = name, then the swap command; returns (result, seconds)."""
    t0 = time.time()
    end = t0 + timeout
    acked = False
    next_send = 0.0
    while not acked and time.time() < end:
        if time.time() >= next_send:
            conn.mav.param_ext_set_send(
                sysid, AUTOPILOT_COMPID, b"AP_POL_NEXT", name.encode(), m.MAV_PARAM_EXT_TYPE_CUSTOM
            )
            next_send = time.time() + 0.5
        r = conn.recv_match(type=["PARAM_EXT_ACK", "STATUSTEXT"], blocking=True, timeout=0.1)
        if r is None:
            continue
        if r.get_type() == "STATUSTEXT":
            texts.add(r)
        elif r.param_id.split("\0")[0] == "AP_POL_NEXT":
            if r.param_result != m.PARAM_ACK_ACCEPTED:
                raise RuntimeError(f"AP_POL_NEXT = {name!r} refused ({r.param_result})")
            acked = True
    if not acked:
        raise RuntimeError("AP_POL_NEXT: no PARAM_EXT_ACK")
    hi, lo = crc >> 16, crc & 0xFFFF
    conn.mav.command_long_send(sysid, AUTOPILOT_COMPID, SWAP_COMMAND, 0, 1, hi, lo, 0, 0, 0, 0)
    sent = time.time()
    last_progress = None
    while time.time() < end:
        r = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.1)
        if r is None:
            # Not answered at all (the command lost on the way): send it again, as the command
            # protocol's sender does; a swap under way answers TEMPORARILY_REJECTED, ignored.
            if last_progress is None and time.time() - sent > 1.0:
                conn.mav.command_long_send(sysid, AUTOPILOT_COMPID, SWAP_COMMAND, 1, 1, hi, lo, 0, 0, 0, 0)
                sent = time.time()
            continue
        if r.get_type() == "STATUSTEXT":
            texts.add(r)
            continue
        if r.command != SWAP_COMMAND or r.get_srcComponent() != AUTOPILOT_COMPID:
            continue
        if r.result == m.MAV_RESULT_IN_PROGRESS:
            last_progress = r.progress
            print(f"swap_progress: {r.progress} %", flush=True)
            continue
        if r.result == m.MAV_RESULT_TEMPORARILY_REJECTED and last_progress is not None:
            continue
        # A refusal's STATUSTEXT follows its ACK: read it before returning.
        quiet_end = time.time() + 0.5
        while time.time() < quiet_end:
            t = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
            if t is not None:
                texts.add(t)
        return r.result, r.result_param2, time.time() - t0
    raise RuntimeError(f"swap command: no final COMMAND_ACK within {timeout} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("file", help="the policy, FILE.onnx")
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550", help="the vehicle's GCS link (pymavlink address)")
    ap.add_argument("--name", help="the name in the policies directory [default: the file's]")
    ap.add_argument("--loss", type=int, default=0, help="percent of FTP frames dropped each way (pymavlink's own loss simulation)")
    ap.add_argument("--no-swap", action="store_true", help="upload and verify only")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds for each step")
    args = ap.parse_args()
    if not 0 <= args.loss <= 100:
        sys.exit(f"--loss {args.loss}: expected a percentage 0 to 100")
    try:
        data = open(args.file, "rb").read()
    except OSError as e:
        sys.exit(f"{args.file}: {e}")
    name = args.name or os.path.basename(args.file)
    conn = mavutil.mavlink_connection(args.connect, source_system=255, source_component=190)
    texts = Texts()
    hb = None
    end = time.time() + args.timeout
    while hb is None and time.time() < end:
        conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
        r = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if r is not None and r.get_srcComponent() == 1:
            hb = r
    if hb is None:
        print(f"no vehicle HEARTBEAT on {args.connect}", file=sys.stderr)
        return 2
    sysid = hb.get_srcSystem()
    print(f"vehicle: system {sysid}", flush=True)

    ftp = mavftp.MAVFTP(conn, target_system=sysid, target_component=AUTOPILOT_COMPID, settings=ftp_settings(args.loss))
    # The upload's time: from CreateFile to the last WriteFile acknowledged (the client's
    # progress reaching 1.0); its session close and idle wait after that are not the link's.
    acked = [None]

    def progress(fraction):
        if fraction >= 1.0 and acked[0] is None:
            acked[0] = time.time()

    t0 = time.time()
    ret = ftp.cmd_put([args.file, "/" + name], progress_callback=progress)
    if ret.error_code == mavftp.FtpError.Success:
        ret = ftp.process_ftp_reply("CreateFile", timeout=args.timeout)
    total_s = time.time() - t0
    if ret.error_code != mavftp.FtpError.Success or acked[0] is None:
        print(f"upload of {name} failed: FTP error {ret.error_code}", file=sys.stderr)
        return 2
    upload_s = acked[0] - t0
    print(f"upload_s: {upload_s:.3f} s")
    print(f"upload_with_close_s: {total_s:.3f} s")
    print(f"upload_bytes: {len(data)} B")
    print(f"upload_rate_kB_s: {len(data) / 1000 / max(upload_s, 1e-9):.1f} kB/s")
    print(f"upload_loss_pct: {args.loss} %", flush=True)
    try:
        crc = remote_crc(conn, sysid, "/" + name, texts, args.timeout)
    except RuntimeError as e:
        print(e, file=sys.stderr)
        return 2
    local = mavlink_crc32(data)
    print(f"crc32: {crc:#010x}", flush=True)
    if crc != local:
        print(f"CRC32 mismatch: the autopilot has {crc:#010x}, the local file is {local:#010x}", file=sys.stderr)
        return 2
    if args.no_swap:
        return 0
    try:
        result, reason, swap_s = swap(conn, sysid, name, crc, texts, args.timeout)
    except RuntimeError as e:
        print(e, file=sys.stderr)
        return 2
    entry = m.enums["MAV_RESULT"].get(result)
    print(f"swap_s: {swap_s:.3f} s")
    print(f"swap_result: {entry.name if entry else result}")
    print(f"swap_stage: {reason}", flush=True)
    return 0 if result == m.MAV_RESULT_ACCEPTED else 1


if __name__ == "__main__":
    sys.exit(main())
