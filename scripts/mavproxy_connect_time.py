"""How long MAVProxy takes from its start to "Received N parameters" against a `sitl`.

Usage: .venv/bin/python scripts/mavproxy_connect_time.py SITL_BINARY [RUNS] [-- SITL_ARGS...]

Starts SITL_BINARY on free loopback ports, then MAVProxy (`mavproxy.py --master
udpin:127.0.0.1:PORT`), and times MAVProxy's start to its "Received N parameters" line. MAVProxy
first asks for `@PARAM/param.pck` over MAVLink FTP; a vehicle without FTP leaves it to time out
before MAVProxy falls back to PARAM_REQUEST_LIST. Prints one figure per run and the median
(`name: value unit`).
"""

import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def one_run(binary, extra, workdir):
    port, ap = free_port(), free_port()
    sitl = subprocess.Popen([binary, "--udp", str(port), "--autopilot-port", str(ap), *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mavproxy = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
    out_path = os.path.join(workdir, f"mavproxy-{port}.out")
    with open(out_path, "w") as out:
        t0 = time.monotonic()
        mp = subprocess.Popen([sys.executable, mavproxy, "--master", f"udpin:127.0.0.1:{port}",
                               "--state-basedir", workdir],
                              cwd=workdir, stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT)
        try:
            deadline = t0 + 120
            while time.monotonic() < deadline:
                text = open(out_path).read()
                if any("Received " in l and " parameters" in l for l in text.splitlines()):
                    return time.monotonic() - t0
                time.sleep(0.01)
            raise SystemExit(f"no 'Received N parameters' within 120 s:\n{text}")
        finally:
            mp.kill()
            mp.wait()
            sitl.send_signal(2)
            sitl.wait()


def main():
    args = sys.argv[1:]
    extra = []
    if "--" in args:
        i = args.index("--")
        args, extra = args[:i], args[i + 1:]
    binary = args[0]
    runs = int(args[1]) if len(args) > 1 else 3
    workdir = tempfile.mkdtemp(prefix="mavproxy_connect_")
    times = []
    for i in range(runs):
        t = one_run(binary, extra, workdir)
        times.append(t)
        print(f"run_{i}_connect_to_parameters_s: {t:.2f}", flush=True)
    print(f"median_connect_to_parameters_s: {statistics.median(times):.2f}")


if __name__ == "__main__":
    main()
