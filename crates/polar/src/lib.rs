//! Polar radar scan preprocessing for RadarLoc: decoding, OpenCV-exact area downsampling,
//! normalisation, augmentation and Cartesian rendering. No candle, no dataset logic.
//!
//! # Layouts
//!
//! Every scan is decoded into one type, [`PolarScan`], whose [`PolarImage`] is stored
//! **range × azimuth**: rows are range bins (row 0 nearest the sensor), columns are
//! azimuths (400, evenly spaced over 360°). On disk there are three layouts
//! ([`ScanLayout`]):
//!
//! | layout | PNG width × height | metadata |
//! |---|---|---|
//! | MulRan `polar/<t_ns>.png` | 400 × 3360 (already range × azimuth) | none |
//! | MulRan `polar_oxford_form/<t_ns>.png` | (11 + 3360) × 400, one row per azimuth | int64 LE timestamp **ns**, uint16 LE encoder, valid byte |
//! | RobotCar `radar/<t_us>.png` | (11 + 3768) × 400, one row per azimuth | int64 LE timestamp **µs**, uint16 LE encoder, valid byte |
//!
//! The Oxford forms are transposed (metadata columns dropped) into the range × azimuth
//! layout and keep their metadata in [`AzimuthMeta`] with its [`TimeUnit`]. A scan with 399
//! azimuths is padded by repeating the last one (with a warning) or rejected
//! ([`MissingAzimuthPolicy`]); other sizes, bit depths or colour types are a
//! [`PolarError`] naming the file and what was found.
//!
//! Downsampled images keep the same orientation: height = range (128 or 40 rows, row 0
//! nearest), width = azimuth (384 or 120 columns), stored as 8-bit grayscale PNGs
//! (`polar_384_128/`, `polar_120_40/`).
//!
//! # API
//!
//! * Decoding: [`decode_scan_file`] (layout given or detected from the size),
//!   [`decode_mulran_polar`], [`decode_mulran_oxford_form`], [`decode_robotcar`],
//!   [`decode_scan_bytes`]; a raw scan or a downsampled image: [`decode_polar_file`],
//!   [`decode_polar_bytes`]; options in [`DecodeConfig`].
//! * Hostile input: every decoder checks the size in the PNG header against the sizes it
//!   accepts (the layouts, the [`DOWNSAMPLED_SIZES`], or at most [`MAX_GRAY8_PIXELS`]) before
//!   it allocates the pixels, and an Oxford-form scan's per-azimuth timestamps must be
//!   positive and strictly increasing ([`PolarError::BadAzimuthTimestamp`]).
//! * Downsampling: [`AreaResizer`] (build once per size pair, reuse) and [`resize_area`],
//!   reproducing `cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)` for u8 images;
//!   [`downsample_scan`] makes both RadarLoc sizes ([`NETWORK_SIZE`],
//!   [`SCAN_CONTEXT_SIZE`]).
//! * Normalisation: [`normalize`] with [`NormalizeConfig`] (mean 0.031, std 0.048).
//! * Augmentation (explicit RNG): [`augment_image`], [`random_roll`], [`random_erase`],
//!   [`speckle_noise`], [`random_flip_batch`], [`roll_azimuth`] with
//!   [`RadarAugmentConfig`]; [`train_transform`] chains u8 → augmented, normalised f32.
//! * Azimuth phase canonicalisation (our addition beyond the paper):
//!   [`canonicalize_azimuth_phase_in_place`] rolls an image by its canonical phase modulo a
//!   network's width stride, so that a network exactly invariant to rolls by multiples of
//!   its stride becomes exactly invariant to every integer column roll.
//! * Cartesian view: [`render_cartesian`] with [`CartesianConfig`] (angle 0 up or along +x;
//!   MulRan azimuth counter-clockwise, RobotCar clockwise).
//! * PNG I/O: [`read_gray8_png`], [`read_gray8_png_checked`], [`write_gray_png_atomic`]
//!   (temp file, fsync, rename, fsync of the folder), [`read_downsampled`] and
//!   [`decode_downsampled`] (size-checked).
//!
//! # Example
//!
//! ```
//! use rand::SeedableRng;
//! use radarloc_polar::*;
//!
//! # fn main() -> Result<()> {
//! // A raw MulRan-sized scan (3360 range bins × 400 azimuths); normally
//! // `decode_scan_file(path, None, &DecodeConfig::default())?.image`.
//! let raw = PolarImage::filled(MULRAN_RANGE_BINS, AZIMUTHS, 10u8);
//! let net = downsample_scan(&raw, NETWORK_SIZE)?; // 128 rows × 384 columns
//! assert_eq!((net.height(), net.width()), (128, 384));
//!
//! let dir = tempfile::tempdir().map_err(|e| PolarError::Io { path: ".".into(), source: e })?;
//! let path = dir.path().join("1567410201812840928.png");
//! write_polar_png_atomic(&path, &net)?;
//! let back = read_downsampled(&path, NETWORK_SIZE.width, NETWORK_SIZE.height)?;
//!
//! // Evaluation input, and a seeded training input.
//! let eval = normalize(&back, &NormalizeConfig::default())?;
//! let mut rng = rand::rngs::StdRng::seed_from_u64(7);
//! let (train, record) = train_transform(
//!     &back,
//!     &RadarAugmentConfig::default(),
//!     &NormalizeConfig::default(),
//!     &mut rng,
//! )?;
//! assert_eq!(train.data().len(), eval.data().len());
//! assert!(record.roll.abs() <= 192);
//! # Ok(())
//! # }
//! ```

