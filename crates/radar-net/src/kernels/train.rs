//! Train-mode residual stages as single autograd nodes: a chain of units (a
//! convolution + BatchNorm + ReLU stem, or a BasicBlock with its 1 × 1 downsample branch)
//! runs forward and backward inside one candle custom op.
//!
//! Inside the node every intermediate (convolution outputs, ReLU outputs, their
//! gradients) lives in per-thread scratch buffers: candle's per-node gradient bookkeeping
//! (a zero-filled tensor plus an add for every input of every op) and the separate passes
//! of the BatchNorm backward over memory are gone, and the two input gradients of a block
//! (main branch, downsample branch) are summed in place. The parameters of the chain come
//! in as one flat tensor (`[w, gamma, beta]` per convolution, in unit order) so that the
//! op has two operands; its gradient comes back in the same layout.
//!
//! The batch statistics of every BatchNorm (mean, biased variance) are published through
//! [`ChainStats`] after the forward, for the caller's running-statistics update.

use super::bn::{bwd_sums, channel_stats, BwdCoef};
use super::conv::{slice, CylConvGeom, Elem, Epilogue};
use super::scratch::{for_chunks_mut, Scratch};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use std::sync::{Arc, Mutex};

/// One cylindrical convolution of a unit (`pad = k / 2`), followed by a BatchNorm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input channels.
    pub ci: usize,
    /// Output channels.
    pub co: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
}

impl ConvSpec {
    fn geom(&self, dims: [usize; 4]) -> Result<CylConvGeom> {
        CylConvGeom::new(
            &dims,
            &[self.co, self.ci, self.k, self.k],
            self.stride,
            self.k / 2,
        )
    }
    /// Elements of `[w, gamma, beta]` in the parameter pack.
    fn pack_len(&self) -> usize {
        self.co * self.ci * self.k * self.k + 2 * self.co
    }
}

/// A unit of a chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// `relu(bn(conv(x)))`.
    Stem(ConvSpec),
    /// `relu(bn2(conv2(relu(bn1(conv1(x))))) + bn_ds(conv_ds(x)))`.
    Block {
        /// First 3 × 3 convolution (strided).
        conv1: ConvSpec,
        /// Second 3 × 3 convolution.
        conv2: ConvSpec,
        /// 1 × 1 downsample convolution (strided).
        ds: ConvSpec,
    },
}

impl Unit {
    fn convs(&self) -> Vec<ConvSpec> {
        match *self {
            Unit::Stem(c) => vec![c],
            Unit::Block { conv1, conv2, ds } => vec![conv1, conv2, ds],
        }
    }
}

/// Elements of the parameter pack of `units`.
pub fn pack_len(units: &[Unit]) -> usize {
    units
        .iter()
        .flat_map(|u| u.convs())
        .map(|c| c.pack_len())
        .sum()
}

/// Batch statistics of one BatchNorm of a chain.
#[derive(Debug, Clone, PartialEq)]
pub struct BnStats {
    /// Batch mean per channel.
    pub mean: Vec<f64>,
    /// Biased batch variance per channel.
    pub var: Vec<f64>,
    /// Values per channel (`B · H · W`).
    pub n: usize,
}

/// Batch statistics of every BatchNorm of a chain after its forward, in unit order (a
/// block: bn1, bn2, bn_ds).
#[derive(Debug, Clone, Default)]
pub struct ChainStats(Arc<Mutex<Vec<BnStats>>>);

impl ChainStats {
    /// The statistics of the last forward (empty before one).
    pub fn get(&self) -> Vec<BnStats> {
        self.0.lock().map(|v| v.clone()).unwrap_or_default()
    }
}

/// One convolution's parameters, as views into the pack.
struct ConvParams<'a, T> {
    w: &'a [T],
    gamma: &'a [T],
    beta: &'a [T],
}

/// Splits the pack into per-convolution views (in the order of [`Unit::convs`]).
fn split_pack<'a, T>(units: &[Unit], pack: &'a [T]) -> Result<Vec<ConvParams<'a, T>>> {
    if pack.len() != pack_len(units) {
        bail!(
            "train-chain: parameter pack has {} elements, the units need {}",
            pack.len(),
            pack_len(units)
        )
    }
    let mut rest = pack;
    let mut out = Vec::new();
    for c in units.iter().flat_map(|u| u.convs()) {
        let (w, r) = rest.split_at(c.co * c.ci * c.k * c.k);
        let (gamma, r) = r.split_at(c.co);
        let (beta, r) = r.split_at(c.co);
        rest = r;
        out.push(ConvParams { w, gamma, beta });
    }
    Ok(out)
}

