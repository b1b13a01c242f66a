"""Checks a policy exported by `train learn` with the onnx package's checker (full shape
inference) and runs it in onnxruntime's Python API.

usage: training_onnx_check.py MODEL.onnx OBS_DIM
The input is OBS_DIM wide, or obs_stack * OBS_DIM for a stacked model (contract version 2).
Prints `name: value` lines; exits non-zero on any failure.
"""
import sys

import numpy as np
import onnx
import onnxruntime as ort


def main() -> int:
    path, obs_dim = sys.argv[1], int(sys.argv[2])
    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    opset = max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
    assert opset >= 17, f"opset {opset} < 17"
    props = {p.key: p.value for p in model.metadata_props}
    for key in ("contract_version", "obs_layout", "obs_dim", "act_dim", "preset",
                "control_rate_hz", "rotor_speed_min_rad_s", "rotor_speed_max_rad_s",
                # The airframe trained on, for the autopilot's handshake (issue 17).
                "airframe_id", "mass_kg", "inertia_xx_kg_m2", "inertia_yy_kg_m2",
                "inertia_zz_kg_m2", "rotor_thrust_max_n", "motor_time_constant_s"):
        assert key in props, f"metadata key {key} missing: {sorted(props)}"
    assert int(props["obs_dim"]) == obs_dim, props["obs_dim"]
    assert len(props["obs_layout"].split(",")) == obs_dim
    version = int(props["contract_version"])
    assert version in (1, 2), version
    stack = int(props["obs_stack"]) if version == 2 else 1
    assert version == 2 or "obs_stack" not in props, props
    width = stack * obs_dim
    (inp,) = model.graph.input
    (out,) = model.graph.output
    assert inp.name == "obs" and out.name == "action", (inp.name, out.name)
    dims = [d.dim_value or d.dim_param for d in inp.type.tensor_type.shape.dim]
    assert dims[1] == width and isinstance(dims[0], str), dims
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).normal(0.0, 3.0, size=(7, width)).astype(np.float32)
    (y,) = sess.run(["action"], {"obs": x})
    assert y.shape == (7, 4), y.shape
    assert np.all(np.isfinite(y)) and np.all(np.abs(y) <= 1.0), y
    print(f"opset: {opset}")
    print(f"contract_version: {version}")
    print(f"obs_stack: {stack}")
    print(f"input_dim: {width}")
    print(f"ir_version: {model.ir_version}")
    print(f"preset: {props['preset']}")
    print(f"airframe_id: {props['airframe_id']}")
    print("onnx_checker: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
