//! The ONNX policy runtime: finding the ONNX Runtime shared library, loading a policy into one
//! session, checking it against the policy contract, and running it every control tick.
//!
//! ONNX Runtime is loaded at run time (`ort`'s `load-dynamic`): nothing is downloaded at build
//! time. The library is the one of the project's Python environment (`make venv` installs the
//! `onnxruntime` package of PyPI, whose `capi/` folder holds `libonnxruntime.so.*`), found by
//! searching upwards from the working directory and from the executable for
//! `.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*`; `ORT_DYLIB_PATH`
//! names another library and takes precedence.
//!
//! A [`Policy`] is checked when it is loaded, before its first tick: the graph has exactly one
//! input, `obs`, float32 `[N, D]` (N dynamic or 1; D = `obs_stack * OBS_DIM`, the metadata's
//! stack of observations, [`crate::contract::stack`]), and an output `action`, float32
//! `[N, ACT_DIM]`; its metadata passes [`ModelMetadata::from_props`]. Every refusal says what
//! was expected and what was found.
//!
//! The per-tick path ([`Policy::run`]) writes the observation into an input tensor allocated
//! once and bound once (ONNX Runtime's I/O binding) and reads the action from an output tensor
//! that is likewise bound once, so the only work per tick is ONNX Runtime's own `Run`. (`ort`'s
//! safe wrapper still makes a few small allocations per call for the handles of the bound
//! outputs it returns; `autopilot --bench` reports them.)

use crate::contract::{ACT_DIM, ContractError, INPUT_NAME, ModelMetadata, OBS_DIM, OUTPUT_NAME};
use ort::memory::Allocator;
use ort::session::{IoBinding, Session};
use ort::value::{Outlet, Tensor, TensorElementType, TensorRef, ValueType};
use std::path::{Path, PathBuf};

/// Why the runtime could not load or run a policy.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// No ONNX Runtime library was found.
    #[error(
        "ONNX Runtime library not found (looked at: {looked}); run `make venv` to install it into .venv, or set ORT_DYLIB_PATH to a libonnxruntime.so"
    )]
    NoRuntime {
        /// Where we looked.
        looked: String,
    },
    /// ONNX Runtime refused something.
    #[error("{context}: {message}")]
    Ort {
        /// What we were doing.
        context: String,
        /// ONNX Runtime's message.
        message: String,
    },
    /// The model file is missing, unreadable or not an ONNX model.
    #[error("{path}: {message}")]
    File {
        /// The model.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The model's metadata does not fit the policy contract.
    #[error("{path}: {error}")]
    Contract {
        /// The model.
        path: String,
        /// What does not fit.
        error: ContractError,
    },
    /// The model's inputs or outputs do not fit the policy contract.
    #[error("{path}: {message}")]
    Graph {
        /// The model.
        path: String,
        /// What was expected and what was found.
        message: String,
    },
    /// A batch call with buffers of the wrong length (a caller's bug, reported, not a panic).
    #[error("batch of {n}: expected {expected} values in `{buffer}`, found {found}")]
    Buffer {
        /// Rows asked for.
        n: usize,
        /// Which buffer.
        buffer: &'static str,
        /// Needed length.
        expected: usize,
        /// Given length.
        found: usize,
    },
}

/// Candidate locations of `libonnxruntime.so` in the project venv's `onnxruntime` package
/// (made by `make venv`), searched upwards from `start`. (`ORT_DYLIB_PATH`, when set, is used
/// instead of any of these; see [`ort_environment`].)
pub fn onnxruntime_candidates(start: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut dir = Some(start);
    while let Some(d) = dir {
        let lib = d.join(".venv").join("lib");
        if let Ok(rd) = std::fs::read_dir(&lib) {
            let mut pys: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with("python3"))
                })
                .collect();
            pys.sort();
            for py in pys {
                let capi = py.join("site-packages/onnxruntime/capi");
                if let Ok(rd) = std::fs::read_dir(&capi) {
                    let mut libs: Vec<PathBuf> = rd
                        .filter_map(|e| e.ok().map(|e| e.path()))
                        .filter(|p| {
                            p.file_name().is_some_and(|n| {
                                n.to_string_lossy().starts_with("libonnxruntime.so")
                            })
                        })
                        .collect();
                    libs.sort();
                    out.extend(libs);
                }
            }
        }
        dir = d.parent();
    }
    out
}

fn ort_err(context: &str) -> impl Fn(ort::Error) -> RuntimeError + '_ {
    move |e| RuntimeError::Ort {
        context: context.to_string(),
        message: e.to_string(),
    }
}

