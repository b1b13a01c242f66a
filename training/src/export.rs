//! ONNX export of the deployed policy, with the `autopilot` contract's metadata.
//!
//! The graph is the deterministic policy: `obs` float32 `[N, obs_stack * OBS_DIM]` ->
//! `Clip((obs - mean) / std, -10, 10)` (the observation normalisation, folded into the graph)
//! -> `Gemm`/`Tanh` layers -> `Clip(-1, 1)` -> `action` float32 `[N, ACT_DIM]`. Opset 17,
//! IR version 8 (the IR of ONNX 1.13, the release that introduced opset 18; opset 17 is valid
//! from IR 8, ONNX `docs/Versioning.md`). Protobuf types are `tract-onnx`'s prost-generated
//! `pb` module (onnx.proto3), so no hand-written encoder is involved.
//!
//! The metadata ([`metadata_for`]) says the airframe the policy was trained on: the preset's
//! name, the control rate, the rotor speed limits and (issue 17) the airframe description the
//! vehicle serves for the same preset (`sitl::vehicle::airframe::describe`: PX4 airframe id,
//! mass, inertia, largest rotor thrust, motor time constant), which the autopilot's handshake
//! compares with what the vehicle says before it commands it.

use crate::rl::policy::ActorCritic;
use autopilot::contract::{INPUT_NAME, ModelAirframe, ModelMetadata, OUTPUT_NAME};
use prost::Message;
use std::path::Path;
use tract_onnx::pb;

/// The opset the graph is written for.
pub const OPSET: i64 = 17;
/// The IR version written.
pub const IR_VERSION: i64 = 8;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The policy's shapes disagree with the contract.
    #[error("policy shape {found} does not match the contract's {expected}")]
    Shape {
        /// The contract's.
        expected: String,
        /// The policy's.
        found: String,
    },
    /// Writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

fn tensor_f32(name: &str, dims: &[i64], data: &[f32]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.to_string(),
        dims: dims.to_vec(),
        data_type: pb::tensor_proto::DataType::Float as i32,
        float_data: data.to_vec(),
        ..Default::default()
    }
}

fn value_info(name: &str, dims: &[Option<i64>], batch_param: &str) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    let dim = dims
        .iter()
        .map(|d| Dimension {
            value: Some(match d {
                Some(v) => Value::DimValue(*v),
                None => Value::DimParam(batch_param.to_string()),
            }),
            ..Default::default()
        })
        .collect();
    pb::ValueInfoProto {
        name: name.to_string(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn node(op: &str, name: &str, inputs: &[&str], output: &str) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.to_string(),
        name: name.to_string(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.to_string()],
        ..Default::default()
    }
}

