#!/usr/bin/env python3
"""Fly a QGroundControl .plan on a MAVLink vehicle, as a ground station would, with pymavlink.

Uploads the plan's mission items with the MAVLink mission protocol, arms, starts the mission
(MAV_CMD_MISSION_START), follows MISSION_CURRENT / MISSION_ITEM_REACHED and the vehicle's
STATUSTEXT, and prints a summary as `name: value` lines:

    checkpoints_passed, checkpoints_total, mission_time_s, crashed, flown_by, ...

    fly_mission.py PLAN [--connect udpin:127.0.0.1:14550] [--timeout-s 300] [--tlog FILE]
                        [--track FILE.csv] [--sysid 1] [--no-arm]

Exit code 0 when every item was reached in order, 1 when the flight did not complete, 2 on a
usage or protocol error. Only loopback addresses are used by default.
"""

import argparse
import csv
import json
import math
import struct
import sys
import time

from pymavlink import mavutil

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20

# PX4 main modes (px4_custom_mode.h): custom_mode = main << 16 | sub << 24.
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                8: "FOLLOW_TARGET", 9: "PRECLAND"}


def px4_mode_name(custom_mode):
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN.get(main, f"MAIN{main}")
    if main == 4:
        name += "." + PX4_AUTO_SUB.get(sub, f"SUB{sub}")
    return name


class Failure(Exception):
    pass


def load_plan(path):
    """The mission items of a QGroundControl plan (SimpleItem only), in upload order."""
    try:
        with open(path, encoding="utf-8") as f:
            plan = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise Failure(f"{path}: {e}") from e
    if plan.get("fileType") != "Plan":
        raise Failure(f"{path}: fileType is {plan.get('fileType')!r}, expected 'Plan'")
    items = []
    for i, it in enumerate(plan.get("mission", {}).get("items", [])):
        if it.get("type") != "SimpleItem":
            raise Failure(f"{path}: item {i}: type {it.get('type')!r} is not supported "
                          "(only SimpleItem)")
        params = [float("nan") if p is None else float(p) for p in it["params"]]
        if len(params) != 7:
            raise Failure(f"{path}: item {i}: params has {len(params)} values, expected 7")
        items.append({
            "command": int(it["command"]),
            "frame": int(it.get("frame", 3)),
            "autocontinue": 1 if it.get("autoContinue", True) else 0,
            "params": params,
        })
    if not items:
        raise Failure(f"{path}: the mission has no items")
    return items


def wait_msg(m, types, timeout_s, cond=None):
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        msg = m.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if msg is None:
            continue
        if cond is None or cond(msg):
            return msg