/// The process's ONNX Runtime environment, made from the first library found (once per
/// process: ONNX Runtime can be loaded only once): `ORT_DYLIB_PATH` when set (and nothing
/// else), otherwise the project venv's, looked for upwards from the working directory, the
/// executable and this crate's source folder.
pub fn ort_environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    enum Failure {
        NoRuntime(String),
        Ort(String),
    }
    static ENV: std::sync::OnceLock<Result<ort::environment::Environment, Failure>> =
        std::sync::OnceLock::new();
    let r = ENV.get_or_init(|| {
        if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
            // Named explicitly: use it or say why not, never fall back to another library.
            let c = PathBuf::from(p);
            if !c.is_file() {
                return Err(Failure::NoRuntime(format!(
                    "ORT_DYLIB_PATH={} (no such file)",
                    c.display()
                )));
            }
            return ort::init_from(&c)
                .map_err(|e| Failure::Ort(format!("{}: {e}", c.display())))?
                .with_name("autopilot")
                .build()
                .map_err(|e| Failure::Ort(format!("{}: {e}", c.display())));
        }
        let mut starts = vec![std::env::current_dir().unwrap_or_default()];
        if let Ok(exe) = std::env::current_exe() {
            starts.push(exe);
        }
        starts.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
        let mut looked = Vec::new();
        for s in &starts {
            for c in onnxruntime_candidates(s) {
                if c.is_file() {
                    return ort::init_from(&c)
                        .map_err(|e| Failure::Ort(format!("{}: {e}", c.display())))?
                        .with_name("autopilot")
                        .build()
                        .map_err(|e| Failure::Ort(format!("{}: {e}", c.display())));
                }
                looked.push(c.display().to_string());
            }
            if looked.is_empty() || !looked.iter().any(|l| l.contains(".venv")) {
                looked.push(format!(
                    "{}/**/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*",
                    s.display()
                ));
            }
        }
        looked.dedup();
        Err(Failure::NoRuntime(looked.join(", ")))
    });
    match r {
        Ok(env) => Ok(env),
        Err(Failure::NoRuntime(looked)) => Err(RuntimeError::NoRuntime {
            looked: looked.clone(),
        }),
        Err(Failure::Ort(m)) => Err(RuntimeError::Ort {
            context: "loading ONNX Runtime".into(),
            message: m.clone(),
        }),
    }
}

/// `[N, 33]`-style rendering of an outlet's type; dynamic dimensions by their symbol.
fn describe(t: &ValueType) -> String {
    match t {
        ValueType::Tensor {
            ty,
            shape,
            dimension_symbols,
        } => {
            let dims: Vec<String> = shape
                .iter()
                .enumerate()
                .map(|(i, d)| {
                    if *d >= 0 {
                        d.to_string()
                    } else {
                        match dimension_symbols.get(i) {
                            Some(s) if !s.is_empty() => s.clone(),
                            _ => "?".into(),
                        }
                    }
                })
                .collect();
            format!("{} [{}]", elem_name(*ty), dims.join(", "))
        }
        other => format!("{other:?}"),
    }
}

fn elem_name(t: TensorElementType) -> String {
    match t {
        TensorElementType::Float32 => "float32".into(),
        TensorElementType::Float64 => "float64".into(),
        TensorElementType::Float16 => "float16".into(),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// Whether `outlet` is float32 `[N, width]`, N dynamic or 1. Returns the batch dimension
/// (`None` = dynamic).
fn check_outlet(outlet: &Outlet, width: usize) -> Result<Option<i64>, ()> {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. }
            if *ty == TensorElementType::Float32
                && shape.len() == 2
                && (shape[0] < 0 || shape[0] == 1)
                && shape[1] == width as i64 =>
        {
            Ok((shape[0] >= 0).then_some(shape[0]))
        }
        _ => Err(()),
    }
}

