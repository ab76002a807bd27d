//! Radar network inputs: a prepared 384 × 128 image (or a raw scan rotated and downsampled
//! in memory) to a normalised network input, the training batch source, and the images an
//! evaluation set is described from.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use radarloc_datasets::Reading;
use radarloc_metric::{BatchSource, BoxError};
use radarloc_polar::{
    canonicalize_azimuth_phase_in_place, decode_scan_file, downsample_scan, flip_azimuth_in_place,
    normalize, read_downsampled, resize_area, roll_azimuth_in_place, shift_azimuth,
    train_transform, DecodeConfig, NormalizeConfig, PolarImage, RadarAugmentConfig, NETWORK_SIZE,
    SCAN_CONTEXT_SIZE,
};

use super::config::{InputConfig, TrainRadarConfig};
use crate::error::{ExperimentError, Result};

/// How [`input_image`] turns a prepared image into a network input.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct InputTransform {
    /// Azimuth roll in columns of the prepared 384-column image.
    pub roll: isize,
    /// A further shift by this fraction of a prepared column (in `[0, 1)`), resampled at
    /// the prepared resolution before the downsampling.
    pub fraction: f32,
    /// Mirror the azimuth axis (the training batch flip).
    pub flip: bool,
    /// Canonicalise the azimuth phase modulo this period (input columns).
    pub canonical_period: Option<usize>,
}

/// A prepared 384 × 128 image to a network input: rolled along azimuth by `t.roll`
/// columns of the prepared image (before the downsampling with `roll_before_resize`, else
/// rounded to whole input columns after it) and by `t.fraction` of a prepared column
/// (always before the downsampling), downsampled to the input size, then flipped and
/// phase-canonicalised at the input resolution as `t` says.
pub(crate) fn input_image(
    mut img: PolarImage<u8>,
    input: InputConfig,
    t: InputTransform,
) -> Result<PolarImage<u8>> {
    let same = input.width == NETWORK_SIZE.width && input.height == NETWORK_SIZE.height;
    let whole = if input.roll_before_resize || same {
        t.roll
    } else {
        0
    };
    if t.fraction != 0.0 {
        img = shift_azimuth(&img, whole as f64 + f64::from(t.fraction))?;
    } else {
        roll_azimuth_in_place(&mut img, whole);
    }
    let mut out = if same {
        img
    } else {
        resize_area(&img, input.width, input.height)?
    };
    if !input.roll_before_resize && !same {
        let cols = (t.roll as f64 * input.width as f64 / NETWORK_SIZE.width as f64).round();
        roll_azimuth_in_place(&mut out, cols as isize);
    }
    if t.flip {
        flip_azimuth_in_place(&mut out);
    }
    if let Some(p) = t.canonical_period {
        canonicalize_azimuth_phase_in_place(&mut out, p)?;
    }
    Ok(out)
}

/// The prepared 384 × 128 image of a reading.
pub(crate) fn prepared_network_image(reading: &Reading) -> Result<PolarImage<u8>> {
    let path = reading.derived_path(&NETWORK_SIZE.folder_name());
    Ok(read_downsampled(
        &path,
        NETWORK_SIZE.width,
        NETWORK_SIZE.height,
    )?)
}

/// The prepared 120 × 40 image of a reading.
pub(crate) fn prepared_scan_context_image(reading: &Reading) -> Result<PolarImage<u8>> {
    let path = reading.derived_path(&SCAN_CONTEXT_SIZE.folder_name());
    Ok(read_downsampled(
        &path,
        SCAN_CONTEXT_SIZE.width,
        SCAN_CONTEXT_SIZE.height,
    )?)
}

/// The raw scan of a reading downsampled along range only, as `prepare` downsamples it
/// (to the 128 rows of the prepared image), at its own azimuths: the source of training
/// rotations by whole raw azimuths ([`RadarAugmentConfig::raw_rotation`]).
pub(crate) fn range_downsampled_scan(
    reading: &Reading,
    decode: &DecodeConfig,
) -> Result<PolarImage<u8>> {
    let scan = decode_scan_file(&reading.path, None, decode)?.image;
    Ok(resize_area(&scan, scan.azimuths(), NETWORK_SIZE.height)?)
}

/// A range-downsampled scan ([`range_downsampled_scan`]) rotated by `azimuths` of its raw
/// azimuths and area-downsampled along azimuth to the prepared 384 × 128 image: the
/// prepared image of the rotated scan, up to one rounding of the intermediate image.
pub(crate) fn rotated_prepared_image(
    scan: &PolarImage<u8>,
    azimuths: isize,
) -> Result<PolarImage<u8>> {
    let mut x = scan.clone();
    roll_azimuth_in_place(&mut x, azimuths);
    Ok(resize_area(&x, NETWORK_SIZE.width, NETWORK_SIZE.height)?)
}

