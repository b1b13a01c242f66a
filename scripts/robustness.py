#!/usr/bin/env python3
"""The robustness bench (issue 17): the default missions of a seed range, in both worlds,
flown in lockstep under each perturbation by the policy (`autopilot --policy`) and by the
flight controller's own cascaded controller (the baseline), each perturbation on its own.
Times are the mean and the longest of the completed missions.

A policy flight counts as a success only when the policy flew all 11 gates itself with no
crash; a baseline flight when the mission was completed with no crash. Prints a progress line
per flight pair on stderr, then `name: value unit` lines per perturbation and world on stdout,
and writes a Markdown table with --table FILE.

Usage: scripts/robustness.py [--first 1] [--last 20] [--worlds open,urban]
       [--only stock,mass+20] [--policy policies/uav.onnx] [--jobs 2] [--table FILE]

Each success rate comes with its 95 % Wilson score interval (`*_success_ci95_*` lines, and a
column of the table): with 20 seeds one mission is 5 points and 19 of 20 is 0.76-0.99, so
policies within a mission or two of each other are not told apart; seeds 1-100 narrow 95 of
100 to 0.89-0.98.

Every perturbation but `estimator-noise` flies with ideal sensors (`--no-noise`), so that each
row shows one perturbation; `estimator-noise` is sitl's default sensors (PX4 SITL's noise)
through the vehicle's estimator.
"""

import argparse
import concurrent.futures as cf
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release")

# name -> extra sitl flags (a function of the seed, so that the wind's direction varies).
PERTURBATIONS = {
    "stock": lambda seed: ["--no-noise"],
    "mass+20": lambda seed: ["--no-noise", "--perturb", "mass=1.2"],
    "mass-20": lambda seed: ["--no-noise", "--perturb", "mass=0.8"],
    "thrust-15": lambda seed: ["--no-noise", "--perturb", "thrust=0.85"],
    "motor-lag-x2": lambda seed: ["--no-noise", "--perturb", "motor-lag=2"],
    # 5 m/s from a direction that changes with the seed, moderate Dryden turbulence.
    "wind5-moderate": lambda seed: ["--no-noise", "--wind", f"5,{(seed * 137) % 360},moderate"],
    "estimator-noise": lambda seed: [],
    "latency-20ms": lambda seed: ["--no-noise", "--latency-ms", "20"],
    # The state the policy sees is 20 ms old (the own controller flies on the current one).
    "state-latency-20ms": lambda seed: ["--no-noise", "--state-latency-ms", "20"],
}

_port_lock = threading.Lock()
_ports_taken = set()


def free_udp_port():
    """A UDP port free on loopback now and not handed out before by this script."""
    with _port_lock:
        while True:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
            s.close()
            if p not in _ports_taken:
                _ports_taken.add(p)
                return p


def report(text):
    out = {}
    for line in text.splitlines():
        if ": " in line:
            k, v = line.split(": ", 1)
            out[k.strip()] = v.strip()
    return out