/// Checks the graph's inputs and outputs against the contract; returns whether the batch is
/// dynamic.
fn check_graph(session: &Session, path: &str, width: usize) -> Result<bool, RuntimeError> {
    let graph = |message: String| RuntimeError::Graph {
        path: path.to_string(),
        message,
    };
    let want_in = if width == OBS_DIM {
        format!("float32 [N, {OBS_DIM}]")
    } else {
        format!(
            "float32 [N, {width}] ({} observations of {OBS_DIM})",
            width / OBS_DIM
        )
    };
    let want_out = format!("float32 [N, {ACT_DIM}]");
    let inputs = session.inputs();
    let names = |o: &[Outlet]| {
        o.iter()
            .map(|i| format!("`{}` {}", i.name(), describe(i.dtype())))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if inputs.len() != 1 || inputs[0].name() != INPUT_NAME {
        return Err(graph(format!(
            "inputs: expected one input `{INPUT_NAME}` {want_in}, found {}",
            if inputs.is_empty() {
                "none".into()
            } else {
                names(inputs)
            }
        )));
    }
    let batch_in = check_outlet(&inputs[0], width).map_err(|()| {
        graph(format!(
            "input `{INPUT_NAME}`: expected {want_in}, found {}",
            describe(inputs[0].dtype())
        ))
    })?;
    let outputs = session.outputs();
    let Some(out) = outputs.iter().find(|o| o.name() == OUTPUT_NAME) else {
        return Err(graph(format!(
            "outputs: expected an output `{OUTPUT_NAME}` {want_out}, found {}",
            if outputs.is_empty() {
                "none".into()
            } else {
                names(outputs)
            }
        )));
    };
    // The output's batch may be dynamic even for a fixed input batch (shape inference), so
    // only its width and type are binding here.
    check_outlet(out, ACT_DIM).map_err(|()| {
        graph(format!(
            "output `{OUTPUT_NAME}`: expected {want_out}, found {}",
            describe(out.dtype())
        ))
    })?;
    Ok(batch_in.is_none())
}

/// A policy loaded into one ONNX Runtime session, reused every tick.
pub struct Policy {
    session: Session,
    binding: IoBinding,
    input: Tensor<f32>,
    output: Tensor<f32>,
    dynamic_batch: bool,
    /// Width of an input row (the metadata's `obs_stack * OBS_DIM`).
    input_dim: usize,
    meta: ModelMetadata,
    path: PathBuf,
}

/// The input width a model's raw metadata asks for, before the metadata is checked (the graph
/// is checked first, so that a wrong graph is named as such): `obs_stack` observations when a
/// version-2 model gives a stack in range, else one.
fn declared_width(props: &[(String, String)]) -> usize {
    use crate::contract::{MAX_OBS_STACK, metadata::keys};
    let get = |k: &str| props.iter().find(|(p, _)| p == k).map(|(_, v)| v.trim());
    let v2 = get(keys::CONTRACT_VERSION).and_then(|v| v.parse::<u32>().ok()) == Some(2);
    let k = get(keys::OBS_STACK)
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|k| v2 && (1..=MAX_OBS_STACK).contains(k))
        .unwrap_or(1);
    crate::contract::input_dim(k)
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("path", &self.path)
            .field("meta", &self.meta)
            .field("dynamic_batch", &self.dynamic_batch)
            .finish_non_exhaustive()
    }
}

impl Policy {
    /// Loads `path` into an ONNX Runtime session (one intra-op thread: a batch-1 MLP is far
    /// below the size where a thread pool pays off) and checks its graph and metadata.
    pub fn load(path: &Path) -> Result<Self, RuntimeError> {
        let p = path.display().to_string();
        let file_err = |message: String| RuntimeError::File {
            path: p.clone(),
            message,
        };
        match std::fs::metadata(path) {
            Ok(m) if m.is_file() => {}
            Ok(_) => return Err(file_err("is not a file (expected an ONNX model)".into())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(file_err(
                    "no such file (expected an ONNX model, e.g. policies/uav.onnx)".into(),
                ));
            }
            Err(e) => return Err(file_err(format!("cannot be read: {e}"))),
        }
        let env = ort_environment()?;
        let session = Session::builder(env)
            .map_err(ort_err("session builder"))?
            .with_intra_threads(1)
            .map_err(|e| RuntimeError::Ort {
                context: "session options".into(),
                message: e.to_string(),
            })?
            .commit_from_file(path)
            .map_err(|e| file_err(format!("not a valid ONNX model: {e}")))?;
        let md = session.metadata().map_err(ort_err(&p))?;
        let keys = md.custom_keys().map_err(ort_err(&p))?;
        let props: Vec<(String, String)> = keys
            .into_iter()
            .filter_map(|k| md.custom(&k).map(|v| (k, v)))
            .collect();
        drop(md);
        let input_dim = declared_width(&props);
        let dynamic_batch = check_graph(&session, &p, input_dim)?;
        let meta = ModelMetadata::from_props(props).map_err(|error| RuntimeError::Contract {
            path: p.clone(),
            error,
        })?;

        // The per-tick tensors: allocated and bound once.
        let alloc = Allocator::default();
        let input =
            Tensor::<f32>::new(&alloc, [1usize, input_dim]).map_err(ort_err("input tensor"))?;
        let mut output =
            Tensor::<f32>::new(&alloc, [1usize, ACT_DIM]).map_err(ort_err("output tensor"))?;
        let mut binding = session.create_binding().map_err(ort_err("I/O binding"))?;
        binding
            .bind_input(INPUT_NAME, &input)
            .map_err(ort_err("binding the input"))?;
        binding
            .bind_output(OUTPUT_NAME, &mut output)
            .map_err(ort_err("binding the output"))?;
        Ok(Policy {
            session,
            binding,
            input,
            output,
            dynamic_batch,
            input_dim,
            meta,
            path: path.to_path_buf(),
        })
    }