/// The largest training roll in steps of `steps` per turn (`max_roll_deg` of them).
fn max_roll_steps(augment: &RadarAugmentConfig, steps: usize) -> i64 {
    (steps as f64 * f64::from(augment.max_roll_deg) / 360.0).floor() as i64
}

/// Stacks normalised inputs into a `(B, 1, H, W)` batch.
pub(crate) fn to_batch(images: &[PolarImage<f32>], input: InputConfig) -> Result<Tensor> {
    let mut data = Vec::with_capacity(images.len() * input.width * input.height);
    for img in images {
        data.extend_from_slice(img.data());
    }
    Ok(Tensor::from_vec(
        data,
        (images.len(), 1, input.height, input.width),
        &Device::Cpu,
    )
    .map_err(radarloc_metric::MetricError::from)?)
}

/// How a model turns prepared images into inputs (its config's input, normalisation and
/// canonical period).
#[derive(Debug, Clone, Copy)]
pub(crate) struct InputSpec {
    pub input: InputConfig,
    pub normalize: NormalizeConfig,
    pub canonical_period: Option<usize>,
}

impl InputSpec {
    /// The spec of a config.
    pub fn of(cfg: &TrainRadarConfig) -> Self {
        Self {
            input: cfg.input,
            normalize: cfg.normalize,
            canonical_period: cfg.canonical_period(),
        }
    }

    /// The normalised evaluation input of a prepared image (no roll, no flip).
    pub fn eval_input(&self, img: &PolarImage<u8>) -> Result<PolarImage<f32>> {
        let t = InputTransform {
            canonical_period: self.canonical_period,
            ..InputTransform::default()
        };
        let x = input_image(img.clone(), self.input, t)?;
        Ok(normalize(&x, &self.normalize)?)
    }
}

/// Training / validation images of a list of readings.
pub(crate) struct RadarImages {
    readings: Vec<Reading>,
    augment: RadarAugmentConfig,
    spec: InputSpec,
    /// With [`RadarImages::with_raw_scans`]: every reading's range-downsampled raw scan,
    /// rotated by whole raw azimuths in training batches.
    raw: Option<Vec<PolarImage<u8>>>,
}

impl RadarImages {
    pub fn new(readings: &[Reading], cfg: &TrainRadarConfig) -> Self {
        Self {
            readings: readings.to_vec(),
            augment: cfg.augment,
            spec: InputSpec::of(cfg),
            raw: None,
        }
    }

    /// Keeps every reading's raw scan in memory, downsampled along range only (51 KB per
    /// 400-azimuth scan), so that training batches rotate the raw scans
    /// ([`RadarAugmentConfig::raw_rotation`]) instead of rolling the prepared images.
    pub fn with_raw_scans(mut self, decode: &DecodeConfig) -> Result<Self> {
        let t = std::time::Instant::now();
        let raw = self
            .readings
            .par_iter()
            .map(|r| range_downsampled_scan(r, decode))
            .collect::<Result<Vec<_>>>()?;
        log::info!(
            "{} raw scans read for training rotations in {:.1} s",
            raw.len(),
            t.elapsed().as_secs_f64()
        );
        self.raw = Some(raw);
        Ok(self)
    }

    pub fn len(&self) -> usize {
        self.readings.len()
    }

