//! Model contracts: the inputs and outputs each kind of model must have (docs/models.md).

use std::fmt;

use ort::value::{Outlet, TensorElementType, ValueType};

use crate::decode::RAW_LEN;
use crate::embedding::{Dtype, EmbeddingShape};

/// Width of one `bev` feature vector.
pub const BEV_FEATURES: usize = 384;
/// Cells per side of the BEV grid (0.1 m each, 6 m x 6 m, row 0 forward).
pub const BEV_CELLS: usize = 60;
/// Side of one BEV cell, metres.
pub const BEV_CELL_M: f32 = 0.1;
/// Side of the square image `enc` takes.
pub const IMAGE_SIZE: usize = 224;

/// The kinds of model this crate runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelKind {
    /// f_pose: `x_i`, `x_j` `[B,S,F]` -> `raw` `[B,17]`.
    Pose,
    /// Per-neighbour BEV feature: `x_i`, `x_j` `[B,S,F]`, `raw` `[B,17]` -> `bev` `[B,384]`.
    Bev,
    /// BEV decoder: `bev` `[B,384]` -> `logits` `[B,1,60,60]`.
    BevDec,
    /// f_enc: `image` `[B,3,224,224]` in `[0,1]` -> `embedding` `[B,S,F]`.
    Enc,
}