    /// Width of one input row: `obs_stack` observations of `OBS_DIM` slots.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// The model's contract metadata.
    pub fn metadata(&self) -> &ModelMetadata {
        &self.meta
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the model takes any batch size (else only 1).
    pub fn dynamic_batch(&self) -> bool {
        self.dynamic_batch
    }

    /// The raw action (unchecked; see [`crate::contract::action_to_motor_command`]) for one
    /// input row ([`Self::input_dim`] values: the observation, or the stack of them). The
    /// per-tick path: no tensor is created, the bound ones are reused.
    pub fn run(&mut self, obs: &[f32]) -> Result<[f32; ACT_DIM], RuntimeError> {
        if obs.len() != self.input_dim {
            return Err(RuntimeError::Buffer {
                n: 1,
                buffer: "obs",
                expected: self.input_dim,
                found: obs.len(),
            });
        }
        {
            let (_, data) = self
                .input
                .try_extract_tensor_mut::<f32>()
                .map_err(ort_err("input tensor"))?;
            data.copy_from_slice(obs);
        }
        self.session
            .run_binding(&self.binding)
            .map_err(ort_err("run"))?;
        let (_, data) = self
            .output
            .try_extract_tensor::<f32>()
            .map_err(ort_err("output tensor"))?;
        let mut a = [0.0f32; ACT_DIM];
        if data.len() != ACT_DIM {
            return Err(RuntimeError::Ort {
                context: "output".into(),
                message: format!("expected {ACT_DIM} values, found {}", data.len()),
            });
        }
        a.copy_from_slice(data);
        Ok(a)
    }

    /// Actions for `n` input rows (`obs`: `[n, input_dim]` row-major) into `out`
    /// (`[n, ACT_DIM]`), raw (unchecked). For evaluation and training; a model with a fixed
    /// batch of 1 is run row by row.
    pub fn run_batch(
        &mut self,
        obs: &[f32],
        n: usize,
        out: &mut [f32],
    ) -> Result<(), RuntimeError> {
        let d = self.input_dim;
        if obs.len() < n * d {
            return Err(RuntimeError::Buffer {
                n,
                buffer: "obs",
                expected: n * d,
                found: obs.len(),
            });
        }
        if out.len() < n * ACT_DIM {
            return Err(RuntimeError::Buffer {
                n,
                buffer: "out",
                expected: n * ACT_DIM,
                found: out.len(),
            });
        }
        if n == 0 {
            return Ok(());
        }
        if !self.dynamic_batch || n == 1 {
            for i in 0..n {
                let a = self.run(&obs[i * d..(i + 1) * d])?;
                out[i * ACT_DIM..(i + 1) * ACT_DIM].copy_from_slice(&a);
            }
            return Ok(());
        }
        let t =
            TensorRef::from_array_view(([n, d], &obs[..n * d])).map_err(ort_err("input tensor"))?;
        let outputs = self
            .session
            .run(ort::inputs![INPUT_NAME => t])
            .map_err(ort_err("run"))?;
        let (shape, data) = outputs[OUTPUT_NAME]
            .try_extract_tensor::<f32>()
            .map_err(ort_err("output tensor"))?;
        if data.len() != n * ACT_DIM {
            return Err(RuntimeError::Ort {
                context: "output".into(),
                message: format!("expected shape [{n}, {ACT_DIM}], found {shape:?}"),
            });
        }
        out[..n * ACT_DIM].copy_from_slice(data);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_find_a_venv_library_upwards() {
        let root = std::env::temp_dir().join(format!("autopilot-ort-{}", std::process::id()));
        let capi = root.join(".venv/lib/python3.11/site-packages/onnxruntime/capi");
        std::fs::create_dir_all(&capi).unwrap();
        std::fs::write(capi.join("libonnxruntime.so.1.32.0"), b"").unwrap();
        std::fs::write(capi.join("unrelated.so"), b"").unwrap();
        let deep = root.join("a/b/c");
        std::fs::create_dir_all(&deep).unwrap();
        let c = onnxruntime_candidates(&deep);
        let found: Vec<_> = c.iter().filter(|p| p.starts_with(&root)).collect();
        assert_eq!(found.len(), 1, "{c:?}");
        assert!(found[0].ends_with("libonnxruntime.so.1.32.0"));
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn missing_file_is_a_clear_error_before_onnx_runtime() {
        let err = Policy::load(Path::new("/nonexistent/uav.onnx")).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("/nonexistent/uav.onnx") && msg.contains("no such file"),
            "{msg}"
        );
    }
}
