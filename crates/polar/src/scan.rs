//! [`PolarScan`]: one decoded radar sweep with its per-azimuth metadata.

use serde::{Deserialize, Serialize};

use crate::image::PolarImage;

/// Navtech encoder counts per revolution (both the CIR204-H of MulRan and the CTS350-X of
/// RobotCar): azimuth angle = encoder / 5600 · 2π.
pub const ENCODER_COUNTS_PER_REVOLUTION: u16 = 5600;

/// Number of azimuths of a complete Navtech sweep (MulRan and RobotCar).
pub const AZIMUTHS: usize = 400;
/// Range bins of a MulRan (CIR204-H) scan.
pub const MULRAN_RANGE_BINS: usize = 3360;
/// Range bins of an Oxford Radar RobotCar (CTS350-X) scan.
pub const ROBOTCAR_RANGE_BINS: usize = 3768;
/// Metadata columns in front of the range bins of the "Oxford form" layouts:
/// 8 bytes timestamp, 2 bytes encoder, 1 byte valid flag.
pub const METADATA_COLUMNS: usize = 11;

/// Which on-disk layout a scan came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScanLayout {
    /// MulRan `polar/<t_ns>.png`: 3360 rows (range) × 400 columns (azimuth), no metadata.
    MulranPolar,
    /// MulRan `polar_oxford_form/<t_ns>.png`: 400 rows (azimuth) × (11 + 3360) columns,
    /// ns timestamps.
    MulranOxfordForm,
    /// Oxford Radar RobotCar `radar/<t_us>.png`: 400 rows (azimuth) × (11 + 3768) columns,
    /// µs timestamps.
    #[serde(rename = "robotcar")]
    RobotCar,
}

impl std::fmt::Display for ScanLayout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl ScanLayout {
    /// Short name, as in configs and JSON: `mulran_polar`, `mulran_oxford_form`, `robotcar`.
    pub fn name(self) -> &'static str {
        match self {
            ScanLayout::MulranPolar => "mulran_polar",
            ScanLayout::MulranOxfordForm => "mulran_oxford_form",
            ScanLayout::RobotCar => "robotcar",
        }
    }

    /// Image `(width, height)` of a complete scan file in this layout.
    pub fn file_size(self) -> (usize, usize) {
        match self {
            ScanLayout::MulranPolar => (AZIMUTHS, MULRAN_RANGE_BINS),
            ScanLayout::MulranOxfordForm => (METADATA_COLUMNS + MULRAN_RANGE_BINS, AZIMUTHS),
            ScanLayout::RobotCar => (METADATA_COLUMNS + ROBOTCAR_RANGE_BINS, AZIMUTHS),
        }
    }

    /// Number of range bins of this layout.
    pub fn range_bins(self) -> usize {
        match self {
            ScanLayout::MulranPolar | ScanLayout::MulranOxfordForm => MULRAN_RANGE_BINS,
            ScanLayout::RobotCar => ROBOTCAR_RANGE_BINS,
        }
    }

    /// Whether the file carries per-azimuth metadata columns.
    pub fn has_metadata(self) -> bool {
        !matches!(self, ScanLayout::MulranPolar)
    }

    /// Unit of the per-azimuth timestamps (`None` for a layout without metadata).
    pub fn time_unit(self) -> Option<TimeUnit> {
        match self {
            ScanLayout::MulranPolar => None,
            ScanLayout::MulranOxfordForm => Some(TimeUnit::Nanoseconds),
            ScanLayout::RobotCar => Some(TimeUnit::Microseconds),
        }
    }

    /// Direction in which the azimuth index increases, seen from above.
    ///
    /// MulRan: counter-clockwise (see `formats.md`). RobotCar: clockwise (the Oxford SDK's
    /// `radar_polar_to_cartesian` maps azimuth 0 to the vehicle's forward axis and
    /// increasing azimuths towards its right).
    pub fn azimuth_direction(self) -> AzimuthDirection {
        match self {
            ScanLayout::MulranPolar | ScanLayout::MulranOxfordForm => {
                AzimuthDirection::CounterClockwise
            }
            ScanLayout::RobotCar => AzimuthDirection::Clockwise,
        }
    }

    /// Recognises a layout from a PNG's `(width, height)`; a RobotCar or Oxford-form scan
    /// with 399 azimuths (one dropped packet) is recognised too.
    pub fn detect(width: usize, height: usize) -> Option<ScanLayout> {
        [
            ScanLayout::MulranPolar,
            ScanLayout::MulranOxfordForm,
            ScanLayout::RobotCar,
        ]
        .into_iter()
        .find(|layout| {
            let (w, h) = layout.file_size();
            w == width && (h == height || (layout.has_metadata() && height + 1 == h))
        })
    }
}