impl ModelKind {
    /// The kind's name as used in docs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Pose => "pose",
            ModelKind::Bev => "bev",
            ModelKind::BevDec => "bevdec",
            ModelKind::Enc => "enc",
        }
    }

    /// The kind's inputs and output, for embeddings of `shape`. Every tensor's first axis is
    /// the batch axis.
    pub fn spec(self, shape: EmbeddingShape) -> (Vec<TensorSpec>, TensorSpec) {
        let emb = |name| TensorSpec::new(name, &[shape.rows, shape.features]);
        match self {
            ModelKind::Pose => (
                vec![emb("x_i"), emb("x_j")],
                TensorSpec::new("raw", &[RAW_LEN]),
            ),
            ModelKind::Bev => (
                vec![emb("x_i"), emb("x_j"), TensorSpec::new("raw", &[RAW_LEN])],
                TensorSpec::new("bev", &[BEV_FEATURES]),
            ),
            ModelKind::BevDec => (
                vec![TensorSpec::new("bev", &[BEV_FEATURES])],
                TensorSpec::new("logits", &[1, BEV_CELLS, BEV_CELLS]),
            ),
            ModelKind::Enc => (
                vec![TensorSpec::new("image", &[3, IMAGE_SIZE, IMAGE_SIZE])],
                emb("embedding"),
            ),
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One tensor a contract requires: its name and its dimensions after the batch axis. Its
/// element type must be f32 or f16.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// Tensor name in the graph.
    pub name: &'static str,
    /// Dimensions after the batch axis.
    pub dims: Vec<usize>,
}

impl TensorSpec {
    fn new(name: &'static str, dims: &[usize]) -> TensorSpec {
        TensorSpec {
            name,
            dims: dims.to_vec(),
        }
    }

    /// Elements per batch item.
    pub fn item_len(&self) -> usize {
        self.dims.iter().product()
    }
}

impl fmt::Display for TensorSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}` f32|f16 [batch", self.name)?;
        self.dims.iter().try_for_each(|d| write!(f, ", {d}"))?;
        f.write_str("]")
    }
}

/// A tensor as the model declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundTensor {
    /// Name in the graph.
    pub name: String,
    /// Element type.
    pub dtype: Dtype,
    /// Declared dimensions; `None` for a dynamic one.
    pub dims: Vec<Option<usize>>,
}

impl fmt::Display for FoundTensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "`{}` {} {}",
            self.name,
            self.dtype,
            DimsDisplay(&self.dims)
        )
    }
}

struct DimsDisplay<'a>(&'a [Option<usize>]);

impl fmt::Display for DimsDisplay<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.0.iter().enumerate() {
            let sep = if i == 0 { "" } else { ", " };
            match d {
                Some(n) => write!(f, "{sep}{n}")?,
                None => write!(f, "{sep}?")?,
            }
        }
        f.write_str("]")
    }
}

/// The batch sizes a model accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchAxis {
    /// Any batch size.
    Dynamic,
    /// Exactly this many items per run (batches are split and padded to fit).
    Fixed(usize),
}

/// What a model was found to have, once it passed its contract check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Contract {
    /// The kind it was checked against.
    pub kind: ModelKind,
    /// Its inputs, in the order of [`ModelKind::spec`].
    pub inputs: Vec<FoundTensor>,
    /// Its output named by the contract.
    pub output: FoundTensor,
    /// Other outputs the model has (computed by ONNX Runtime, ignored here).
    pub extra_outputs: Vec<String>,
    /// The batch sizes it accepts.
    pub batch: BatchAxis,
}

impl fmt::Display for Contract {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} model: ", self.kind)?;
        for (i, t) in self.inputs.iter().enumerate() {
            write!(f, "{}{t}", if i == 0 { "" } else { ", " })?;
        }
        write!(f, " -> {}; batch ", self.output)?;
        match self.batch {
            BatchAxis::Dynamic => f.write_str("dynamic")?,
            BatchAxis::Fixed(n) => write!(f, "fixed at {n}")?,
        }
        if !self.extra_outputs.is_empty() {
            write!(f, "; ignored outputs: {}", self.extra_outputs.join(", "))?;
        }
        Ok(())
    }
}

/// The tensor as declared, or (as the error) a description of it when it is not an f32 or
/// f16 tensor.
fn found_tensor(outlet: &Outlet) -> Result<FoundTensor, String> {
    let ValueType::Tensor { ty, shape, .. } = outlet.dtype() else {
        return Err(format!(
            "`{}`, not a tensor ({:?})",
            outlet.name(),
            outlet.dtype()
        ));
    };
    let dims: Vec<Option<usize>> = shape.iter().map(|&d| usize::try_from(d).ok()).collect();
    let dtype = match ty {
        TensorElementType::Float32 => Dtype::F32,
        TensorElementType::Float16 => Dtype::F16,
        other => {
            return Err(format!(
                "`{}` {other} {}",
                outlet.name(),
                DimsDisplay(&dims)
            ))
        }
    };
    Ok(FoundTensor {
        name: outlet.name().to_owned(),
        dtype,
        dims,
    })
}

/// Whether a tensor is one of a model's inputs or one of its outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A model input.
    Input,
    /// A model output.
    Output,
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Role::Input => "input",
            Role::Output => "output",
        })
    }
}

/// How a model's declared inputs and outputs break its kind's contract. The message says
/// what was expected and what was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ContractError {
    /// The model has an input its kind does not take.
    UnexpectedInput {
        /// The kind checked against.
        kind: ModelKind,
        /// The input's name.
        name: String,
        /// The inputs the kind takes.
        expected: Vec<&'static str>,
        /// The model's inputs.
        found: Vec<String>,
    },
    /// A tensor the kind requires is missing.
    Missing {
        /// Input or output.
        role: Role,
        /// The tensor required.
        spec: TensorSpec,
        /// The model's tensors of that role.
        found: Vec<String>,
    },
    /// A tensor has another element type, rank or dimension, or a batch axis of 0.
    Mismatch {
        /// Input or output.
        role: Role,
        /// The tensor required.
        spec: TensorSpec,
        /// The tensor as the model declares it.
        found: String,
    },
    /// Two tensors declare different fixed batch sizes.
    BatchMismatch {
        /// Input or output.
        role: Role,
        /// The tensor found with `batch`.
        name: &'static str,
        /// Its batch size.
        batch: usize,
        /// The batch size of a tensor checked before it.
        other: usize,
    },
}

impl fmt::Display for ContractError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let quoted = |names: &[&str]| {
            names
                .iter()
                .map(|n| format!("`{n}`"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let owned =
            |names: &[String]| quoted(&names.iter().map(String::as_str).collect::<Vec<_>>());
        match self {
            ContractError::UnexpectedInput {
                kind,
                name,
                expected,
                found,
            } => write!(
                f,
                "unexpected input `{name}`; a {kind} model takes exactly {} (found inputs: {})",
                quoted(expected),
                owned(found)
            ),
            ContractError::Missing { role, spec, found } => {
                write!(f, "missing {role} {spec} (found {role}s: {})", owned(found))
            }
            ContractError::Mismatch { role, spec, found } => {
                write!(f, "{role} `{}`: expected {spec}, found {found}", spec.name)
            }
            ContractError::BatchMismatch {
                role,
                name,
                batch,
                other,
            } => write!(
                f,
                "{role} `{name}` has batch {batch} but another tensor has batch {other}"
            ),
        }
    }
}

impl std::error::Error for ContractError {}

/// Checks declared inputs and outputs against `kind`'s contract for embeddings of `shape`.
pub fn check(
    kind: ModelKind,
    shape: EmbeddingShape,
    inputs: &[Outlet],
    outputs: &[Outlet],
) -> Result<Contract, ContractError> {
    let (want_inputs, want_output) = kind.spec(shape);
    let names = |outlets: &[Outlet]| outlets.iter().map(|o| o.name().to_owned()).collect();
    if let Some(extra) = inputs
        .iter()
        .find(|o| !want_inputs.iter().any(|w| w.name == o.name()))
    {
        return Err(ContractError::UnexpectedInput {
            kind,
            name: extra.name().to_owned(),
            expected: want_inputs.iter().map(|w| w.name).collect(),
            found: names(inputs),
        });
    }
    let mut batch = BatchAxis::Dynamic;
    let mut take = |spec: &TensorSpec, outlets: &[Outlet], role: Role| {
        let outlet = outlets
            .iter()
            .find(|o| o.name() == spec.name)
            .ok_or_else(|| ContractError::Missing {
                role,
                spec: spec.clone(),
                found: names(outlets),
            })?;
        let mismatch = |found: String| ContractError::Mismatch {
            role,
            spec: spec.clone(),
            found,
        };
        let found = found_tensor(outlet).map_err(mismatch)?;
        let (first, rest) = found
            .dims
            .split_first()
            .ok_or_else(|| mismatch(found.to_string()))?;
        if rest.len() != spec.dims.len()
            || rest
                .iter()
                .zip(&spec.dims)
                .any(|(f, w)| f.is_some_and(|f| f != *w))
            || *first == Some(0)
        {
            return Err(mismatch(found.to_string()));
        }
        if let Some(n) = *first {
            match batch {
                BatchAxis::Dynamic => batch = BatchAxis::Fixed(n),
                BatchAxis::Fixed(m) if m != n => {
                    return Err(ContractError::BatchMismatch {
                        role,
                        name: spec.name,
                        batch: n,
                        other: m,
                    })
                }
                BatchAxis::Fixed(_) => {}
            }
        }
        Ok(found)
    };
    let found_inputs = want_inputs
        .iter()
        .map(|spec| take(spec, inputs, Role::Input))
        .collect::<Result<Vec<_>, _>>()?;
    let output = take(&want_output, outputs, Role::Output)?;
    Ok(Contract {
        kind,
        inputs: found_inputs,
        output,
        extra_outputs: outputs
            .iter()
            .filter(|o| o.name() != want_output.name)
            .map(|o| o.name().to_owned())
            .collect(),
        batch,
    })
}
