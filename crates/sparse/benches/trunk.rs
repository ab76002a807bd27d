//! The MinkLoc-style trunk of `../shared/peers/scripts/bench_spconv.py` (conv0 5×5×5 1→32;
//! 7 levels of 2×2×2 stride-2 conv + BN + ReLU + a residual block of two 3×3×3 convs, 1×1
//! downsample where channels change; planes 32, 64, 64, 128, 128, 128, 128; top-down head from
//! levels 5–7 to 256 channels; GeM), built from this crate's layers. Shared by the benchmark
//! and the pair-count test.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;
use radarloc_sparse::{
    gem_pool, SparseBatchNorm, SparseConv3d, SparseConvTranspose3d, SparseTensor,
};

/// One conv of a forward pass: name, pairs of its kernel map, channels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvStat {
    pub name: String,
    pub pairs: usize,
    pub cin: usize,
    pub cout: usize,
    pub n_in: usize,
    pub n_out: usize,
}

impl ConvStat {
    pub fn flops(&self) -> u64 {
        2 * (self.pairs * self.cin * self.cout) as u64
    }
}

struct Conv {
    name: String,
    conv: SparseConv3d,
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
}

impl Conv {
    fn new(
        name: &str,
        cin: usize,
        cout: usize,
        k: usize,
        s: usize,
        vb: &VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            name: name.to_string(),
            conv: SparseConv3d::new(cin, cout, k, s, false, vb.pp(name))?,
            cin,
            cout,
            k,
            s,
        })
    }
    fn forward(
        &self,
        x: &SparseTensor,
        stats: &mut Option<&mut Vec<ConvStat>>,
    ) -> Result<SparseTensor> {
        let y = self.conv.forward(x)?;
        self.record(x, &y, stats)?;
        Ok(y)
    }
    /// The conv followed by `bn` (and ReLU): one fused node, or (`fused = false`) the conv
    /// node then the batch-norm node.
    fn forward_bn(
        &self,
        x: &SparseTensor,
        bn: &SparseBatchNorm,
        (train, relu, fused): (bool, bool, bool),
        stats: &mut Option<&mut Vec<ConvStat>>,
    ) -> Result<SparseTensor> {
        if !fused {
            let z = self.forward(x, stats)?;
            return Ok(if relu {
                bn.forward_relu_t(&z, train)?
            } else {
                bn.forward_t(&z, train)?
            });
        }
        let y = if relu {
            self.conv.forward_bn_relu_t(x, bn, train)?
        } else {
            self.conv.forward_bn_t(x, bn, train)?
        };
        self.record(x, &y, stats)?;
        Ok(y)
    }
    fn record(
        &self,
        x: &SparseTensor,
        y: &SparseTensor,
        stats: &mut Option<&mut Vec<ConvStat>>,
    ) -> Result<()> {
        if let Some(st) = stats.as_deref_mut() {
            let map = x.coords().kernel_map(y.coords(), self.k, self.s)?;
            st.push(ConvStat {
                name: self.name.clone(),
                pairs: map.pairs(),
                cin: self.cin,
                cout: self.cout,
                n_in: x.len(),
                n_out: y.len(),
            });
        }
        Ok(())
    }
}

struct Block {
    conv1: Conv,
    bn1: SparseBatchNorm,
    conv2: Conv,
    bn2: SparseBatchNorm,
    down: Option<(Conv, SparseBatchNorm)>,
}

pub struct Trunk {
    conv0: Conv,
    bn0: SparseBatchNorm,
    convs: Vec<(Conv, SparseBatchNorm, Block)>,
    conv1x1: Vec<Conv>,
    tconvs: Vec<SparseConvTranspose3d>,
    tstats: Vec<(String, usize)>,
    p: Tensor,
    fused: bool,
}

const PLANES: [usize; 7] = [32, 64, 64, 128, 128, 128, 128];
const LATERAL: usize = 256;
const TOP_DOWN: usize = 2;

