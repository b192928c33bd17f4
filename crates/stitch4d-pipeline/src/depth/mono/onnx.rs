//! The ONNX runtime of the monocular provider: tract-onnx loads the model, checks the
//! input/output contract of the module docs and runs one face. Behind the `onnx`
//! feature (tract is about a third of a clean build's compile time and only this
//! provider needs it); without it, [`Model::load`] says how to build with it.

use super::MonoError;
use std::path::Path;

/// Why a run failed: the runtime, or an output that breaks the contract (never made in a
/// build without the runtime).
#[cfg_attr(not(feature = "onnx"), allow(dead_code))]
pub(super) enum Failure {
    Run(String),
    Output(String),
}

#[cfg(feature = "onnx")]
pub(super) use with_tract::Model;
#[cfg(not(feature = "onnx"))]
pub(super) use without_tract::Model;

#[cfg(feature = "onnx")]
mod with_tract {
    use super::super::output_rank;
    use super::*;
    use std::sync::Arc;
    use tract_onnx::prelude::{
        tvec, Datum, DatumType, Framework, InferenceFact, InferenceModelExt, IntoRunnable, TDim,
        Tensor, TypedRunnableModel,
    };
    use tract_onnx::tract_hir::infer::{Factoid, GenericFactoid};
    use tract_onnx::tract_hir::internal::DimLike;

    /// A loaded, optimised model with a fixed input size.
    pub(in super::super) struct Model {
        plan: Arc<TypedRunnableModel>,
    }

    fn tract_reason(e: &tract_onnx::prelude::TractError) -> String {
        format!("{e:#}")
    }

    /// A known dimension of an input fact (`None`: symbolic or unknown).
    fn fixed_dim(d: &GenericFactoid<TDim>) -> Option<usize> {
        d.concretize().and_then(|t| t.to_usize().ok())
    }

    impl Model {
        /// Loads the model at `path`, checks the contract and optimises it for its input
        /// size: the model's own when fixed, else `free_size` square. Returns the model and
        /// its input (H, W).
        pub(in super::super) fn load(
            path: &Path,
            free_size: usize,
        ) -> Result<(Self, (usize, usize)), MonoError> {
            let p = path.display().to_string();
            let input_err = |detail: String| MonoError::Input {
                path: p.clone(),
                detail,
            };
            let output_err = |detail: String| MonoError::Output {
                path: p.clone(),
                detail,
            };
            let load_err = |e: tract_onnx::prelude::TractError| MonoError::Load {
                path: p.clone(),
                reason: tract_reason(&e),
            };
            let model = tract_onnx::onnx().model_for_path(path).map_err(load_err)?;
            if model.inputs.len() != 1 {
                return Err(input_err(format!(
                    "count is {}, expected 1",
                    model.inputs.len()
                )));
            }
            if model.outputs.is_empty() {
                return Err(output_err("missing".into()));
            }
            let fact = model
                .input_fact(0)
                .map_err(|e| input_err(tract_reason(&e)))?
                .clone();
            if let Some(dt) = fact.datum_type.concretize() {
                if dt != f32::datum_type() {
                    return Err(input_err(format!("type is {dt:?}, expected f32")));
                }
            }
            let mut hw = (free_size, free_size);
            if let Some(rank) = fact.shape.rank().concretize() {
                if rank != 4 {
                    return Err(input_err(format!("rank is {rank}, expected 4 (NCHW)")));
                }
                let dims: Vec<Option<usize>> = fact.shape.dims().map(fixed_dim).collect();
                if let Some(b) = dims[0] {
                    if b != 1 {
                        return Err(input_err(format!("batch is fixed to {b}, expected 1")));
                    }
                }
                if let Some(c) = dims[1] {
                    if c != 3 {
                        return Err(input_err(format!("has {c} channels, expected 3 (RGB)")));
                    }
                }
                match (dims[2], dims[3]) {
                    (Some(h), Some(w)) if h > 0 && w > 0 => hw = (h, w),
                    (None, None) => {}
                    (h, w) => {
                        return Err(input_err(format!(
                            "H, W must both be fixed or both free, got {h:?}, {w:?}"
                        )))
                    }
                }
            }
            let typed = model
                .with_input_fact(
                    0,
                    InferenceFact::dt_shape(f32::datum_type(), tvec!(1, 3, hw.0, hw.1)),
                )
                .and_then(|m| m.into_optimized())
                .map_err(load_err)?;
            let out = typed
                .output_fact(0)
                .map_err(|e| output_err(tract_reason(&e)))?;
            if out.datum_type != f32::datum_type() {
                return Err(output_err(format!(
                    "type is {:?}, expected f32",
                    out.datum_type
                )));
            }
            if let Some(shape) = out.shape.as_concrete() {
                output_rank(shape).map_err(output_err)?;
            } else if !matches!(out.shape.rank(), 3 | 4) {
                return Err(output_err(format!(
                    "rank is {}, expected 3 or 4",
                    out.shape.rank()
                )));
            }
            let plan = typed.into_runnable().map_err(load_err)?;
            Ok((Self { plan }, hw))
        }

        /// Runs the model on one normalised NCHW face (`data`: 3 × h × w); returns the
        /// output values and shape.
        pub(in super::super) fn run(
            &self,
            data: &[f32],
            h: usize,
            w: usize,
        ) -> Result<(Vec<f32>, Vec<usize>), Failure> {
            let run = |e: tract_onnx::prelude::TractError| Failure::Run(tract_reason(&e));
            let input = Tensor::from_shape(&[1, 3, h, w], data).map_err(run)?;
            let outputs = self.plan.run(tvec!(input.into())).map_err(run)?;
            let out = outputs
                .first()
                .ok_or_else(|| Failure::Run("no output".into()))?;
            if out.datum_type() != DatumType::F32 {
                return Err(Failure::Output(format!(
                    "type is {:?}, expected f32",
                    out.datum_type()
                )));
            }
            let shape = out.shape().to_vec();
            let view = out.to_plain_array_view::<f32>().map_err(run)?;
            Ok((view.iter().copied().collect(), shape))
        }
    }
}

#[cfg(not(feature = "onnx"))]
mod without_tract {
    use super::*;

    /// No model can be loaded in a build without the `onnx` feature (an empty type: no
    /// value of it exists).
    pub(in super::super) enum Model {}

    impl Model {
        pub(in super::super) fn load(
            path: &Path,
            _free_size: usize,
        ) -> Result<(Self, (usize, usize)), MonoError> {
            Err(MonoError::Load {
                path: path.display().to_string(),
                reason: "this build has no ONNX runtime: build stitch4d with the `onnx` \
                         feature (cargo build --release --features onnx)"
                    .into(),
            })
        }

        pub(in super::super) fn run(
            &self,
            _data: &[f32],
            _h: usize,
            _w: usize,
        ) -> Result<(Vec<f32>, Vec<usize>), Failure> {
            match *self {}
        }
    }

    #[cfg(test)]
    mod tests {
        use super::super::super::{MonoParams, OnnxMonoDepth};

        #[test]
        fn a_build_without_the_runtime_says_how_to_get_one() {
            let f = tempfile::NamedTempFile::new().unwrap();
            let e = OnnxMonoDepth::load(f.path(), MonoParams::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains("--features onnx"), "{e}");
        }
    }
}