/// What the backward of one convolution + BatchNorm needs.
struct ConvSaved<T: Elem> {
    g: CylConvGeom,
    /// The convolution output (BatchNorm input).
    z: Scratch<T>,
    mean: Vec<f64>,
    invstd: Vec<f64>,
}

impl<T: Elem> ConvSaved<T> {
    /// `scale, shift` of `gamma · (z − mean) · invstd + beta` per channel.
    fn affine(&self, p: &ConvParams<'_, T>) -> (Vec<T>, Vec<T>) {
        let sc: Vec<f64> = (0..self.g.co)
            .map(|c| p.gamma[c].to_f64() * self.invstd[c])
            .collect();
        let sh = (0..self.g.co)
            .map(|c| T::from_f64(p.beta[c].to_f64() - self.mean[c] * sc[c]))
            .collect();
        (sc.into_iter().map(T::from_f64).collect(), sh)
    }
}

/// Convolution of `x` (dims `dims`) and the batch statistics of its output.
fn conv_stats<T: Elem>(
    spec: &ConvSpec,
    dims: [usize; 4],
    x: &[T],
    w: &[T],
    eps: f64,
    stats: &mut Vec<BnStats>,
) -> Result<ConvSaved<T>> {
    let g = spec.geom(dims)?;
    let npix = g.npix();
    let mut z = Scratch::take(g.b * g.co * npix);
    T::conv_fwd_into(&g, x, w, &mut z, &Epilogue::none());
    let (mean, var) = channel_stats(&z, g.co, npix, (g.b * npix) as f64);
    let invstd = var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
    stats.push(BnStats {
        mean: mean.clone(),
        var,
        n: g.b * npix,
    });
    Ok(ConvSaved { g, z, mean, invstd })
}

#[allow(clippy::large_enum_variant)] // a handful per forward, never moved in a loop
enum UnitSaved<T: Elem> {
    Stem(ConvSaved<T>),
    Block {
        c1: ConvSaved<T>,
        /// `relu(bn1(conv1(x)))`, the input of conv2.
        a1: Scratch<T>,
        c2: ConvSaved<T>,
        ds: ConvSaved<T>,
    },
}

struct Saved<T: Elem> {
    units: Vec<UnitSaved<T>>,
    /// Outputs of all units but the last (the inputs of units 1..).
    outs: Vec<Scratch<T>>,
}

/// Output dims of a unit for input dims `dims`.
fn out_dims(u: &Unit, dims: [usize; 4]) -> Result<[usize; 4]> {
    let c = match *u {
        Unit::Stem(c) => c,
        Unit::Block { conv1, .. } => conv1,
    };
    let g = c.geom(dims)?;
    Ok([g.b, g.co, g.ho, g.wo])
}

