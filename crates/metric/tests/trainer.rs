//! The generic trainer on a tiny encoder: learning happens, validation runs, checkpoints
//! round-trip, and an interrupted + resumed run is bit-identical to an uninterrupted one.

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{linear, Linear, VarBuilder, VarMap};
use radarloc_metric::{
    train, BatchSamplerConfig, BatchSource, BoxError, Checkpoint, CheckpointSink, Encoder,
    EpochRecord, MetricError, PlaceTuples, TrainSet, TrainerConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Tiny {
    varmap: VarMap,
    layer: Linear,
}

impl Tiny {
    /// Weights drawn from a seeded RNG (candle's VarMap initialisation is not seeded).
    fn new(seed: u64) -> Self {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let layer = linear(8, 4, vb.pp("fc")).unwrap();
        let t = Self { varmap, layer };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (_, v) in t.variables() {
            let vals: Vec<f32> = (0..v.elem_count())
                .map(|_| rng.random_range(-0.35..0.35))
                .collect();
            v.set(&Tensor::from_vec(vals, v.dims(), &Device::Cpu).unwrap())
                .unwrap();
        }
        t
    }
}

impl Encoder for Tiny {
    type Batch = Tensor;
    fn embed(&self, batch: &Tensor, _train: bool) -> radarloc_metric::Result<Tensor> {
        Ok(self.layer.forward(batch)?)
    }
    fn variables(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().unwrap();
        let mut v: Vec<_> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

/// Readings along a closed loop of 200 m, every 2 m; features = noisy functions of position.
struct Line {
    x: Vec<f64>,
}

impl Line {
    fn new(n: usize) -> Self {
        Self {
            x: (0..n).map(|i| i as f64 * 2.0).collect(),
        }
    }
    fn tuples(&self) -> PlaceTuples {
        let n = self.x.len();
        let mut pos = vec![Vec::new(); n];
        let mut nn = vec![Vec::new(); n];
        for i in 0..n {
            for j in 0..n {
                let d = (self.x[i] - self.x[j]).abs();
                if i != j && d <= 5.0 {
                    pos[i].push(j as u32);
                }
                if d <= 20.0 {
                    nn[i].push(j as u32);
                }
            }
        }
        PlaceTuples::new(pos, nn).unwrap()
    }
}

impl BatchSource for Line {
    type Batch = Tensor;
    fn load(&self, indices: &[usize], seed: Option<u64>) -> Result<Tensor, BoxError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.unwrap_or(0));
        let mut v = Vec::with_capacity(indices.len() * 8);
        for &i in indices {
            let x = *self.x.get(i).ok_or("index out of range")?;
            for k in 0..8 {
                let f = (x / (7.0 + 5.0 * k as f64) + k as f64).sin() as f32;
                let noise = if seed.is_some() {
                    rng.random_range(-0.05..0.05)
                } else {
                    0.0
                };
                v.push(f + noise);
            }
        }
        Ok(Tensor::from_vec(v, (indices.len(), 8), &Device::Cpu)?)
    }
}

#[derive(Default)]
struct Memory {
    records: Vec<EpochRecord>,
    last: Option<Vec<u8>>,
    crash_after: Option<usize>,
}

impl CheckpointSink for Memory {
    fn epoch_end(&mut self, record: &EpochRecord, ck: &Checkpoint) -> Result<(), BoxError> {
        self.records.push(record.clone());
        self.last = Some(ck.to_bytes()?);
        if self.crash_after == Some(record.epoch) {
            return Err("simulated crash".into());
        }
        Ok(())
    }
}

fn config(epochs: usize) -> TrainerConfig {
    TrainerConfig {
        epochs,
        seed: 9,
        sampler: BatchSamplerConfig {
            batch_size: 8,
            batch_size_limit: 16,
            ..BatchSamplerConfig::default()
        },
        val_batch_size: 8,
        val_max_batches: 3,
        progress: false,
        ..TrainerConfig::default()
    }
}

fn weights(enc: &Tiny) -> Vec<Vec<f32>> {
    enc.variables()
        .iter()
        .map(|(_, v)| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect()
}

#[test]
fn trains_validates_and_resumes_bit_identically() {
    let data = Line::new(100);
    let tuples = data.tuples();
    let set = TrainSet {
        source: &data,
        tuples: &tuples,
    };

    let a = Tiny::new(1);
    let b = Tiny::new(1);
    let initial = weights(&a);

    // Uninterrupted, 3 epochs.
    let mut sink_a = Memory::default();
    let out = train(&a, set, Some(set), &config(3), &mut sink_a, None).unwrap();
    assert_eq!(out.records.len(), 3);
    assert_eq!(sink_a.records.len(), 3);
    for r in &out.records {
        assert!(r.train.batches > 0 && r.train.triplets > 0 && r.train.loss.is_finite());
        let v = r.val.expect("validation phase");
        assert_eq!(v.batches, 3);
        assert!(v.loss.is_finite());
    }
    assert_ne!(weights(&a), initial, "training changed nothing");

    // Killed after epoch 1 (index 0)...
    let mut sink_b = Memory {
        crash_after: Some(0),
        ..Memory::default()
    };
    let err = train(&b, set, Some(set), &config(3), &mut sink_b, None).unwrap_err();
    assert!(matches!(err, MetricError::Sink { epoch: 0, .. }), "{err}");
    assert!(err.to_string().contains("simulated crash"));
    let bytes = sink_b.last.take().unwrap();
    // ...resumed in a fresh process: new encoder with other random weights.
    let c = Tiny::new(2);
    assert_ne!(weights(&c), weights(&a));
    let ck = Checkpoint::from_bytes(&bytes).unwrap();
    assert_eq!(ck.epochs_done, 1);
    let mut sink_c = Memory::default();
    let out_c = train(&c, set, Some(set), &config(3), &mut sink_c, Some(&ck)).unwrap();
    assert_eq!(out_c.first_epoch, 1);
    assert_eq!(out_c.records.len(), 2);
    assert_eq!(
        weights(&c),
        weights(&a),
        "resumed weights differ from the uninterrupted run"
    );
    // The records of the resumed epochs equal the uninterrupted ones (timings aside).
    for (r, s) in out_c.records.iter().zip(&out.records[1..]) {
        assert_eq!(r.epoch, s.epoch);
        assert_eq!(r.train.loss, s.train.loss);
        assert_eq!(r.train.active_triplets, s.train.active_triplets);
        assert_eq!(r.batch_size, s.batch_size);
    }
    // The final checkpoints are identical too.
    assert_eq!(
        Checkpoint::from_bytes(&sink_c.last.unwrap()).unwrap(),
        Checkpoint::from_bytes(&sink_a.last.unwrap()).unwrap()
    );
}

#[test]
fn learning_reduces_the_loss() {
    let data = Line::new(100);
    let tuples = data.tuples();
    let set = TrainSet {
        source: &data,
        tuples: &tuples,
    };
    let enc = Tiny::new(3);
    let mut cfg = config(20);
    cfg.sampler.batch_size_limit = 8;
    cfg.optimizer.lr = 3e-3;
    let mut sink = Memory::default();
    let out = train(&enc, set, Some(set), &cfg, &mut sink, None).unwrap();
    let first = out.records[0].val.unwrap();
    let last = out.records.last().unwrap().val.unwrap();
    for r in &out.records {
        eprintln!(
            "epoch {} train {:.4} active {:.3} val {:.4}",
            r.epoch,
            r.train.loss,
            r.train.active_fraction,
            r.val.unwrap().loss
        );
    }
    assert!(
        first.loss > 0.05 && last.loss < 0.25 * first.loss,
        "validation loss {} → {}",
        first.loss,
        last.loss
    );
}

#[test]
fn checkpoint_bytes_round_trip_and_reject_garbage() {
    let data = Line::new(40);
    let tuples = data.tuples();
    let set = TrainSet {
        source: &data,
        tuples: &tuples,
    };
    let enc = Tiny::new(3);
    let mut sink = Memory::default();
    let out = train(&enc, set, None, &config(1), &mut sink, None).unwrap();
    let ck = out.checkpoint.unwrap();
    assert_eq!(Checkpoint::from_bytes(&ck.to_bytes().unwrap()).unwrap(), ck);
    assert_eq!(ck.model.len(), 2);
    assert_eq!(ck.adam.step as usize, out.records[0].train.batches);
    // Weights-only file: plain safetensors under the variable names.
    let w = ck.weights_safetensors().unwrap();
    let st = safetensors::SafeTensors::deserialize(&w).unwrap();
    let mut names = st.names();
    names.sort();
    assert_eq!(names, vec!["fc.bias", "fc.weight"]);
    assert!(Checkpoint::from_bytes(&w)
        .unwrap_err()
        .to_string()
        .contains("metadata"));
    assert!(Checkpoint::from_bytes(b"not a checkpoint").is_err());
    // A checkpoint of another model does not load.
    struct Other(Var);
    impl Encoder for Other {
        type Batch = Tensor;
        fn embed(&self, b: &Tensor, _: bool) -> radarloc_metric::Result<Tensor> {
            Ok(b.clone())
        }
        fn variables(&self) -> Vec<(String, Var)> {
            vec![("fc.weight".into(), self.0.clone())]
        }
    }
    let other = Other(Var::zeros((3, 3), DType::F32, &Device::Cpu).unwrap());
    let err = train(
        &other,
        set,
        None,
        &config(2),
        &mut Memory::default(),
        Some(&ck),
    )
    .unwrap_err();
    assert!(err.to_string().contains("fc.weight"), "{err}");
}

#[test]
fn a_failing_source_stops_the_run_with_the_batch_named() {
    struct Broken;
    impl BatchSource for Broken {
        type Batch = Tensor;
        fn load(&self, _: &[usize], _: Option<u64>) -> Result<Tensor, BoxError> {
            Err("scan 17.png: truncated".into())
        }
    }
    let tuples = Line::new(40).tuples();
    let enc = Tiny::new(3);
    let set = TrainSet {
        source: &Broken,
        tuples: &tuples,
    };
    let err = train(&enc, set, None, &config(1), &mut Memory::default(), None).unwrap_err();
    assert!(
        matches!(
            err,
            MetricError::Source {
                epoch: 0,
                batch: 0,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("17.png"));
}