def fly(world, seed, extra, policy):
    """One lockstep flight; returns sitl's exit report as a dict."""
    gcs, ap = free_udp_port(), free_udp_port()
    args = [
        os.path.join(BIN, "sitl"), "--world", world, "--seed", str(seed), "--lockstep",
        "--default-mission", "--auto-start", "--exit-when-done", "--duration-s", "300",
        "--udp", str(gcs), "--autopilot-port", str(ap),
    ] + extra
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, XDG_DATA_HOME=d)  # each flight its own storage and logs
        if policy is None:
            r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=900)
            return report(r.stdout)
        sitl = subprocess.Popen(args + ["--wait-for-policy"], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, env=env)
        auto = subprocess.Popen(
            [os.path.join(BIN, "autopilot"), "--policy", policy, "--lockstep", "--connect",
             f"udpout:127.0.0.1:{ap}", "--quiet"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            out, _ = sitl.communicate(timeout=900)
        finally:
            auto.send_signal(2)
            try:
                auto.wait(timeout=10)
            except subprocess.TimeoutExpired:
                auto.kill()
        return report(out)


def num(r, k, default=0.0):
    try:
        return float(r.get(k, default))
    except ValueError:
        return default


def pair(world, seed, name, policy):
    extra = PERTURBATIONS[name](seed)
    b = fly(world, seed, extra, None)
    p = fly(world, seed, extra, policy)
    b_ok = num(b, "missions_completed") >= 1 and num(b, "crashes") == 0
    p_ok = (num(p, "missions_completed") >= 1 and num(p, "gates_passed_by_policy") >= 11
            and num(p, "crashes") == 0)
    return {
        "world": world, "seed": seed, "name": name,
        "b_ok": b_ok, "b_t": num(b, "mission_time_s"), "b_crash": num(b, "crashes"),
        "p_ok": p_ok, "p_t": num(p, "mission_time_s"), "p_crash": num(p, "crashes"),
        "p_gates": num(p, "gates_passed_by_policy"),
    }


def wilson(k, n, z=1.96):
    """The Wilson score interval of k successes in n trials (E. B. Wilson, "Probable
    inference, the law of succession, and statistical inference", JASA 22, 1927), z = 1.96 for
    95 %: (lo, hi)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / d
    return (max(0.0, c - h), min(1.0, c + h))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--first", type=int, default=1)
    ap.add_argument("--last", type=int, default=20)
    ap.add_argument("--worlds", default="open,urban")
    ap.add_argument("--only", default=",".join(PERTURBATIONS))
    ap.add_argument("--policy", default=os.path.join(ROOT, "policies", "uav.onnx"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--table")
    a = ap.parse_args()
    names = [n for n in a.only.split(",") if n]
    for n in names:
        if n not in PERTURBATIONS:
            sys.exit(f"robustness: unknown perturbation {n!r}: expected {', '.join(PERTURBATIONS)}")
    worlds = [w for w in a.worlds.split(",") if w]
    jobs = [(w, s, n) for n in names for w in worlds for s in range(a.first, a.last + 1)]
    t0 = time.time()
    results = []
    with cf.ThreadPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        futs = {ex.submit(pair, w, s, n, a.policy): (w, s, n) for (w, s, n) in jobs}
        for i, f in enumerate(cf.as_completed(futs), 1):
            r = f.result()
            results.append(r)
            print(f"# [{i}/{len(jobs)} {time.time() - t0:.0f} s] {r['name']} {r['world']} "
                  f"seed {r['seed']}: policy {'ok' if r['p_ok'] else 'FAIL'} {r['p_t']:.2f} s "
                  f"{r['p_gates']:.0f} gates {r['p_crash']:.0f} crashes; baseline "
                  f"{'ok' if r['b_ok'] else 'FAIL'} {r['b_t']:.2f} s", file=sys.stderr, flush=True)
    rows = []
    for n in names:
        for w in worlds:
            rs = [r for r in results if r["name"] == n and r["world"] == w]
            k = len(rs)
            po = [r for r in rs if r["p_ok"]]
            bo = [r for r in rs if r["b_ok"]]
            pt = sum(r["p_t"] for r in po) / len(po) if po else float("nan")
            bt = sum(r["b_t"] for r in bo) / len(bo) if bo else float("nan")
            # The longest completed mission: a mean hides a vehicle that missed a gate, looped
            # behind it for minutes and then went through (a success here, a miss under the
            # paper's rule, whose clock gives each checkpoint 5 s).
            pm = max((r["p_t"] for r in po), default=float("nan"))
            bm = max((r["b_t"] for r in bo), default=float("nan"))
            pc = sum(1 for r in rs if r["p_crash"] > 0)
            bc = sum(1 for r in rs if r["b_crash"] > 0)
            key = f"{n}_{w}"
            print(f"policy_success_{key}: {len(po) / k:.2f}")
            print(f"baseline_success_{key}: {len(bo) / k:.2f}")
            for who, ok in (("policy", len(po)), ("baseline", len(bo))):
                lo, hi = wilson(ok, k)
                print(f"{who}_success_ci95_{key}: {lo:.2f}-{hi:.2f}")
            print(f"policy_time_{key}: {pt:.2f} s")
            print(f"baseline_time_{key}: {bt:.2f} s")
            print(f"policy_time_max_{key}: {pm:.2f} s")
            print(f"baseline_time_max_{key}: {bm:.2f} s")
            print(f"policy_crashes_{key}: {pc} of {k}")
            print(f"baseline_crashes_{key}: {bc} of {k}")
            rows.append((n, w, k, len(po), pt, pm, pc, len(bo), bt, bm, bc))
    print(f"bench_wall_s: {time.time() - t0:.0f} s")
    if a.table:
        with open(a.table, "w") as f:
            f.write(f"| perturbation | world | policy success | policy 95 % interval | policy time "
                    f"(longest) | policy crashes | baseline success | baseline time (longest) "
                    f"| baseline crashes |\n")
            f.write("|---|---|---|---|---|---|---|---|---|\n")
            for (n, w, k, po, pt, pm, pc, bo, bt, bm, bc) in rows:
                lo, hi = wilson(po, k)
                f.write(f"| {n} | {w} | {po}/{k} | {lo:.2f}-{hi:.2f} | {pt:.2f} s ({pm:.2f} s) "
                        f"| {pc} | {bo}/{k} | {bt:.2f} s ({bm:.2f} s) | {bc} |\n")


if __name__ == "__main__":
    main()