/// The ONNX model of `ac`'s deterministic policy, with `meta`'s contract keys and `extra`
/// key/value pairs in `metadata_props`.
pub fn policy_model(
    ac: &ActorCritic,
    meta: &ModelMetadata,
    obs_dim: usize,
    act_dim: usize,
) -> Result<pb::ModelProto, ExportError> {
    let sizes = ac.actor.sizes();
    if ac.actor.input_dim() != obs_dim
        || ac.actor.output_dim() != act_dim
        || obs_dim != meta.input_dim()
    {
        return Err(ExportError::Shape {
            expected: format!(
                "[{obs_dim}] -> [{act_dim}], the input {} ({} observations of the contract)",
                meta.input_dim(),
                meta.obs_stack
            ),
            found: format!("{sizes:?}"),
        });
    }
    let d = obs_dim as i64;
    let mut init = vec![
        tensor_f32("obs_mean", &[d], &ac.obs_norm.mean_f32()),
        tensor_f32("obs_std", &[d], &ac.obs_norm.std_f32()),
        tensor_f32("obs_clip_lo", &[], &[-crate::nn::normalizer::CLIP]),
        tensor_f32("obs_clip_hi", &[], &[crate::nn::normalizer::CLIP]),
        tensor_f32("act_lo", &[], &[-1.0]),
        tensor_f32("act_hi", &[], &[1.0]),
    ];
    let mut nodes = vec![
        node("Sub", "obs_centre", &[INPUT_NAME, "obs_mean"], "obs_c"),
        node("Div", "obs_scale", &["obs_c", "obs_std"], "obs_s"),
        node(
            "Clip",
            "obs_clip",
            &["obs_s", "obs_clip_lo", "obs_clip_hi"],
            "x0",
        ),
    ];
    let layers = ac.actor.num_layers();
    let mut x = "x0".to_string();
    for l in 0..layers {
        let (w, b) = ac.actor.layer(l);
        let (fi, fo) = (sizes[l] as i64, sizes[l + 1] as i64);
        let (wn, bn) = (format!("w{l}"), format!("b{l}"));
        init.push(tensor_f32(&wn, &[fi, fo], w));
        init.push(tensor_f32(&bn, &[fo], b));
        let z = format!("z{l}");
        // Gemm: Y = A B + C with B [in, out] (transB = 0), C broadcast over the batch.
        nodes.push(node("Gemm", &format!("dense{l}"), &[&x, &wn, &bn], &z));
        if l + 1 < layers {
            let h = format!("h{l}");
            nodes.push(node("Tanh", &format!("tanh{l}"), &[&z], &h));
            x = h;
        } else {
            x = z;
        }
    }
    nodes.push(node(
        "Clip",
        "action_clip",
        &[&x, "act_lo", "act_hi"],
        OUTPUT_NAME,
    ));
    let graph = pb::GraphProto {
        name: "policy".to_string(),
        node: nodes,
        initializer: init,
        input: vec![value_info(INPUT_NAME, &[None, Some(d)], "N")],
        output: vec![value_info(OUTPUT_NAME, &[None, Some(act_dim as i64)], "N")],
        doc_string: "Deterministic PPO policy: normalised observation -> tanh MLP -> clip".into(),
        ..Default::default()
    };
    Ok(pb::ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "training".to_string(),
        producer_version: env!("CARGO_PKG_VERSION").to_string(),
        graph: Some(graph),
        metadata_props: meta
            .to_props()
            .into_iter()
            .map(|(key, value)| pb::StringStringEntryProto { key, value })
            .collect(),
        ..Default::default()
    })
}

/// The contract's metadata of a policy trained on `preset` at `control_rate_hz`, with the
/// airframe description the vehicle of that preset serves (from the preset as given: the
/// nominal one, not a perturbed copy).
pub fn metadata_for(preset: &sitl::physics::Preset, control_rate_hz: f64) -> ModelMetadata {
    let mut m = ModelMetadata::new(
        &preset.name,
        control_rate_hz,
        preset.rotor_speed_min_rad_s,
        preset.rotor_speed_max_rad_s,
    );
    m.airframe = ModelAirframe::from_description(&sitl::vehicle::airframe::describe(preset));
    m
}

/// The serialised model.
pub fn policy_bytes(
    ac: &ActorCritic,
    meta: &ModelMetadata,
    obs_dim: usize,
    act_dim: usize,
) -> Result<Vec<u8>, ExportError> {
    Ok(policy_model(ac, meta, obs_dim, act_dim)?.encode_to_vec())
}