/// Forward of one unit of the chain into `out`.
fn unit_fwd<T: Elem>(
    u: &Unit,
    dims: [usize; 4],
    x: &[T],
    params: &[ConvParams<'_, T>],
    eps: f64,
    stats: &mut Vec<BnStats>,
    out: &mut [T],
) -> Result<UnitSaved<T>> {
    let zero = T::from_f64(0.0);
    match (u, params) {
        (Unit::Stem(c), [p]) => {
            let s = conv_stats(c, dims, x, p.w, eps, stats)?;
            let (sc, sh) = s.affine(p);
            let npix = s.g.npix();
            let z: &[T] = &s.z;
            for_chunks_mut(out, npix, |i, o| {
                let ch = i % s.g.co;
                let (a, b) = (sc[ch], sh[ch]);
                for (o, &v) in o.iter_mut().zip(&z[i * npix..(i + 1) * npix]) {
                    let t = v * a + b;
                    *o = if t > zero { t } else { zero };
                }
            });
            Ok(UnitSaved::Stem(s))
        }
        (Unit::Block { conv1, conv2, ds }, [p1, p2, pd]) => {
            let sd = conv_stats(ds, dims, x, pd.w, eps, stats)?;
            let s1 = conv_stats(conv1, dims, x, p1.w, eps, stats)?;
            let (sc1, sh1) = s1.affine(p1);
            let g1 = s1.g;
            let npix = g1.npix();
            let mut a1 = Scratch::take(g1.b * g1.co * npix);
            {
                let z1: &[T] = &s1.z;
                for_chunks_mut(&mut a1, npix, |i, o| {
                    let ch = i % g1.co;
                    let (a, b) = (sc1[ch], sh1[ch]);
                    for (o, &v) in o.iter_mut().zip(&z1[i * npix..(i + 1) * npix]) {
                        let t = v * a + b;
                        *o = if t > zero { t } else { zero };
                    }
                });
            }
            let s2 = conv_stats(conv2, [g1.b, g1.co, g1.ho, g1.wo], &a1, p2.w, eps, stats)?;
            if s2.g.npix() != npix || sd.g.npix() != npix || s2.g.co != sd.g.co {
                bail!(
                    "train-chain: block branches do not line up ({:?} vs {:?})",
                    s2.g,
                    sd.g
                )
            }
            // statistics in the documented order bn1, bn2, bn_ds (computed ds, 1, 2)
            let k = stats.len();
            stats[k - 3..].rotate_left(1);
            let (sc2, sh2) = s2.affine(p2);
            let (scd, shd) = sd.affine(pd);
            let co = s2.g.co;
            {
                let (z2, zd): (&[T], &[T]) = (&s2.z, &sd.z);
                for_chunks_mut(out, npix, |i, o| {
                    let ch = i % co;
                    let (a, b, c, d) = (sc2[ch], sh2[ch], scd[ch], shd[ch]);
                    let r = i * npix..(i + 1) * npix;
                    for (o, (&u, &v)) in o.iter_mut().zip(z2[r.clone()].iter().zip(&zd[r])) {
                        let t = u * a + b + (v * c + d);
                        *o = if t > zero { t } else { zero };
                    }
                });
            }
            Ok(UnitSaved::Block {
                c1: s1,
                a1,
                c2: s2,
                ds: sd,
            })
        }
        _ => bail!(
            "train-chain: unit {u:?} got {} parameter sets",
            params.len()
        ),
    }
}

/// BatchNorm backward of `s` (output `y`, ReLU mask `y > 0` when `relu`) for the output
/// gradient `dy`: writes `dz` into `dz` and the `gamma`/`beta` gradients into `dgb`
/// (`[dgamma, dbeta]`).
#[allow(clippy::too_many_arguments)]
fn bn_bwd<T: Elem>(
    s: &ConvSaved<T>,
    p: &ConvParams<'_, T>,
    y: &[T],
    dy: &[T],
    relu: bool,
    dz: Option<&mut [T]>,
    in_place: Option<&mut [T]>,
    dgb: &mut [T],
) {
    let (co, npix) = (s.g.co, s.g.npix());
    let (s0, s1) = match &in_place {
        Some(d) => bwd_sums(&s.z, y, d, &s.mean, &s.invstd, relu, co, npix),
        None => bwd_sums(&s.z, y, dy, &s.mean, &s.invstd, relu, co, npix),
    };
    let gamma: Vec<f64> = p.gamma.iter().map(|v| v.to_f64()).collect();
    let coef = BwdCoef {
        mean: &s.mean,
        invstd: &s.invstd,
        gamma: &gamma,
        sum_dy: &s0,
        sum_dy_xhat: &s1,
        n: (s.g.b * npix) as f64,
        batch_stats: true,
        relu,
    };
    if let Some(d) = in_place {
        coef.input_in_place(&s.z, y, d, co, npix);
    } else if let Some(dz) = dz {
        coef.input(&s.z, y, dy, co, npix, dz);
    }
    for c in 0..co {
        dgb[c] = T::from_f64(s1[c]);
        dgb[co + c] = T::from_f64(s0[c]);
    }
}

/// The chain op: `(x, pack) -> output of the last unit`.
pub(crate) struct TrainChain<T: Elem> {
    units: Vec<Unit>,
    eps: f64,
    saved: Mutex<Option<Saved<T>>>,
    stats: ChainStats,
}

impl<T: Elem> TrainChain<T> {
    fn forward(&self, dims: [usize; 4], x: &[T], pack: &[T]) -> Result<(Vec<T>, [usize; 4])> {
        let params = split_pack(&self.units, pack)?;
        let mut stats = Vec::new();
        let mut units = Vec::with_capacity(self.units.len());
        let mut outs: Vec<Scratch<T>> = Vec::new();
        let mut at = 0;
        let mut d = dims;
        let mut last = Vec::new();
        for (i, u) in self.units.iter().enumerate() {
            let n = u.convs().len();
            let p = &params[at..at + n];
            at += n;
            let od = out_dims(u, d)?;
            let len = od.iter().product();
            let input: &[T] = if i == 0 { x } else { &outs[i - 1] };
            if i + 1 == self.units.len() {
                last = vec![T::from_f64(0.0); len];
                units.push(unit_fwd(u, d, input, p, self.eps, &mut stats, &mut last)?);
            } else {
                let mut o = Scratch::take(len);
                units.push(unit_fwd(u, d, input, p, self.eps, &mut stats, &mut o)?);
                outs.push(o);
            }
            d = od;
        }
        if let Ok(mut s) = self.stats.0.lock() {
            *s = stats;
        }
        if let Ok(mut s) = self.saved.lock() {
            *s = Some(Saved { units, outs });
        }
        Ok((last, d))
    }

    /// Gradients `(dx if want_dx, dpack)`.
    fn backward(
        &self,
        x: &[T],
        pack: &[T],
        res: &[T],
        grad: &[T],
        want_dx: bool,
    ) -> Result<(Option<Vec<T>>, Vec<T>)> {
        let guard = match self.saved.lock() {
            Ok(g) => g,
            Err(_) => bail!("train-chain: saved state poisoned by an earlier panic"),
        };
        let Some(saved) = guard.as_ref() else {
            bail!("train-chain: backward before forward")
        };
        let params = split_pack(&self.units, pack)?;
        let mut dpack = vec![T::from_f64(0.0); pack.len()];
        // offsets of each conv's [w, gamma, beta] in the pack
        let mut offs = Vec::new();
        let mut o = 0;
        for c in self.units.iter().flat_map(|u| u.convs()) {
            offs.push((o, c.co * c.ci * c.k * c.k));
            o += c.pack_len();
        }
        let nu = self.units.len();
        // the gradient of the current unit's output: candle's `grad` for the last unit
        let mut dy_own: Option<Scratch<T>> = None;
        let mut pi = params.len();
        for i in (0..nu).rev() {
            let input: &[T] = if i == 0 { x } else { &saved.outs[i - 1] };
            let y: &[T] = if i + 1 == nu { res } else { &saved.outs[i] };
            let need_dx = i > 0 || want_dx;
            let n = self.units[i].convs().len();
            pi -= n;
            let p = &params[pi..pi + n];
            let off = &offs[pi..pi + n];
            let dy_ref: &[T] = match &dy_own {
                Some(d) => d,
                None => grad,
            };
            let mut dx: Option<Scratch<T>> = None;
            match (&saved.units[i], p) {
                (UnitSaved::Stem(s), [p0]) => {
                    let (wo, wl) = off[0];
                    let mut dz = Scratch::take(dy_ref.len());
                    let gb = &mut dpack[wo + wl..wo + wl + 2 * s.g.co];
                    bn_bwd(s, p0, y, dy_ref, true, Some(&mut dz), None, gb);
                    let dw = T::conv_bwd_weight(&s.g, input, &dz);
                    dpack[wo..wo + wl].copy_from_slice(&dw);
                    if need_dx {
                        let mut d = Scratch::take(input.len());
                        T::conv_bwd_input_into(&s.g, &dz, p0.w, &mut d, false);
                        dx = Some(d);
                    }
                }
                (UnitSaved::Block { c1, a1, c2, ds }, [p1, p2, pd]) => {
                    // output: relu(bn2(z2) + bnd(zd)); both BatchNorms see dy masked by y > 0
                    let (o1, o2, od) = (off[0], off[1], off[2]);
                    let mut dzd = Scratch::take(dy_ref.len());
                    let mut dz2 = Scratch::take(dy_ref.len());
                    bn_bwd(
                        ds,
                        pd,
                        y,
                        dy_ref,
                        true,
                        Some(&mut dzd),
                        None,
                        &mut dpack[od.0 + od.1..od.0 + od.1 + 2 * ds.g.co],
                    );
                    bn_bwd(
                        c2,
                        p2,
                        y,
                        dy_ref,
                        true,
                        Some(&mut dz2),
                        None,
                        &mut dpack[o2.0 + o2.1..o2.0 + o2.1 + 2 * c2.g.co],
                    );
                    let dw2 = T::conv_bwd_weight(&c2.g, a1, &dz2);
                    dpack[o2.0..o2.0 + o2.1].copy_from_slice(&dw2);
                    let mut da1 = Scratch::take(a1.len());
                    T::conv_bwd_input_into(&c2.g, &dz2, p2.w, &mut da1, false);
                    drop(dz2);
                    // relu(bn1(z1)) = a1: mask a1 > 0, dz1 over da1 in place
                    bn_bwd(
                        c1,
                        p1,
                        a1,
                        &[],
                        true,
                        None,
                        Some(&mut da1),
                        &mut dpack[o1.0 + o1.1..o1.0 + o1.1 + 2 * c1.g.co],
                    );
                    let dz1 = da1;
                    let dw1 = T::conv_bwd_weight(&c1.g, input, &dz1);
                    dpack[o1.0..o1.0 + o1.1].copy_from_slice(&dw1);
                    let dwd = T::conv_bwd_weight(&ds.g, input, &dzd);
                    dpack[od.0..od.0 + od.1].copy_from_slice(&dwd);
                    if need_dx {
                        let mut d = Scratch::take(input.len());
                        T::conv_bwd_input_pair_into(&c1.g, &dz1, p1.w, &ds.g, &dzd, pd.w, &mut d);
                        dx = Some(d);
                    }
                }
                _ => bail!("train-chain: saved state does not match the units"),
            }
            dy_own = dx;
        }
        let dx = if want_dx {
            dy_own.map(|d| d.to_vec())
        } else {
            None
        };
        Ok((dx, dpack))
    }
}

impl<T: Elem> CustomOp2 for TrainChain<T> {
    fn name(&self) -> &'static str {
        "train-chain"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let &[b, c, h, w] = l1.dims() else {
            bail!(
                "train-chain: expected a (B, C, H, W) input, got {:?}",
                l1.dims()
            )
        };
        if s1.dtype() != T::DTYPE || s2.dtype() != T::DTYPE {
            bail!(
                "train-chain: built for {:?}, got {:?} and {:?}",
                T::DTYPE,
                s1.dtype(),
                s2.dtype()
            )
        }
        let n = self.name();
        let x = slice::<T>(s1, l1, n)?;
        let pack = slice::<T>(s2, l2, n)?;
        let (y, d) = self.forward([b, c, h, w], x, pack)?;
        Ok((T::to_cpu_storage_owned(y), Shape::from(&d)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        pack: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let n = self.name();
        let (xs, xl) = x.storage_and_layout();
        let (ps, pl) = pack.storage_and_layout();
        let (rs, rl) = res.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (
            candle_core::Storage::Cpu(xs),
            candle_core::Storage::Cpu(ps),
            candle_core::Storage::Cpu(rs),
            candle_core::Storage::Cpu(gs),
        ) = (&*xs, &*ps, &*rs, &*gs)
        else {
            bail!("{n}: CPU tensors only")
        };
        let (dx, dp) = self.backward(
            slice::<T>(xs, xl, n)?,
            slice::<T>(ps, pl, n)?,
            slice::<T>(rs, rl, n)?,
            slice::<T>(gs, gl, n)?,
            x.track_op(),
        )?;
        let dev = x.device();
        let dx = match dx {
            Some(v) => Some(Tensor::from_vec(v, x.dims(), dev)?),
            None => None,
        };
        let dp = pack
            .track_op()
            .then(|| Tensor::from_vec(dp, pack.dims(), dev))
            .transpose()?;
        Ok((dx, dp))
    }
}

/// Runs `units` on `x (B, C, H, W)` in train mode as one autograd node; `pack` holds the
/// parameters (`[w.flatten(), gamma, beta]` per convolution, see [`pack_len`]). Returns
/// the output and the batch statistics of every BatchNorm (in unit order; a block: bn1,
/// bn2, bn_ds). f32/f64 CPU tensors.
pub fn train_chain(
    x: &Tensor,
    pack: &Tensor,
    units: &[Unit],
    eps: f64,
) -> Result<(Tensor, Vec<BnStats>)> {
    let stats = ChainStats::default();
    let x = x.contiguous()?;
    let pack = pack.contiguous()?;
    let y = match x.dtype() {
        candle_core::DType::F32 => x.apply_op2(
            &pack,
            TrainChain::<f32> {
                units: units.to_vec(),
                eps,
                saved: Mutex::new(None),
                stats: stats.clone(),
            },
        )?,
        candle_core::DType::F64 => x.apply_op2(
            &pack,
            TrainChain::<f64> {
                units: units.to_vec(),
                eps,
                saved: Mutex::new(None),
                stats: stats.clone(),
            },
        )?,
        d => bail!("train_chain: only f32 and f64 are supported, got {d:?}"),
    };
    Ok((y, stats.get()))
}
