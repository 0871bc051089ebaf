//! Loading a model, checking its contract, and running batches through it.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use half::f16;
use ort::session::builder::SessionBuilder;
use ort::session::{Session, SessionInputValue};
use ort::value::{DynValue, Tensor};

use crate::contract::{self, BatchAxis, Contract, ModelKind, TensorSpec};
use crate::decode::RAW_LEN;
use crate::embedding::{Dtype, Embedding, EmbeddingShape};
use crate::error::{Error, Result};
use crate::provider::{ExecutionProvider, Placement, ProviderOptions};
use crate::runtime::Runtime;

/// How sessions are created.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModelOptions {
    /// The ONNX Runtime library; `None`: [`crate::runtime::default_dylib_path`].
    pub runtime: Option<PathBuf>,
    /// Intra-op threads per session; 0 lets ONNX Runtime choose (one per core).
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin (lower latency, burns CPU between runs); default off.
    pub spinning: bool,
    /// The execution provider (default: the CPU).
    pub provider: ProviderOptions,
}

/// An ONNX Runtime session for any model file, with `options` (runtime, threads, spinning,
/// provider) but no contract check: what [`Model::load`] starts from, and what benchmarks use
/// for helper graphs such as a plain MatMul. Also says where it runs (`provider` module docs).
pub fn open_session(path: &Path, options: &ModelOptions) -> Result<(Session, Placement)> {
    let runtime = Runtime::get(options.runtime.as_deref())?;
    let load_error = |reason: String| Error::ModelLoad {
        model: path.to_path_buf(),
        reason,
    };
    if !path.is_file() {
        return Err(load_error("no such file".to_owned()));
    }
    let builder = || -> Result<SessionBuilder> {
        let mut builder = Session::builder(runtime.environment())
            .map_err(|e| load_error(e.to_string()))?
            .with_intra_op_spinning(options.spinning)
            .map_err(|e| load_error(e.to_string()))?;
        if options.intra_threads > 0 {
            builder = builder
                .with_intra_threads(options.intra_threads)
                .map_err(|e| load_error(e.to_string()))?;
        }
        Ok(builder)
    };
    let on_cpu = || -> Result<Session> {
        builder()?
            .commit_from_file(path)
            .map_err(|e| load_error(e.to_string()))
    };
    let provider = &options.provider;
    // A provider failure is the provider's error (the model itself is tried on the CPU only
    // where fallback is allowed, so a broken model file still reads as one).
    // ONNX Runtime's messages may end in a newline: errors here are one line.
    let reason = |e: &dyn std::fmt::Display| e.to_string().trim_end().to_owned();
    let on_provider = || -> std::result::Result<Session, String> {
        let Some(dispatch) = provider.dispatch()? else {
            return on_cpu().map_err(|e| reason(&e));
        };
        builder()
            .map_err(|e| reason(&e))?
            .with_execution_providers([dispatch])
            .map_err(|e| reason(&e))?
            .commit_from_file(path)
            .map_err(|e| reason(&e))
    };
    if provider.provider == ExecutionProvider::Cpu {
        return Ok((on_cpu()?, provider.placement()));
    }
    match on_provider() {
        Ok(session) => Ok((session, provider.placement())),
        Err(reason) if provider.fallback_to_cpu => {
            let placement = Placement {
                fallback: Some(provider.error(reason).to_string()),
                ..ProviderOptions::default().placement()
            };
            Ok((on_cpu()?, placement))
        }
        Err(reason) => Err(provider.error(reason)),
    }
}

/// A loaded model that passed its contract check.
pub struct Model {
    session: Session,
    contract: Contract,
    shape: EmbeddingShape,
    path: PathBuf,
    placement: Placement,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("path", &self.path)
            .field("contract", &self.contract)
            .finish()
    }
}