/// Writes the model to `path` (through a temporary file and a rename, so a reader never sees
/// half a model).
pub fn write_policy(
    path: &Path,
    ac: &ActorCritic,
    meta: &ModelMetadata,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), ExportError> {
    let bytes = policy_bytes(ac, meta, obs_dim, act_dim)?;
    let io = |source| ExportError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("onnx.tmp");
    std::fs::write(&tmp, &bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::policy::PolicyShape;
    use mission::rng::Pcg64;
    use tract_onnx::prelude::*;

    fn policy(obs_dim: usize) -> ActorCritic {
        let mut rng = Pcg64::new(9, 0);
        let shape = PolicyShape {
            obs_dim,
            critic_dim: obs_dim + 2,
            act_dim: 4,
            hidden: vec![16, 16],
        };
        let mut ac = ActorCritic::new(shape, -0.5, &[0.1, 0.2, -0.3, 0.0], &mut rng);
        // Non-trivial normalisation and a larger output layer so the clip is exercised.
        let xs: Vec<f32> = (0..64 * obs_dim)
            .map(|i| (i % 7) as f32 * 0.5 - 1.0)
            .collect();
        ac.obs_norm.update(&xs, 64);
        for p in ac.actor.params.iter_mut() {
            *p *= 3.0;
        }
        ac
    }

    /// tract (a pure-Rust ONNX runtime) runs the exported bytes and agrees with our forward.
    #[test]
    fn tract_runs_export_and_matches_forward() {
        let od = autopilot::contract::OBS_DIM;
        let ac = policy(od);
        let meta = ModelMetadata::new("px4_quad", 100.0, 100.0, 1000.0);
        let bytes = policy_bytes(&ac, &meta, od, 4).unwrap();
        let n = 5;
        let mut rng = Pcg64::new(1, 1);
        let obs: Vec<f32> = (0..n * od).map(|_| 3.0 * rng.normal() as f32).collect();
        let model = tract_onnx::onnx()
            .model_for_read(&mut &bytes[..])
            .unwrap()
            .with_input_fact(0, f32::fact([n, od]).into())
            .unwrap()
            .into_optimized()
            .unwrap()
            .into_runnable()
            .unwrap();
        let input = tract_ndarray::Array2::from_shape_vec((n, od), obs.clone()).unwrap();
        let out = model.run(tvec!(Tensor::from(input).into())).unwrap();
        let got = out[0].to_plain_array_view::<f32>().unwrap();
        let mut want = vec![0.0; n * 4];
        let mut nb = vec![0.0; n * od];
        let mut cache = ac.actor.cache(n);
        ac.deterministic_action(&obs, n, &mut nb, &mut cache, &mut want);
        let mut clipped = 0;
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{g} vs {w}");
            if w.abs() == 1.0 {
                clipped += 1;
            }
        }
        assert!(
            clipped < n * 4,
            "all outputs saturated: the test would be weak"
        );
    }

    #[test]
    fn metadata_and_opset_are_written() {
        let od = autopilot::contract::OBS_DIM;
        let ac = policy(od);
        let meta = ModelMetadata::new("px4_quad", 100.0, 100.0, 1000.0);
        let m = policy_model(&ac, &meta, od, 4).unwrap();
        assert_eq!(m.opset_import[0].version, OPSET);
        let props: Vec<(String, String)> = m
            .metadata_props
            .iter()
            .map(|p| (p.key.clone(), p.value.clone()))
            .collect();
        assert_eq!(props, meta.to_props());
    }

    /// The exported model says its airframe with the values the vehicle of the same preset
    /// serves (the handshake's two sides from one description).
    #[test]
    fn the_airframe_description_is_written_for_both_presets() {
        let od = autopilot::contract::OBS_DIM;
        let ac = policy(od);
        for (name, id, mass, t_max) in [
            ("px4_quad", 4001, 2.0643, 8.54858),
            ("crazyflie", 4901, 0.027, 0.148829),
        ] {
            let preset = sitl::physics::Preset::builtin(name).unwrap();
            let meta = metadata_for(&preset, 50.0);
            let m = policy_model(&ac, &meta, od, 4).unwrap();
            let back = ModelMetadata::from_props(
                m.metadata_props
                    .iter()
                    .map(|p| (p.key.clone(), p.value.clone())),
            )
            .unwrap();
            assert_eq!(back, meta);
            let a = back.airframe;
            assert_eq!(a.airframe_id, Some(id), "{name}");
            assert_eq!(a.mass_kg, Some(mass), "{name}");
            assert_eq!(a.inertia_kg_m2.map(Option::unwrap), preset.inertia_kg_m2);
            assert!(
                (a.rotor_thrust_max_n.unwrap() - t_max).abs() < 1e-5,
                "{name}"
            );
            assert_eq!(a.motor_time_constant_s, Some(preset.motor_time_constant_s));
            assert_eq!(back.rotor_speed_max_rad_s, preset.rotor_speed_max_rad_s);
        }
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let ac = policy(7);
        let meta = ModelMetadata::new("px4_quad", 100.0, 100.0, 1000.0);
        let e = policy_model(&ac, &meta, autopilot::contract::OBS_DIM, 4).unwrap_err();
        assert!(e.to_string().contains("does not match"), "{e}");
    }
}
