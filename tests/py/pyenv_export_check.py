"""Export from Python (issue 20): the actor of a `train learn` checkpoint, read as plain numbers
(as a policy trained in any framework would be), written by `uav_policy.export_onnx`. The
test then flies both models with `train eval`; here ONNX Runtime checks that the two graphs
give the same actions, and that the contract's metadata is there.

Usage: pyenv_export_check.py CHECKPOINT CONFIG OUT.onnx REFERENCE.onnx
"""

import json
import sys

import numpy as np
import onnx
import onnxruntime as ort

import uav_policy


def main() -> int:
    ckpt, config, out, reference = sys.argv[1:5]
    with open(ckpt, encoding="utf-8") as f:
        ac = json.load(f)["ppo"]["ac"]
    sizes = ac["actor"]["sizes"]
    params = np.asarray(ac["actor"]["params"], dtype=np.float32)
    weights, biases, at = [], [], 0
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        weights.append(params[at : at + fan_in * fan_out].reshape(fan_in, fan_out))
        at += fan_in * fan_out
        biases.append(params[at : at + fan_out])
        at += fan_out
    assert at == params.size, (at, params.size)
    uav_policy.export_onnx(
        out,
        weights,
        biases,
        config,
        obs_mean=ac["obs_norm"]["mean"],
        obs_var=ac["obs_norm"]["var"],
        metadata={"exported_by": "tests/py/pyenv_export_check.py"},
    )
    meta = {p.key: p.value for p in onnx.load(out).metadata_props}
    ref_meta = {p.key: p.value for p in onnx.load(reference).metadata_props}
    for key in ("contract_version", "obs_layout", "obs_dim", "act_dim", "preset", "control_rate_hz"):
        assert meta.get(key) == ref_meta.get(key), (key, meta.get(key), ref_meta.get(key))
    assert meta["exported_by"] == "tests/py/pyenv_export_check.py"
    rng = np.random.default_rng(4)
    obs = (3.0 * rng.standard_normal((64, sizes[0]))).astype(np.float32)
    got = ort.InferenceSession(out).run(None, {"obs": obs})[0]
    want = ort.InferenceSession(reference).run(None, {"obs": obs})[0]
    if not np.array_equal(got, want):
        print(f"actions differ: max |diff| {np.abs(got - want).max()}")
        return 1
    # Refused input names what is wrong.
    for bad, needle in (
        (dict(weights=weights[:-1], biases=biases[:-1]), "outputs"),
        (dict(weights=[weights[0].T] + weights[1:], biases=biases), "weights[0]"),
        (dict(weights=weights, biases=biases, obs_mean=[0.0]), "both or neither"),
    ):
        try:
            uav_policy.export_onnx(out + ".bad", config=config, **bad)
        except ValueError as e:
            assert needle in str(e), (needle, str(e))
        else:
            raise AssertionError(f"{needle}: accepted")
    print(f"layers: {len(weights)}")
    print("same_actions: true")
    return 0


if __name__ == "__main__":
    sys.exit(main())