/// Unit of a timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeUnit {
    /// Nanoseconds since the Unix epoch (MulRan).
    Nanoseconds,
    /// Microseconds since the Unix epoch (Oxford Radar RobotCar).
    Microseconds,
}

impl TimeUnit {
    /// Ticks of this unit per second.
    pub fn ticks_per_second(self) -> i64 {
        match self {
            TimeUnit::Nanoseconds => 1_000_000_000,
            TimeUnit::Microseconds => 1_000_000,
        }
    }
}

/// Rotation sense of increasing azimuth indices, seen from above (z up).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AzimuthDirection {
    /// Counter-clockwise (MulRan).
    CounterClockwise,
    /// Clockwise (RobotCar).
    Clockwise,
}

/// Per-azimuth metadata of the "Oxford form" layouts, one entry per azimuth (column of the
/// scan image).
#[derive(Debug, Clone, PartialEq)]
pub struct AzimuthMeta {
    /// Timestamp of each azimuth, in `time_unit`.
    pub timestamps: Vec<i64>,
    /// Unit of `timestamps`.
    pub time_unit: TimeUnit,
    /// Raw encoder value of each azimuth (0..5600).
    pub encoders: Vec<u16>,
    /// Valid flag of each azimuth (255 = valid; 0 for an azimuth added by padding).
    pub valid: Vec<u8>,
}

impl AzimuthMeta {
    /// Angle of azimuth `i` in radians from its encoder value, or `None` out of range.
    pub fn angle_rad(&self, i: usize) -> Option<f64> {
        self.encoders.get(i).map(|&e| encoder_to_rad(e))
    }
}

/// Encoder value → radians (`e / 5600 · 2π`).
pub fn encoder_to_rad(encoder: u16) -> f64 {
    f64::from(encoder) / f64::from(ENCODER_COUNTS_PER_REVOLUTION) * std::f64::consts::TAU
}

/// One decoded radar sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarScan {
    /// Range × azimuth intensities (see [`PolarImage`]); 400 azimuths after padding.
    pub image: PolarImage<u8>,
    /// The layout of the file it came from.
    pub layout: ScanLayout,
    /// Per-azimuth timestamps / encoders when the file has them.
    pub meta: Option<AzimuthMeta>,
    /// Size of one range bin in metres.
    pub range_resolution_m: f64,
    /// Azimuths added by [`MissingAzimuthPolicy::Pad`](crate::MissingAzimuthPolicy::Pad)
    /// (0 for a complete scan).
    pub padded_azimuths: usize,
}

impl PolarScan {
    /// The scan's geometry for Cartesian rendering.
    ///
    /// The angle of azimuth 0 comes from its encoder value when the file has one; without
    /// metadata (raw MulRan polar) azimuth `a` is taken to be centred at `(a + ½) · 360°/N`,
    /// which equals the encoder angles of the Oxford form of the same scan (7, 21, … of 5600).
    pub fn geometry(&self) -> PolarGeometry {
        let first_azimuth_rad = match self.meta.as_ref().and_then(|m| m.angle_rad(0)) {
            Some(angle) => angle,
            None => 0.5 * std::f64::consts::TAU / self.image.azimuths().max(1) as f64,
        };
        PolarGeometry {
            range_resolution_m: self.range_resolution_m,
            direction: self.layout.azimuth_direction(),
            first_azimuth_rad,
        }
    }
}

/// What a Cartesian renderer needs to know about a polar image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolarGeometry {
    /// Metres per range bin (row) of the image being rendered.
    pub range_resolution_m: f64,
    /// Rotation sense of increasing azimuth (column) indices.
    pub direction: AzimuthDirection,
    /// Angle of column 0 measured from the sensor's forward axis, in radians.
    pub first_azimuth_rad: f64,
}

impl PolarGeometry {
    /// Geometry of an image area-downsampled from a full scan of `source` to
    /// `range_bins × azimuths`: the full range spread over `range_bins` rows, the source's
    /// azimuth direction, column `a` centred at `(a + ½) · 360°/azimuths`.
    pub fn downsampled(
        source: ScanLayout,
        range_bins: usize,
        azimuths: usize,
        config: &crate::DecodeConfig,
    ) -> Self {
        let full_range = config.range_resolution_m(source) * source.range_bins() as f64;
        Self {
            range_resolution_m: full_range / range_bins.max(1) as f64,
            direction: source.azimuth_direction(),
            first_azimuth_rad: 0.5 * std::f64::consts::TAU / azimuths.max(1) as f64,
        }
    }
}