    /// The batch of `indices`: with a seed, augmented (roll at the prepared resolution,
    /// one flip decision per batch, erase + speckle on the input); without, as evaluated.
    pub fn load_batch(&self, indices: &[usize], seed: Option<u64>) -> Result<Tensor> {
        // One flip decision per batch (before the phase canonicalisation, which it would
        // otherwise undo).
        let flip = seed.is_some_and(|s| {
            ChaCha8Rng::seed_from_u64(s).random::<f32>() < self.augment.flip_probability
        });
        let images = indices
            .par_iter()
            .enumerate()
            .map(|(k, &i)| {
                let reading = self.readings.get(i).ok_or_else(|| {
                    ExperimentError::Shape(format!(
                        "batch element {i} out of range ({} readings)",
                        self.readings.len()
                    ))
                })?;
                let Some(s) = seed else {
                    return self.spec.eval_input(&prepared_network_image(reading)?);
                };
                let mut rng = ChaCha8Rng::seed_from_u64(s);
                rng.set_stream(k as u64 + 1);
                let (img, roll) = match self.raw.as_ref().and_then(|raw| raw.get(i)) {
                    Some(scan) => {
                        // A rotation by whole raw azimuths, before the downsampling.
                        let m = max_roll_steps(&self.augment, scan.azimuths());
                        let a = if m > 0 { rng.random_range(-m..=m) } else { 0 };
                        (rotated_prepared_image(scan, a as isize)?, 0)
                    }
                    None => {
                        let m = max_roll_steps(&self.augment, NETWORK_SIZE.width);
                        let roll = if m > 0 { rng.random_range(-m..=m) } else { 0 };
                        (prepared_network_image(reading)?, roll)
                    }
                };
                let fraction = if self.augment.subcolumn_roll {
                    rng.random_range(0.0f32..1.0)
                } else {
                    0.0
                };
                let t = InputTransform {
                    roll: roll as isize,
                    fraction,
                    flip,
                    canonical_period: self.spec.canonical_period,
                };
                let x = input_image(img, self.spec.input, t)?;
                let rest = RadarAugmentConfig {
                    max_roll_deg: 0.0,
                    ..self.augment
                };
                Ok(train_transform(&x, &rest, &self.spec.normalize, &mut rng)?.0)
            })
            .collect::<Result<Vec<_>>>()?;
        to_batch(&images, self.spec.input)
    }
}

impl BatchSource for RadarImages {
    type Batch = Tensor;
    fn load(&self, indices: &[usize], seed: Option<u64>) -> std::result::Result<Tensor, BoxError> {
        self.load_batch(indices, seed)
            .map_err(|e| Box::new(e) as BoxError)
    }
}

/// The two downsampled images of scans, as every method of an evaluation sees them.
#[derive(Debug, Clone, Default)]
pub(crate) struct ScanImages {
    /// 384 × 128, for the learned models.
    pub network: Vec<PolarImage<u8>>,
    /// 120 × 40, for Ring key and ScanContext.
    pub scan_context: Vec<PolarImage<u8>>,
}

impl ScanImages {
    /// The prepared images of `readings`.
    pub fn prepared(readings: &[Reading]) -> Result<Self> {
        let pairs = readings
            .par_iter()
            .map(|r| Ok((prepared_network_image(r)?, prepared_scan_context_image(r)?)))
            .collect::<Result<Vec<_>>>()?;
        let (network, scan_context) = pairs.into_iter().unzip();
        Ok(Self {
            network,
            scan_context,
        })
    }