impl Trunk {
    pub fn new(vb: &VarBuilder) -> Result<Self> {
        let conv0 = Conv::new("conv0", 1, PLANES[0], 5, 1, vb)?;
        let bn0 = SparseBatchNorm::new(PLANES[0], vb.pp("bn0"))?;
        let mut convs = Vec::new();
        let mut inpl = PLANES[0];
        for (l, &p) in PLANES.iter().enumerate() {
            let c = Conv::new(&format!("convs.{l}"), inpl, inpl, 2, 2, vb)?;
            let b = SparseBatchNorm::new(inpl, vb.pp(format!("bns.{l}")))?;
            let pre = format!("blocks.{l}");
            let blk = Block {
                conv1: Conv::new(&format!("{pre}.conv1"), inpl, p, 3, 1, vb)?,
                bn1: SparseBatchNorm::new(p, vb.pp(format!("{pre}.bn1")))?,
                conv2: Conv::new(&format!("{pre}.conv2"), p, p, 3, 1, vb)?,
                bn2: SparseBatchNorm::new(p, vb.pp(format!("{pre}.bn2")))?,
                down: if inpl != p {
                    Some((
                        Conv::new(&format!("{pre}.down"), inpl, p, 1, 1, vb)?,
                        SparseBatchNorm::new(p, vb.pp(format!("{pre}.down_bn")))?,
                    ))
                } else {
                    None
                },
            };
            convs.push((c, b, blk));
            inpl = p;
        }
        let l = PLANES.len();
        let conv1x1 = (0..=TOP_DOWN)
            .map(|i| {
                Conv::new(
                    &format!("conv1x1.{i}"),
                    PLANES[l - 1 - i],
                    LATERAL,
                    1,
                    1,
                    vb,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let tconvs = (0..TOP_DOWN)
            .map(|i| {
                SparseConvTranspose3d::new(
                    LATERAL,
                    LATERAL,
                    2,
                    2,
                    false,
                    vb.pp(format!("tconvs.{i}")),
                )
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let tstats = (0..TOP_DOWN)
            .map(|i| (format!("tconvs.{i}"), LATERAL))
            .collect();
        let p = vb.get_with_hints(1, "pool.p", candle_nn::Init::Const(3.0))?;
        Ok(Self {
            conv0,
            bn0,
            convs,
            conv1x1,
            tconvs,
            tstats,
            p,
            fused: true,
        })
    }

    /// Conv + batch norm as fused nodes (the default) or as two nodes each (for comparison).
    #[allow(dead_code)]
    pub fn set_fused(&mut self, fused: bool) {
        self.fused = fused;
    }

    /// Descriptor `(B, 256)`; `stats` collects every conv's pair count.
    pub fn forward(
        &self,
        x: &SparseTensor,
        train: bool,
        mut stats: Option<&mut Vec<ConvStat>>,
    ) -> Result<Tensor> {
        let st = &mut stats;
        // every conv + batch norm (+ ReLU) pair is one fused autograd node
        let (r, nr) = ((train, true, self.fused), (train, false, self.fused));
        let mut x = self.conv0.forward_bn(x, &self.bn0, r, st)?;
        let l = PLANES.len();
        let mut fmaps = Vec::new();
        for (ndx, (conv, bn, blk)) in self.convs.iter().enumerate() {
            x = conv.forward_bn(&x, bn, r, st)?;
            let out = blk.conv1.forward_bn(&x, &blk.bn1, r, st)?;
            let out = blk.conv2.forward_bn(&out, &blk.bn2, nr, st)?;
            let idt = match &blk.down {
                Some((c, b)) => c.forward_bn(&x, b, nr, st)?,
                None => x.clone(),
            };
            x = out.add_relu(&idt)?;
            if l - 1 - TOP_DOWN <= ndx && ndx < l - 1 {
                fmaps.push(x.clone());
            }
        }
        let mut x = self.conv1x1[0].forward(&x, st)?;
        for (ndx, tc) in self.tconvs.iter().enumerate() {
            let target = &fmaps[fmaps.len() - 1 - ndx];
            let up = tc.forward(&x, target.coords())?;
            if let Some(s) = st.as_deref_mut() {
                let map = target.coords().kernel_map(x.coords(), 2, 2)?;
                s.push(ConvStat {
                    name: self.tstats[ndx].0.clone(),
                    pairs: map.pairs(),
                    cin: self.tstats[ndx].1,
                    cout: LATERAL,
                    n_in: x.len(),
                    n_out: up.len(),
                });
            }
            let lat = self.conv1x1[ndx + 1].forward(target, st)?;
            x = up.add(&lat)?;
        }
        Ok(gem_pool(&x, &self.p, 1e-6)?)
    }
}