impl Model {
    /// Loads `path` as a model of `kind` for embeddings of `shape` and checks its contract.
    pub fn load(
        kind: ModelKind,
        path: &Path,
        shape: EmbeddingShape,
        options: &ModelOptions,
    ) -> Result<Model> {
        let (session, placement) = open_session(path, options)?;
        let contract = contract::check(kind, shape, session.inputs(), session.outputs()).map_err(
            |problem| Error::Contract {
                model: path.to_path_buf(),
                problem: problem.to_string(),
            },
        )?;
        Ok(Model {
            session,
            contract,
            shape,
            path: path.to_path_buf(),
            placement,
        })
    }

    /// Where the model runs.
    pub fn placement(&self) -> &Placement {
        &self.placement
    }

    /// What the contract check found.
    pub fn contract(&self) -> &Contract {
        &self.contract
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The embedding shape the model was checked against.
    pub fn embedding_shape(&self) -> EmbeddingShape {
        self.shape
    }

    /// A custom metadata entry of the model (`metadata_props` in the ONNX file).
    pub fn metadata(&self, key: &str) -> Option<String> {
        self.session.metadata().ok()?.custom(key)
    }

    fn expect_kind(&self, kind: ModelKind) -> Result<()> {
        if self.contract.kind == kind {
            Ok(())
        } else {
            Err(Error::Input(format!(
                "`{}` is a {} model, not a {kind} model",
                self.path.display(),
                self.contract.kind
            )))
        }
    }

    /// f_pose on each (x_i, x_j) pair: one row of raw outputs per pair, in order.
    pub fn pose(&mut self, pairs: &[(&Embedding, &Embedding)]) -> Result<Vec<[f32; RAW_LEN]>> {
        self.expect_kind(ModelKind::Pose)?;
        let items: Vec<Vec<&[f32]>> = pairs
            .iter()
            .map(|(i, j)| vec![i.values(), j.values()])
            .collect();
        Ok(self.run_items(&items)?.into_iter().map(to_raw).collect())
    }

    /// `bev` on each (x_i, x_j, raw_ij) triple: one 384-vector per triple.
    pub fn bev(
        &mut self,
        triples: &[(&Embedding, &Embedding, &[f32; RAW_LEN])],
    ) -> Result<Vec<Vec<f32>>> {
        self.expect_kind(ModelKind::Bev)?;
        let items: Vec<Vec<&[f32]>> = triples
            .iter()
            .map(|(i, j, raw)| vec![i.values(), j.values(), &raw[..]])
            .collect();
        self.run_items(&items)
    }

    /// `bevdec` on each 384-vector: 60 x 60 logits per vector, row-major, row 0 forward.
    pub fn bevdec(&mut self, features: &[&[f32]]) -> Result<Vec<Vec<f32>>> {
        self.expect_kind(ModelKind::BevDec)?;
        let items: Vec<Vec<&[f32]>> = features.iter().map(|f| vec![*f]).collect();
        self.run_items(&items)
    }

    /// `enc` on each image (`[3, 224, 224]` values in `[0, 1]`, channel-major): one embedding each.
    pub fn encode(&mut self, images: &[&[f32]]) -> Result<Vec<Embedding>> {
        self.expect_kind(ModelKind::Enc)?;
        let items: Vec<Vec<&[f32]>> = images.iter().map(|im| vec![*im]).collect();
        let shape = self.shape;
        self.run_items(&items)?
            .into_iter()
            .map(|values| Embedding::from_values(shape, values))
            .collect()
    }

    /// Runs `items` (for each item, one slice per contract input, in contract order) and
    /// returns each item's output. Splits into runs that fit a fixed batch axis, padding the
    /// last run by repeating its last item.
    pub fn run_items(&mut self, items: &[Vec<&[f32]>]) -> Result<Vec<Vec<f32>>> {
        let (specs, out_spec) = self.contract.kind.spec(self.shape);
        for (n, item) in items.iter().enumerate() {
            if item.len() != specs.len() {
                return Err(Error::Input(format!(
                    "item {n} has {} inputs, the {} model takes {}",
                    item.len(),
                    self.contract.kind,
                    specs.len()
                )));
            }
            if let Some((spec, data)) = specs
                .iter()
                .zip(item)
                .find(|(s, d)| d.len() != s.item_len())
            {
                return Err(Error::Input(format!(
                    "item {n}: input {spec} needs {} values per item, got {}",
                    spec.item_len(),
                    data.len()
                )));
            }
        }
        let chunk = match self.contract.batch {
            BatchAxis::Dynamic => items.len().max(1),
            BatchAxis::Fixed(n) => n,
        };
        let mut outputs = Vec::with_capacity(items.len());
        for run in items.chunks(chunk) {
            let padded: Vec<&Vec<&[f32]>> = run
                .iter()
                .chain(std::iter::repeat(&run[run.len() - 1]))
                .take(chunk)
                .collect();
            let rows = self.run_once(&specs, &out_spec, &padded)?;
            outputs.extend(rows.into_iter().take(run.len()));
        }
        Ok(outputs)
    }

    fn run_once(
        &mut self,
        specs: &[TensorSpec],
        out_spec: &TensorSpec,
        items: &[&Vec<&[f32]>],
    ) -> Result<Vec<Vec<f32>>> {
        let batch = items.len();
        let mut inputs: Vec<(Cow<'static, str>, SessionInputValue<'static>)> = Vec::new();
        for (k, (spec, found)) in specs.iter().zip(&self.contract.inputs).enumerate() {
            let mut shape = vec![batch];
            shape.extend(&spec.dims);
            let data = items.iter().flat_map(|item| item[k].iter().copied());
            let value: SessionInputValue<'static> = match found.dtype {
                // The contract admits only f32 and f16 tensors (`contract::found_tensor`).
                Dtype::U8 => return Err(Error::Run(format!("input `{}` is u8", spec.name))),
                Dtype::F32 => {
                    Tensor::from_array((shape, data.collect::<Vec<f32>>())).map(Into::into)
                }
                Dtype::F16 => {
                    Tensor::from_array((shape, data.map(f16::from_f32).collect::<Vec<f16>>()))
                        .map(Into::into)
                }
            }
            .map_err(|e| Error::Run(format!("cannot make input `{}`: {e}", spec.name)))?;
            inputs.push((Cow::Borrowed(spec.name), value));
        }
        let outputs = self
            .session
            .run(inputs)
            .map_err(|e| Error::Run(format!("`{}`: {e}", self.path.display())))?;
        let value = outputs
            .get(out_spec.name)
            .ok_or_else(|| Error::Run(format!("output `{}` missing", out_spec.name)))?;
        let (dims, flat) = extract_f32(value, self.contract.output.dtype)?;
        let per_item = out_spec.item_len();
        if flat.len() != batch * per_item {
            return Err(Error::Run(format!(
                "output `{}` has shape {dims:?}, expected [{batch}, {:?}]",
                out_spec.name, out_spec.dims
            )));
        }
        Ok(flat.chunks_exact(per_item).map(<[f32]>::to_vec).collect())
    }
}

fn extract_f32(value: &DynValue, dtype: Dtype) -> Result<(Vec<i64>, Vec<f32>)> {
    let err = |e: ort::Error| Error::Run(format!("cannot read output: {e}"));
    Ok(match dtype {
        // The contract admits only f32 and f16 tensors (`contract::found_tensor`).
        Dtype::U8 => return Err(Error::Run("output is u8".into())),
        Dtype::F32 => {
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(err)?;
            (shape.to_vec(), data.to_vec())
        }
        Dtype::F16 => {
            let (shape, data) = value.try_extract_tensor::<f16>().map_err(err)?;
            (shape.to_vec(), data.iter().map(|v| v.to_f32()).collect())
        }
    })
}

fn to_raw(row: Vec<f32>) -> [f32; RAW_LEN] {
    let mut raw = [0.0; RAW_LEN];
    raw.copy_from_slice(&row);
    raw
}
