//! Sparse tensors: a shared coordinate set plus a candle feature matrix.

use crate::coords::CoordinateSet;
use crate::eltwise::{AddOp, ReluOp};
use crate::error::{Result, SparseError};
use candle_core::Tensor;
use std::sync::Arc;

/// Features `(N, C)` on a coordinate set of `N` voxels. Cloning is cheap (two `Arc`s).
#[derive(Debug, Clone)]
pub struct SparseTensor {
    coords: Arc<CoordinateSet>,
    feats: Tensor,
}

impl SparseTensor {
    /// A sparse tensor; `feats` must be `(coords.len(), C)`.
    pub fn new(coords: Arc<CoordinateSet>, feats: Tensor) -> Result<Self> {
        match feats.dims() {
            [n, _] if *n == coords.len() => Ok(Self { coords, feats }),
            d => Err(SparseError::Shape {
                op: "SparseTensor::new",
                what: "features",
                got: d.to_vec(),
                expected: format!("({}, C)", coords.len()),
            }),
        }
    }

    /// The coordinate set.
    pub fn coords(&self) -> &Arc<CoordinateSet> {
        &self.coords
    }

    /// The features `(N, C)`.
    pub fn feats(&self) -> &Tensor {
        &self.feats
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there are no voxels.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Channels.
    pub fn channels(&self) -> usize {
        self.feats.dims().get(1).copied().unwrap_or(0)
    }

    /// Accumulated stride of the coordinates.
    pub fn tensor_stride(&self) -> u32 {
        self.coords.tensor_stride()
    }

    /// The same coordinates with other features (`(N, C')`).
    pub fn with_feats(&self, feats: Tensor) -> Result<Self> {
        Self::new(self.coords.clone(), feats)
    }

    /// Element-wise ReLU of the features.
    pub fn relu(&self) -> Result<Self> {
        self.with_feats(self.feats.contiguous()?.apply_op1(ReluOp)?)
    }

    /// `self + other` (residual connection); both must live on the same coordinate set
    /// (the same `Arc`, or sets with identical rows).
    pub fn add(&self, other: &SparseTensor) -> Result<Self> {
        self.add_impl(other, false)
    }

    /// `relu(self + other)` in one op (the end of a residual block).
    pub fn add_relu(&self, other: &SparseTensor) -> Result<Self> {
        self.add_impl(other, true)
    }

    fn add_impl(&self, other: &SparseTensor, relu: bool) -> Result<Self> {
        same_coords("add", self, other)?;
        if self.feats.dims() != other.feats.dims() {
            return Err(SparseError::Shape {
                op: "add",
                what: "right features",
                got: other.feats.dims().to_vec(),
                expected: format!("{:?}", self.feats.dims()),
            });
        }
        let y = self
            .feats
            .contiguous()?
            .apply_op2(&other.feats.contiguous()?, AddOp { relu })?;
        self.with_feats(y)
    }
}

/// Checks that two tensors share their coordinates (same `Arc`, or identical rows and stride).
pub(crate) fn same_coords(op: &'static str, a: &SparseTensor, b: &SparseTensor) -> Result<()> {
    let (ca, cb) = (a.coords(), b.coords());
    if Arc::ptr_eq(ca, cb)
        || (ca.tensor_stride() == cb.tensor_stride()
            && ca.batch_size() == cb.batch_size()
            && ca.coords() == cb.coords())
    {
        Ok(())
    } else {
        Err(SparseError::CoordinateMismatch {
            op,
            left: ca.len(),
            right: cb.len(),
            left_stride: ca.tensor_stride(),
            right_stride: cb.tensor_stride(),
        })
    }
}

/// Element-wise ReLU (free-function form of [`SparseTensor::relu`]).
pub fn relu(x: &SparseTensor) -> Result<SparseTensor> {
    x.relu()
}

/// `a + b` on the same coordinates (free-function form of [`SparseTensor::add`]).
pub fn add(a: &SparseTensor, b: &SparseTensor) -> Result<SparseTensor> {
    a.add(b)
}