    /// The raw scans of `readings`, reading `i` rotated by `azimuths[i]` of its raw
    /// azimuths (modulo their count) and then downsampled as `prepare` does.
    pub fn raw_rotated(
        readings: &[Reading],
        azimuths: &[usize],
        decode: &DecodeConfig,
    ) -> Result<Self> {
        if azimuths.len() != readings.len() {
            return Err(ExperimentError::Shape(format!(
                "{} rotations for {} readings",
                azimuths.len(),
                readings.len()
            )));
        }
        let pairs = readings
            .par_iter()
            .zip(azimuths)
            .map(|(r, &a)| {
                let mut scan = decode_scan_file(&r.path, None, decode)?.image;
                let n = scan.azimuths().max(1);
                roll_azimuth_in_place(&mut scan, (a % n) as isize);
                Ok((
                    downsample_scan(&scan, NETWORK_SIZE)?,
                    downsample_scan(&scan, SCAN_CONTEXT_SIZE)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let (network, scan_context) = pairs.into_iter().unzip();
        Ok(Self {
            network,
            scan_context,
        })
    }

    /// These images, each rolled by whole columns of its own size: `cols[i]` of the
    /// 384-column image and the same angle rounded to the 120-column image.
    pub fn column_rolled(&self, cols: &[usize]) -> Self {
        let roll = |imgs: &[PolarImage<u8>]| -> Vec<PolarImage<u8>> {
            imgs.iter()
                .zip(cols)
                .map(|(img, &c)| {
                    let mut x = img.clone();
                    let k = (c as f64 * img.width() as f64 / NETWORK_SIZE.width as f64).round();
                    roll_azimuth_in_place(&mut x, k as isize);
                    x
                })
                .collect()
        };
        Self {
            network: roll(&self.network),
            scan_context: roll(&self.scan_context),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use radarloc_datasets::{Sensor, TaggedTimestamp, TimeUnit};
    use radarloc_polar::{write_polar_png_atomic, MULRAN_RANGE_BINS};
    use std::path::Path;

    /// A raw MulRan polar scan (3360 range rows × 400 azimuths) of seeded noise with a
    /// few bright azimuths, and its prepared images, as `prepare` writes them.
    fn raw_reading(dir: &Path, seed: u64) -> Reading {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (h, w) = (MULRAN_RANGE_BINS, 400);
        let data: Vec<u8> = (0..h * w)
            .map(|i| {
                let a = i % w;
                if a % 37 == 3 {
                    200
                } else {
                    rng.random_range(0..60)
                }
            })
            .collect();
        let img = PolarImage::from_vec(h, w, data).unwrap();
        let seq = dir.join("Seq01");
        let path = seq.join("polar").join(format!("{seed}.png"));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        write_polar_png_atomic(&path, &img).unwrap();
        let ts = TaggedTimestamp {
            value: seed as i64,
            unit: TimeUnit::Nanoseconds,
        };
        let r = Reading {
            sensor: Sensor::Radar,
            timestamp: ts,
            pose_timestamp: ts,
            x: 0.0,
            y: 0.0,
            path,
            sequence_dir: seq,
            azimuths: None,
        };
        for size in [NETWORK_SIZE, SCAN_CONTEXT_SIZE] {
            let out = r.derived_path(&size.folder_name());
            std::fs::create_dir_all(out.parent().unwrap()).unwrap();
            write_polar_png_atomic(&out, &downsample_scan(&img, size).unwrap()).unwrap();
        }
        r
    }

    #[test]
    fn raw_rotations_are_real_rotations_of_the_scan_not_column_rolls() {
        let tmp = tempfile::tempdir().unwrap();
        let readings = vec![raw_reading(tmp.path(), 1), raw_reading(tmp.path(), 2)];
        let prepared = ScanImages::prepared(&readings).unwrap();
        let decode = DecodeConfig::default();
        // No rotation: exactly the prepared images.
        let same = ScanImages::raw_rotated(&readings, &[0, 400], &decode).unwrap();
        assert_eq!(same.network[0].data(), prepared.network[0].data());
        assert_eq!(same.scan_context[1].data(), prepared.scan_context[1].data());
        // 25 raw azimuths are exactly 24 of the 384 columns (the area weights repeat every
        // 25 azimuths): a column roll of the prepared image.
        let r25 = ScanImages::raw_rotated(&readings, &[25, 25], &decode).unwrap();
        let mut rolled = prepared.network[0].clone();
        roll_azimuth_in_place(&mut rolled, 24);
        assert_eq!(r25.network[0].data(), rolled.data());
        // One raw azimuth is not a whole number of columns: no column roll of the prepared
        // image equals it, so a model exactly invariant to column rolls is not exactly
        // invariant to it.
        let r1 = ScanImages::raw_rotated(&readings, &[1, 1], &decode).unwrap();
        let differs_from_every_roll = (0..384).all(|k| {
            let mut x = prepared.network[0].clone();
            roll_azimuth_in_place(&mut x, k);
            x.data() != r1.network[0].data()
        });
        assert!(differs_from_every_roll);
        // Mismatched lengths are refused.
        assert!(ScanImages::raw_rotated(&readings, &[1], &decode).is_err());
    }

    #[test]
    fn the_subcolumn_training_shift_comes_closer_to_a_raw_rotation_than_whole_rolls() {
        let tmp = tempfile::tempdir().unwrap();
        let readings = vec![raw_reading(tmp.path(), 3)];
        let prepared = ScanImages::prepared(&readings).unwrap();
        let decode = DecodeConfig::default();
        // 13 raw azimuths are 12.48 prepared columns.
        let raw = ScanImages::raw_rotated(&readings, &[13], &decode).unwrap();
        let input = InputConfig {
            width: 384,
            height: 64,
            ..InputConfig::default()
        };
        let as_input = |img: &PolarImage<u8>, roll: isize, fraction: f32| {
            let t = InputTransform {
                roll,
                fraction,
                ..InputTransform::default()
            };
            input_image(img.clone(), input, t).unwrap()
        };
        let target = as_input(&raw.network[0], 0, 0.0);
        let mean_abs = |x: &PolarImage<u8>| {
            x.data()
                .iter()
                .zip(target.data())
                .map(|(&a, &b)| (f64::from(a) - f64::from(b)).abs())
                .sum::<f64>()
                / x.data().len() as f64
        };
        let shifted = mean_abs(&as_input(&prepared.network[0], 12, 0.48));
        let whole = [12, 13].map(|k| mean_abs(&as_input(&prepared.network[0], k, 0.0)));
        assert!(
            shifted < 0.8 * whole[0].min(whole[1]),
            "shifted {shifted:.3}, whole rolls {whole:?}"
        );
        // Without roll_before_resize the fraction is still applied before the resize.
        let late = InputConfig {
            roll_before_resize: false,
            ..input
        };
        let t = InputTransform {
            roll: 0,
            fraction: 0.48,
            ..InputTransform::default()
        };
        let x = input_image(prepared.network[0].clone(), late, t).unwrap();
        assert_eq!(x, as_input(&prepared.network[0], 0, 0.48));
    }

    #[test]
    fn training_rotations_of_the_raw_scan_are_the_evaluation_rotations() {
        let tmp = tempfile::tempdir().unwrap();
        let readings = vec![raw_reading(tmp.path(), 4)];
        let decode = DecodeConfig::default();
        let scan = range_downsampled_scan(&readings[0], &decode).unwrap();
        assert_eq!((scan.azimuths(), scan.height()), (400, NETWORK_SIZE.height));
        let prepared = ScanImages::prepared(&readings).unwrap().network.remove(0);
        for a in [0usize, 1, 13, 25, 399] {
            let eval = ScanImages::raw_rotated(&readings, &[a], &decode).unwrap();
            let train = rotated_prepared_image(&scan, a as isize).unwrap();
            let diff: Vec<u8> = eval.network[0]
                .data()
                .iter()
                .zip(train.data())
                .map(|(&x, &y)| x.abs_diff(y))
                .collect();
            // One more rounding (of the range-downsampled image) than `prepare`'s.
            assert!(diff.iter().all(|&d| d <= 1), "rotation {a}");
            let mean = diff.iter().map(|&d| f64::from(d)).sum::<f64>() / diff.len() as f64;
            assert!(mean < 0.3, "rotation {a}: mean difference {mean}");
            // 13 raw azimuths are 12.48 columns: farther from every whole-column roll of
            // the prepared image than from the evaluation's rotated image.
            if a == 13 {
                for k in [12, 13] {
                    let mut rolled = prepared.clone();
                    roll_azimuth_in_place(&mut rolled, k);
                    let far = rolled
                        .data()
                        .iter()
                        .zip(eval.network[0].data())
                        .filter(|(x, y)| x.abs_diff(**y) > 1)
                        .count();
                    assert!(far > diff.len() / 20, "roll {k}: {far} pixels differ");
                }
            }
        }
    }

    #[test]
    fn raw_rotation_batches_rotate_the_raw_scans_and_name_a_missing_one() {
        let tmp = tempfile::tempdir().unwrap();
        let readings = vec![raw_reading(tmp.path(), 5)];
        let mut cfg = TrainRadarConfig {
            input: InputConfig {
                width: 384,
                height: 64,
                ..InputConfig::default()
            },
            ..TrainRadarConfig::default()
        };
        cfg.augment = RadarAugmentConfig {
            erase_probability: 0.0,
            speckle_sigma: 0.0,
            flip_probability: 0.0,
            raw_rotation: true,
            ..RadarAugmentConfig::default()
        };
        let decode = DecodeConfig::default();
        let images = RadarImages::new(&readings, &cfg)
            .with_raw_scans(&decode)
            .unwrap();
        let spec = InputSpec::of(&cfg);
        let prepared = ScanImages::prepared(&readings).unwrap().network.remove(0);
        let rolls: Vec<Vec<f32>> = (0..384)
            .map(|k| {
                let mut x = prepared.clone();
                roll_azimuth_in_place(&mut x, k);
                spec.eval_input(&x).unwrap().data().to_vec()
            })
            .collect();
        let batch = |seed| -> Vec<f32> {
            let t = images.load_batch(&[0], Some(seed)).unwrap();
            assert_eq!(t.dims(), &[1, 1, 64, 384]);
            t.flatten_all().unwrap().to_vec1().unwrap()
        };
        // Unseeded: the prepared image as evaluated.
        let plain = images.load_batch(&[0], None).unwrap();
        assert_eq!(
            plain.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            rolls[0]
        );
        // Seeded: a rotation of the raw scan, which for most angles is no whole-column
        // roll of the prepared image.
        let off_grid = (0..8u64)
            .filter(|&seed| !rolls.contains(&batch(seed)))
            .count();
        assert!(off_grid >= 4, "{off_grid} of 8 batches off the column grid");
        assert_eq!(batch(3), batch(3));
        // A reading without its raw scan: an error naming the file.
        std::fs::remove_file(&readings[0].path).unwrap();
        let err = RadarImages::new(&readings, &cfg)
            .with_raw_scans(&decode)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("5.png"), "{err}");
    }
}