mod augment;
mod cartesian;
mod decode;
mod error;
mod image;
mod normalize;
mod phase;
mod png_io;
mod resize;
mod scan;

pub use augment::{
    augment_image, flip_azimuth_in_place, flip_batch_azimuth, random_erase, random_flip_batch,
    random_roll, roll_azimuth, roll_azimuth_in_place, shift_azimuth, speckle_noise,
    train_transform, AugmentRecord, RadarAugmentConfig,
};
pub use cartesian::{render_cartesian, AzimuthZero, CartesianConfig};
pub use decode::{
    decode_mulran_oxford_form, decode_mulran_polar, decode_polar_bytes, decode_polar_file,
    decode_robotcar, decode_scan_bytes, decode_scan_file, scan_from_gray8, DecodeConfig,
    MissingAzimuthPolicy, PolarFile,
};
pub use error::{PolarError, Result};
pub use image::PolarImage;
pub use normalize::{normalize, normalize_unit_in_place, to_unit, NormalizeConfig};
pub use phase::{
    canonical_azimuth_phase, canonicalize_azimuth_phase_in_place, folded_column_sums,
    max_rotation_start,
};
pub use png_io::{
    decode_downsampled, decode_gray8_png, decode_gray8_png_checked, encode_gray8_png,
    read_downsampled, read_gray8_png, read_gray8_png_checked, write_gray_png_atomic,
    write_polar_png_atomic, Gray8, MAX_GRAY8_PIXELS,
};
pub use resize::{resize_area, AreaResizer};
pub use scan::{
    encoder_to_rad, AzimuthDirection, AzimuthMeta, PolarGeometry, PolarScan, ScanLayout, TimeUnit,
    AZIMUTHS, ENCODER_COUNTS_PER_REVOLUTION, METADATA_COLUMNS, MULRAN_RANGE_BINS,
    ROBOTCAR_RANGE_BINS,
};

/// A downsampled image size: `width` azimuths × `height` range bins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DownsampledSize {
    /// Azimuth columns.
    pub width: usize,
    /// Range rows.
    pub height: usize,
}

impl DownsampledSize {
    /// Folder name used next to the raw scans, e.g. `polar_384_128`.
    pub fn folder_name(self) -> String {
        format!("polar_{}_{}", self.width, self.height)
    }
}

/// Input size of the RadarLoc network: 384 azimuths × 128 range bins.
pub const NETWORK_SIZE: DownsampledSize = DownsampledSize {
    width: 384,
    height: 128,
};

/// Input size of ScanContext / Ring key: 120 azimuths × 40 range bins.
pub const SCAN_CONTEXT_SIZE: DownsampledSize = DownsampledSize {
    width: 120,
    height: 40,
};

/// The two downsampled sizes RadarLoc uses, network input first.
pub const DOWNSAMPLED_SIZES: [DownsampledSize; 2] = [NETWORK_SIZE, SCAN_CONTEXT_SIZE];

/// Downsamples a scan (or any range × azimuth image) to `size` with [`AreaResizer`].
pub fn downsample_scan(image: &PolarImage<u8>, size: DownsampledSize) -> Result<PolarImage<u8>> {
    resize_area(image, size.width, size.height)
}
