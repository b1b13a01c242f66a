"""Makes the models a hot swap must refuse, from a shipped policy, with the `onnx` package.

usage: hot_swap_models.py POLICY.onnx OUT_DIR

Writes into OUT_DIR:
  corrupt.onnx    the first half of POLICY's bytes, then every 7th byte flipped: not a model
  crazyflie.onnx  POLICY with the Crazyflie's airframe in its metadata (preset crazyflie, its
                  rotor limits 0..2272.63 rad/s and mass 0.027 kg, sitl/presets/crazyflie.toml):
                  a model for another airframe
  nan.onnx        POLICY whose output has NaN added to action[1]: a valid model of the right
                  airframe whose test inference is not finite
and prints `name: path` for each.
"""
import os
import sys

import numpy as np
import onnx
from onnx import helper, numpy_helper


def set_meta(model, key, value):
    for p in model.metadata_props:
        if p.key == key:
            p.value = value
            return
    e = model.metadata_props.add()
    e.key, e.value = key, value


def main() -> int:
    src, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    raw = bytearray(open(src, "rb").read())
    bad = raw[: len(raw) // 2]
    for i in range(0, len(bad), 7):
        bad[i] ^= 0xFF
    path = os.path.join(out, "corrupt.onnx")
    open(path, "wb").write(bytes(bad))
    print(f"corrupt: {path}")

    cf = onnx.load(src)
    # sitl/presets/crazyflie.toml: mass_kg 0.027, rotor_speed_min/max_rad_s 0 and 2272.63.
    for k, v in [
        ("preset", "crazyflie"),
        ("rotor_speed_min_rad_s", "0"),
        ("rotor_speed_max_rad_s", "2272.63"),
        ("mass_kg", "0.027"),
    ]:
        set_meta(cf, k, v)
    path = os.path.join(out, "crazyflie.onnx")
    onnx.save(cf, path)
    print(f"crazyflie: {path}")

    nan = onnx.load(src)
    g = nan.graph
    out_name = "action"
    for node in g.node:
        node.output[:] = ["action_raw" if o == out_name else o for o in node.output]
    g.initializer.append(
        numpy_helper.from_array(np.array([0.0, np.nan, 0.0, 0.0], dtype=np.float32), "nan_c")
    )
    g.node.append(helper.make_node("Add", ["action_raw", "nan_c"], [out_name]))
    onnx.checker.check_model(nan)
    path = os.path.join(out, "nan.onnx")
    onnx.save(nan, path)
    print(f"nan: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
