"""The reference of `sitl bench` (issue 19): L2F's own batched physics, stepped from its Python
package `l2f` (pinned in requirements-bench.txt), printed as `name: value unit` lines.

What L2F 2.0.18 steps (read from the sources its sdist ships, external/rl-tools/include/rl_tools/
rl/environments/l2f/): the Crazyflie (`parameters/dynamics/crazyflie.h`), a quadrotor rigid body
with quaternion attitude, rotor thrust as a quadratic of the rotor speed, drag torque, Euler's
equations with the full inertia matrix, and a first-order rotor lag as part of the integrated
state (`operations_generic/60_dynamics.h`), integrated by classical RK4 at 100 Hz
(`operations_generic.h` step, N_SUBSTEPS = 1; the package's `environment.h`,
SIMULATION_FREQUENCY = 100), then the quaternion renormalised (`70_post_integration.h`). It
is compiled with -Ofast -march=native -fopenmp in float32 (the package's setup.py), and its
vector env's `step` spreads the vehicles over all cores with OpenMP (`vector.h`).

Measured: `vectorN.step` alone, ping-ponging between two state buffers (no copy between steps),
with every vehicle at the hover command (`hovering_throttle_relative` 0.726 of the action range,
i.e. 0.452 in [-1, 1]). L2F's step is its physics plus what its state carries along: the
quaternion renormalised, the state clamped, the last action and a 16-step action history
shifted (`70_post_integration.h`), and one Python call per step for all the vehicles. `sitl
bench`'s step has what L2F's has not: linear drag against the wind and the ground contact.

Usage: l2f_bench.py [--vehicles N] [--seconds S]  (N one of the package's sizes, 1 to 8192).
"""

import argparse
import sys
import time

import numpy as np

# The Crazyflie's hover command in L2F's normalised action [-1, 1]: 2 * 0.7261 - 1
# (`hovering_throttle_relative` of l2f's parameters/dynamics/crazyflie.h).
HOVER_ACTION = 2.0 * 0.7261389721508553 - 1.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    try:
        import l2f
    except ImportError as e:
        print(f"l2f_bench: the `l2f` package is not installed ({e}): make bench installs it "
              "from requirements-bench.txt", file=sys.stderr)
        return 2
    sizes = sorted(l2f.vector_selector)
    if args.vehicles not in l2f.vector_selector:
        print(f"l2f_bench: --vehicles {args.vehicles}: expected one of "
              f"{', '.join(map(str, sizes))} (the sizes l2f is compiled for)", file=sys.stderr)
        return 2
    if not (args.seconds > 0.0 and args.seconds <= 3600.0):
        print(f"l2f_bench: --seconds {args.seconds}: expected a number in (0, 3600]",
              file=sys.stderr)
        return 2
    n = args.vehicles
    vec = l2f.vector_selector[n]
    device = l2f.Device()
    env = vec.VectorEnvironment()
    params = vec.VectorParameters()
    a, b = vec.VectorState(), vec.VectorState()
    rng = vec.VectorRng()
    vec.initialize_rng(device, rng, 0)
    vec.initialize_environment(device, env)
    vec.initial_parameters(device, env, params)
    vec.initial_state(device, env, params, a)
    actions = np.full((n, 4), HOVER_ACTION, dtype=np.float32)
    # Warm-up: OpenMP's thread pool, caches.
    for _ in range(20):
        vec.step(device, env, params, a, actions, b, rng)
        a, b = b, a
    steps = 0
    t0 = time.perf_counter()
    while True:
        for _ in range(50):
            vec.step(device, env, params, a, actions, b, rng)
            a, b = b, a
        steps += 50
        elapsed = time.perf_counter() - t0
        if elapsed >= args.seconds:
            break
    rate = steps * n / elapsed
    print("reference: l2f")
    print(f"vehicles: {n}")
    print("dt_s: 0.01")
    print(f"steps_per_s: {rate:.0f} vehicle-steps/s")
    print(f"ns_per_vehicle_step: {1e9 / rate:.1f} ns")
    return 0


if __name__ == "__main__":
    sys.exit(main())