def upload(m, target, items, timeout_s=10.0):
    """Mission upload per the MAVLink mission protocol (MISSION_COUNT, MISSION_REQUEST_INT ...)."""
    sysid, compid = target
    m.mav.mission_count_send(sysid, compid, len(items), mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
    deadline = time.monotonic() + timeout_s
    sent_last = False
    while time.monotonic() < deadline:
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                           blocking=True, timeout=1.5)
        if msg is None:
            if not sent_last:
                # No request yet: the count may have been lost; say it again.
                m.mav.mission_count_send(sysid, compid, len(items),
                                         mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
            continue
        if msg.get_srcSystem() != sysid:
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.type == mavutil.mavlink.MAV_MISSION_ACCEPTED:
                return
            raise Failure(f"mission upload refused: MISSION_ACK type {msg.type}")
        seq = msg.seq
        if seq >= len(items):
            raise Failure(f"vehicle asked for item {seq} of {len(items)}")
        it = items[seq]
        p = it["params"]
        global_frame = it["frame"] in (0, 3, 10, 5, 6, 11)
        x = int(round(p[4] * 1e7)) if global_frame else int(round(p[4] * 1e4))
        y = int(round(p[5] * 1e7)) if global_frame else int(round(p[5] * 1e4))
        m.mav.mission_item_int_send(
            sysid, compid, seq, it["frame"], it["command"], 0, it["autocontinue"],
            p[0], p[1], p[2], p[3], x, y, p[6], mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
        sent_last = seq == len(items) - 1
    raise Failure("mission upload timed out")


def command(m, target, cmd, params, timeout_s=5.0):
    """COMMAND_LONG with retries; returns the COMMAND_ACK result."""
    sysid, compid = target
    for attempt in range(3):
        m.mav.command_long_send(sysid, compid, cmd, attempt, *params)
        ack = wait_msg(m, "COMMAND_ACK", timeout_s / 3,
                       lambda a: a.command == cmd and a.get_srcSystem() == sysid)
        if ack is not None:
            return ack.result
    raise Failure(f"no COMMAND_ACK for command {cmd}")


def record_tlog(m, path):
    """Records both directions of the session in `path` as a .tlog (each frame after its 64-bit
    big-endian UNIX time in us, the format QGroundControl, MAVExplorer and pymavlink read).
    pymavlink's own loggers do not serve here: over UDP its receive path writes neither the raw
    nor the timestamped log, so the file stayed empty."""
    f = open(path, "wb")

    def write(msg):
        if msg.get_type() != "BAD_DATA":
            f.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
            f.flush()

    post = m.post_message

    def post_and_record(msg):
        write(msg)
        post(msg)

    m.post_message = post_and_record
    m.mav.set_send_callback(write)
    return f


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("plan")
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550")
    ap.add_argument("--sysid", type=int, default=1, help="the vehicle's system id")
    ap.add_argument("--timeout-s", type=float, default=300.0,
                    help="give up when the mission has not completed after this long")
    ap.add_argument("--tlog", help="write the whole exchange as a MAVLink telemetry log")
    ap.add_argument("--track", help="write the flown path (time, NED position) as CSV")
    ap.add_argument("--no-arm", action="store_true", help="upload only")
    args = ap.parse_args()

    try:
        items = load_plan(args.plan)
    except Failure as e:
        print(f"fly_mission: {e}", file=sys.stderr)
        return 2

    m = mavutil.mavlink_connection(args.connect, source_system=255, source_component=190,
                                   dialect="common", autoreconnect=True)
    if args.tlog:
        tlog = record_tlog(m, args.tlog)
    hb = wait_msg(m, "HEARTBEAT", 15.0,
                  lambda h: h.get_srcSystem() == args.sysid
                  and h.type != mavutil.mavlink.MAV_TYPE_GCS)
    if hb is None:
        print(f"fly_mission: no heartbeat from system {args.sysid} on {args.connect}",
              file=sys.stderr)
        return 2
    target = (args.sysid, hb.get_srcComponent())
    print(f"vehicle: system {target[0]} component {target[1]}, mode {px4_mode_name(hb.custom_mode)}")

    # The gates are the navigation items the vehicle reports as reached.
    nav_seqs = [i for i, it in enumerate(items) if it["command"] == MAV_CMD_NAV_WAYPOINT]
    try:
        upload(m, target, items)
        print(f"uploaded: {len(items)} items ({len(nav_seqs)} checkpoints)")
        if args.no_arm:
            return 0
        # A ground station keeps its heartbeat going (the vehicle's GCS-loss failsafe needs it).
        last_gcs_hb = 0.0
        res = command(m, target, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                      [1, 0, 0, 0, 0, 0, 0])
        if res != mavutil.mavlink.MAV_RESULT_ACCEPTED:
            raise Failure(f"arming refused (result {res})")
        res = command(m, target, mavutil.mavlink.MAV_CMD_MISSION_START,
                      [0, len(items) - 1, 0, 0, 0, 0, 0])
        if res != mavutil.mavlink.MAV_RESULT_ACCEPTED:
            raise Failure(f"mission start refused (result {res})")
    except Failure as e:
        print(f"fly_mission: {e}", file=sys.stderr)
        return 2
    if args.track:
        # LOCAL_POSITION_NED at 20 Hz for the track (PX4's GCS default is 1 Hz).
        command(m, target, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                [mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000, 0, 0, 0, 0, 0])

    t0 = time.monotonic()
    reached = []
    modes = {}
    crashed = False
    track = []
    last_mode = None
    last_hb_time = time.monotonic()
    done = False
    while time.monotonic() - t0 < args.timeout_s:
        now = time.monotonic()
        if now - last_gcs_hb > 1.0:
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                 mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_gcs_hb = now
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            if now - last_hb_time > 5.0:
                print("fly_mission: vehicle heartbeat lost", file=sys.stderr)
                break
            continue
        if msg.get_srcSystem() != args.sysid:
            continue
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type != mavutil.mavlink.MAV_TYPE_GCS:
            last_hb_time = now
            mode = px4_mode_name(msg.custom_mode)
            modes[mode] = modes.get(mode, 0) + 1
            if mode != last_mode:
                print(f"{now - t0:7.2f} s  mode {mode}")
                last_mode = mode
            if msg.system_status in (mavutil.mavlink.MAV_STATE_CRITICAL,
                                     mavutil.mavlink.MAV_STATE_EMERGENCY):
                crashed = True
        elif kind == "MISSION_ITEM_REACHED":
            if msg.seq not in reached:
                reached.append(msg.seq)
                print(f"{now - t0:7.2f} s  reached item {msg.seq}")
            if nav_seqs and all(s in reached for s in nav_seqs):
                done = True
                break
        elif kind == "STATUSTEXT":
            print(f"{now - t0:7.2f} s  [{msg.severity}] {msg.text}")
            text = msg.text.lower()
            if "crash" in text or "impact" in text:
                crashed = True
        elif kind == "LOCAL_POSITION_NED":
            track.append((now - t0, msg.x, msg.y, msg.z))
        if crashed:
            # Nothing more will happen on this flight: summarise now, not at the timeout.
            break
    elapsed = time.monotonic() - t0

    if args.track:
        with open(args.track, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            # The header `mission show --track` reads: NED metres around home.
            w.writerow(["t_s", "x_m", "y_m", "z_m"])
            w.writerows(track)

    in_order = [s for s in reached if s in nav_seqs] == [s for s in nav_seqs if s in reached]
    passed = sum(1 for s in nav_seqs if s in reached)
    print(f"checkpoints_passed: {passed}")
    print(f"checkpoints_total: {len(nav_seqs)}")
    print(f"in_order: {str(in_order).lower()}")
    print(f"mission_time_s: {elapsed:.2f}")
    print(f"crashed: {str(crashed).lower()}")
    print(f"modes_seen: {','.join(sorted(modes)) or 'none'}")
    if track:
        dist = sum(math.dist(a[1:], b[1:]) for a, b in zip(track, track[1:]))
        print(f"path_length_m: {dist:.1f}")
    return 0 if done and in_order and not crashed else 1


if __name__ == "__main__":
    sys.exit(main())
