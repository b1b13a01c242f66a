"""Builds tiny policy models for the autopilot's tests with the `onnx` package (opset 17).

usage: autopilot_make_model.py OUT.onnx KIND --layout SLOTS [--rate HZ]

SLOTS is the contract's observation layout (`autopilot --contract`, line `obs_layout`), so the
models follow the contract of the binary under test rather than a copy of it.

KIND:
  linear        action = obs @ W + b with the known W, b below (a level vehicle and a gate give
                known rotor commands; see tests/tests/autopilot_cli.rs)
  nan           linear, then + NaN in action[0] and action[2]
  huge          linear, then + [1e9, -1e9, 1e9, -1e9]
  wrong_input   linear on an input of 12 values instead of OBS_DIM
  no_metadata   linear without any metadata_props
  old_contract  linear with contract_version 0
  wrong_output  linear whose output is named `act` instead of `action`
  hover         constant action 0.459 on every motor: the px4_quad preset's hover command
                (u = 0.729, rotor speed 770 rad/s of 150..1000) -- a vehicle that roughly hovers
  mlp           a 64-64 tanh MLP with seeded random weights and a tanh output: the size of
                the trained policies, for `autopilot --bench`
"""
import argparse
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

# The known linear policy. Rows are observation slots (by name), columns the four actions.
BIAS = [-0.6, -0.2, 0.2, 0.0]
ROWS = {
    "rot_gb_zz": [0.1, 0.2, 0.3, 0.4],  # 1 for a level vehicle
    "gate_rel_g_y": [0.02, 0.0, 0.0, 0.0],  # current gate's offset to the right, m
    "gate_rel_g_z": [0.0, 0.0, 0.0, 0.05],  # current gate's offset downwards, m
}


def mlp_graph(obs_dim: int):
    rng = np.random.default_rng(7)
    sizes = [obs_dim, 64, 64, 4]
    inits, nodes, x = [], [], "obs"
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        w = (rng.normal(size=(n_in, n_out)) / np.sqrt(n_in)).astype(np.float32)
        b = np.zeros(n_out, dtype=np.float32)
        inits += [numpy_helper.from_array(w, f"W{i}"), numpy_helper.from_array(b, f"b{i}")]
        y = "action" if i == len(sizes) - 2 else f"h{i}"
        nodes += [
            helper.make_node("Gemm", [x, f"W{i}", f"b{i}"], [f"z{i}"]),
            helper.make_node("Tanh", [f"z{i}"], [y]),
        ]
        x = y
    return nodes, inits


def build(kind: str, slots: list, rate_hz: float) -> onnx.ModelProto:
    obs_dim = 12 if kind == "wrong_input" else len(slots)
    if kind == "mlp":
        nodes, inits = mlp_graph(obs_dim)
        return finish(kind, nodes, inits, obs_dim, "action", slots, rate_hz)
    w = np.zeros((obs_dim, 4), dtype=np.float32)
    if kind != "wrong_input":
        for name, row in ROWS.items():
            w[slots.index(name)] = row
    b = np.array(BIAS, dtype=np.float32)
    if kind == "hover":
        # px4_quad: w_hover = sqrt(m g / (4 k_f)) = sqrt(2.0643 * 9.80665 / (4 * 8.54858e-6))
        # = 769.4 rad/s; u = (w - 150) / (1000 - 150); action = 2 u - 1.
        w_h = (2.0643 * 9.80665 / (4 * 8.54858e-6)) ** 0.5
        a = 2 * (w_h - 150.0) / 850.0 - 1
        w[:] = 0.0
        b = np.full(4, a, dtype=np.float32)
    inits = [numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b")]
    out_name = "act" if kind == "wrong_output" else "action"
    nodes = [helper.make_node("MatMul", ["obs", "W"], ["xw"])]
    if kind in ("nan", "huge"):
        extra = (
            [np.nan, 0.0, np.nan, 0.0] if kind == "nan" else [1e9, -1e9, 1e9, -1e9]
        )
        inits.append(numpy_helper.from_array(np.array(extra, dtype=np.float32), "c"))
        nodes += [
            helper.make_node("Add", ["xw", "b"], ["lin"]),
            helper.make_node("Add", ["lin", "c"], [out_name]),
        ]
    else:
        nodes.append(helper.make_node("Add", ["xw", "b"], [out_name]))
    return finish(kind, nodes, inits, obs_dim, out_name, slots, rate_hz)


def finish(kind, nodes, inits, obs_dim, out_name, slots, rate_hz) -> onnx.ModelProto:
    graph = helper.make_graph(
        nodes,
        f"autopilot_test_{kind}",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", obs_dim])],
        [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["N", 4])],
        inits,
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="autopilot-tests"
    )
    # ONNX Runtime 1.x reads IR version 10 (opset 17 needs >= 8).
    model.ir_version = 8
    if kind != "no_metadata":
        props = {
            "contract_version": "0" if kind == "old_contract" else "1",
            "obs_layout": ",".join(slots),
            "obs_dim": str(len(slots)),
            "act_dim": "4",
            "preset": "px4_quad",
            "control_rate_hz": repr(rate_hz),
            # px4_quad's rotor limits (sitl/presets/px4_quad.toml, PX4's 4001_gz_x500), which
            # the hover model assumes and sitl's handshake reports (issue 17; it was 0 before
            # the handshake compared it).
            "rotor_speed_min_rad_s": "150",
            "rotor_speed_max_rad_s": "1000",
        }
        for k, v in props.items():
            entry = model.metadata_props.add()
            entry.key, entry.value = k, v
    onnx.checker.check_model(model, full_check=True)
    return model


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument(
        "kind",
        choices=[
            "linear", "hover", "nan", "huge", "wrong_input", "no_metadata", "old_contract",
            "wrong_output", "mlp",
        ],
    )
    ap.add_argument("--layout", required=True)
    ap.add_argument("--rate", type=float, default=100.0)
    a = ap.parse_args()
    slots = a.layout.split(",")
    onnx.save(build(a.kind, slots, a.rate), a.out)
    print(f"model: {a.out}")
    print(f"kind: {a.kind}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
