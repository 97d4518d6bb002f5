//! The Earth's main field from the World Magnetic Model (crate
//! `world_magnetic_model`, WMM2020 and WMM2025): declination, inclination,
//! total, horizontal and X/Y/Z components at a position, altitude and date.
//!
//! Owns: the conversion between compassd's plain units (degrees, km,
//! microtesla, `time::Date`) and the crate's `uom` quantities, input
//! validation with errors that say what is wrong and what range is valid,
//! and decimal-year dates.
//!
//! Must never: do I/O or read the clock. The date always comes in as a
//! parameter, so the caller decides what "today" is.

use thiserror::Error;
use time::{Date, Month};
use world_magnetic_model::uom::si::angle::degree;
use world_magnetic_model::uom::si::f32::{Angle, Length};
use world_magnetic_model::uom::si::length::kilometer;
use world_magnetic_model::uom::si::magnetic_flux_density::nanotesla;
use world_magnetic_model::{Error as WmmError, GeomagneticField, WarningZone};

/// Lowest altitude the model accepts, km above the WGS 84 ellipsoid.
pub const MIN_ALT_KM: f64 = -1.0;
/// Highest altitude the model accepts, km above the WGS 84 ellipsoid.
pub const MAX_ALT_KM: f64 = 850.0;

/// The main field at one place and date. Components in microtesla (1 uT =
/// 1000 nT = 10 mG), angles in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoField {
    /// Angle from true north to the horizontal field, east positive.
    pub declination_deg: f64,
    /// Angle of the field below the horizontal (dip), down positive.
    pub inclination_deg: f64,
    /// Total intensity F.
    pub total_ut: f64,
    /// Horizontal intensity H.
    pub horizontal_ut: f64,
    /// North component X.
    pub north_ut: f64,
    /// East component Y.
    pub east_ut: f64,
    /// Down component Z.
    pub down_ut: f64,
    /// 1-sigma declination uncertainty of the model here (it grows as H
    /// shrinks near the magnetic poles).
    pub declination_sigma_deg: f64,
    /// 1-sigma inclination uncertainty of the model (a global figure).
    pub inclination_sigma_deg: f64,
    /// Whether this place is in the model's caution or blackout zone.
    pub pole_zone: Option<PoleZone>,
    /// Epoch year of the model used (2020 for WMM2020, 2025 for WMM2025).
    pub model_epoch_year: i32,
}

/// The WMM's zones around the magnetic poles where a compass is unreliable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoleZone {
    /// H below 6000 nT: use a compass with caution.
    Caution,
    /// H below 2000 nT: the compass (and the model's declination) is not to be
    /// relied on.
    Blackout,
}

/// Inputs the model cannot evaluate.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeomagError {
    /// The date is outside every bundled model's validity.
    #[error(
        "date {date} is outside the World Magnetic Model's validity ({first} to {last}); a newer compassd carries the next model"
    )]
    DateOutOfRange {
        /// The requested date.
        date: Date,
        /// First valid day.
        first: Date,
        /// Last valid day.
        last: Date,
    },
    /// Latitude outside [-90, 90] or not a number.
    #[error("latitude {0} deg is outside [-90, 90]")]
    Latitude(f64),
    /// Longitude outside [-180, 360] or not a number.
    #[error("longitude {0} deg is outside [-180, 360]")]
    Longitude(f64),
    /// Altitude outside the model's range or not a number.
    #[error("altitude {alt_km} km is outside the World Magnetic Model's range [{min_km}, {max_km}] km above the WGS 84 ellipsoid", min_km = MIN_ALT_KM, max_km = MAX_ALT_KM)]
    Altitude {
        /// The requested altitude.
        alt_km: f64,
    },
    /// A decimal year that is not a number or names no calendar date.
    #[error("decimal year {0} is not a calendar date")]
    DecimalYear(f64),
}

/// The main field at geodetic `lat_deg` (north positive), `lon_deg` (east
/// positive; 180..360 is accepted and wrapped to -180..0), `alt_km` above the
/// WGS 84 ellipsoid, on `date`.
pub fn field_at(
    lat_deg: f64,
    lon_deg: f64,
    alt_km: f64,
    date: Date,
) -> Result<GeoField, GeomagError> {
    if !(-90.0..=90.0).contains(&lat_deg) {
        return Err(GeomagError::Latitude(lat_deg));
    }
    if !(-180.0..=360.0).contains(&lon_deg) {
        return Err(GeomagError::Longitude(lon_deg));
    }
    let lon_deg = if lon_deg > 180.0 {
        lon_deg - 360.0
    } else {
        lon_deg
    };
    if !(MIN_ALT_KM..=MAX_ALT_KM).contains(&alt_km) {
        return Err(GeomagError::Altitude { alt_km });
    }
    // The crate computes in f32: about 7 significant digits, well below the
    // model's own uncertainty (tens of nT, tenths of a degree).
    let field = GeomagneticField::new(
        Length::new::<kilometer>(alt_km as f32),
        Angle::new::<degree>(lat_deg as f32),
        Angle::new::<degree>(lon_deg as f32),
        date,
    )
    .map_err(|e| match e {
        WmmError::DateOutsideOfValidityRange { min_date, max_date } => {
            GeomagError::DateOutOfRange {
                date,
                first: min_date,
                last: max_date,
            }
        }
        WmmError::HeightOutsideOfValidityRange { .. } => GeomagError::Altitude { alt_km },
        WmmError::InvalidLatitude => GeomagError::Latitude(lat_deg),
        WmmError::InvalidLongitude => GeomagError::Longitude(lon_deg),
    })?;
    let ut = |b: world_magnetic_model::uom::si::f32::MagneticFluxDensity| {
        f64::from(b.get::<nanotesla>()) / 1000.0
    };
    Ok(GeoField {
        declination_deg: f64::from(field.declination().get::<degree>()),
        inclination_deg: f64::from(field.inclination().get::<degree>()),
        total_ut: ut(field.f()),
        horizontal_ut: ut(field.h()),
        north_ut: ut(field.x()),
        east_ut: ut(field.y()),
        down_ut: ut(field.z()),
        declination_sigma_deg: f64::from(field.declination_uncertainty().get::<degree>()),
        inclination_sigma_deg: f64::from(field.inclination_uncertainty().get::<degree>()),
        pole_zone: field.declination_warning().map(|w| match w {
            WarningZone::BlackoutZone => PoleZone::Blackout,
            WarningZone::CautionZone => PoleZone::Caution,
        }),
        // The crate picks the model whose five-year epoch contains the date.
        model_epoch_year: date.year() - date.year().rem_euclid(5),
    })
}

/// First and last day the bundled models are valid, as the crate reports them.
pub fn validity_range() -> (Date, Date) {
    // The crate keeps its range private but reports it in the error for a
    // date outside it; Date::MIN is outside any model.
    match GeomagneticField::new(
        Length::new::<kilometer>(0.0),
        Angle::new::<degree>(0.0),
        Angle::new::<degree>(0.0),
        Date::MIN,
    ) {
        Err(WmmError::DateOutsideOfValidityRange { min_date, max_date }) => (min_date, max_date),
        // Not reachable with the bundled models; fall back to the documented
        // range of WMM2020 + WMM2025.
        _ => (
            Date::from_calendar_date(2020, Month::January, 1).unwrap_or(Date::MIN),
            Date::from_calendar_date(2029, Month::December, 31).unwrap_or(Date::MAX),
        ),
    }
}

/// The date a decimal year falls on, as the WMM test tables use them
/// (`2027.5` is 2027 plus half of its 365 days: day 183.5, rounded to
/// 2027-07-03). Time within the day is dropped; the model changes by at most
/// a few nT per day.
pub fn decimal_year_to_date(year: f64) -> Result<Date, GeomagError> {
    if !year.is_finite() || year.abs() > 9999.0 {
        return Err(GeomagError::DecimalYear(year));
    }
    let whole = year.floor();
    // |year| <= 9999, so the cast is exact.
    let y = whole as i32;
    let days = f64::from(time::util::days_in_year(y));
    let day0 = ((year - whole) * days).round();
    // day0 is in [0, days]; `days` (a full year) rolls into the next year.
    let date = Date::from_ordinal_date(y, 1).map_err(|_| GeomagError::DecimalYear(year))?;
    date.checked_add(time::Duration::days(day0 as i64))
        .ok_or(GeomagError::DecimalYear(year))
}

/// The decimal year of a date's start (`2025-01-01` is `2025.0`).
pub fn date_to_decimal_year(date: Date) -> f64 {
    let days = f64::from(time::util::days_in_year(date.year()));
    f64::from(date.year()) + f64::from(date.ordinal() - 1) / days
}

#[cfg(test)]
mod tests {
    use super::*;

    fn date(y: i32, m: Month, d: u8) -> Date {
        match Date::from_calendar_date(y, m, d) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn decimal_years() {
        assert_eq!(
            decimal_year_to_date(2025.0),
            Ok(date(2025, Month::January, 1))
        );
        assert_eq!(decimal_year_to_date(2027.5), Ok(date(2027, Month::July, 3)));
        // 2028 is a leap year: 0.5 * 366 = 183 days after January 1.
        assert_eq!(decimal_year_to_date(2028.5), Ok(date(2028, Month::July, 2)));
        assert_eq!(
            decimal_year_to_date(2025.9999),
            Ok(date(2026, Month::January, 1))
        );
        assert!(decimal_year_to_date(f64::NAN).is_err());
        assert_eq!(date_to_decimal_year(date(2025, Month::January, 1)), 2025.0);
        assert_eq!(date_to_decimal_year(date(2028, Month::July, 2)), 2028.5);
    }

    #[test]
    fn validity_is_wmm2020_plus_wmm2025() {
        assert_eq!(
            validity_range(),
            (
                date(2020, Month::January, 1),
                date(2029, Month::December, 31)
            )
        );
    }

    #[test]
    fn errors_say_what_and_the_valid_range() {
        let e = field_at(52.0, 5.0, 0.0, date(2030, Month::January, 1));
        assert_eq!(
            e.map_err(|e| e.to_string()),
            Err("date 2030-01-01 is outside the World Magnetic Model's validity (2020-01-01 to 2029-12-31); a newer compassd carries the next model".to_string())
        );
        assert!(matches!(
            field_at(52.0, 5.0, 0.0, date(2019, Month::December, 31)),
            Err(GeomagError::DateOutOfRange { .. })
        ));
        let d = date(2026, Month::June, 1);
        assert_eq!(
            field_at(90.5, 0.0, 0.0, d),
            Err(GeomagError::Latitude(90.5))
        );
        assert_eq!(
            field_at(90.5, 0.0, 0.0, d).map_err(|e| e.to_string()),
            Err("latitude 90.5 deg is outside [-90, 90]".to_string())
        );
        assert!(matches!(
            field_at(f64::NAN, 0.0, 0.0, d),
            Err(GeomagError::Latitude(_))
        ));
        assert_eq!(
            field_at(0.0, 360.5, 0.0, d),
            Err(GeomagError::Longitude(360.5))
        );
        assert_eq!(
            field_at(0.0, -180.5, 0.0, d),
            Err(GeomagError::Longitude(-180.5))
        );
        assert_eq!(
            field_at(0.0, 0.0, 900.0, d).map_err(|e| e.to_string()),
            Err("altitude 900 km is outside the World Magnetic Model's range [-1, 850] km above the WGS 84 ellipsoid".to_string())
        );
        assert!(field_at(0.0, 0.0, -1.0, d).is_ok());
        assert!(field_at(-90.0, 0.0, 850.0, d).is_ok());
    }

    #[test]
    fn east_longitudes_above_180_wrap() {
        let d = date(2025, Month::January, 1);
        let (a, b) = match (
            field_at(-80.0, 240.0, 0.0, d),
            field_at(-80.0, -120.0, 0.0, d),
        ) {
            (Ok(a), Ok(b)) => (a, b),
            other => panic!("{other:?}"),
        };
        assert_eq!(a, b);
    }

    #[test]
    fn consistent_components_and_zones() {
        let d = date(2025, Month::January, 1);
        // WMM2025 TR Table 6, 2025.0, 0 km, 80 N 0 E: D 1.28, I 83.21, H 6523.2 nT.
        let f = match field_at(80.0, 0.0, 0.0, d) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        assert!((f.declination_deg - 1.28).abs() < 0.01, "{f:?}");
        assert!((f.horizontal_ut - 6.5232).abs() < 0.001, "{f:?}");
        // The crate works in f32: 55 uT carries about 4e-6 uT of rounding.
        assert!((f.horizontal_ut.hypot(f.down_ut) - f.total_ut).abs() < 1e-5);
        assert!((f.north_ut.hypot(f.east_ut) - f.horizontal_ut).abs() < 1e-5);
        assert!((f.east_ut.atan2(f.north_ut).to_degrees() - f.declination_deg).abs() < 1e-4);
        assert_eq!(f.model_epoch_year, 2025);
        // H of 6.5 uT is above the 6 uT caution limit.
        assert_eq!(f.pole_zone, None);
        // Inclination sigma is WMM2025's global 0.20 deg.
        assert!((f.inclination_sigma_deg - 0.20).abs() < 1e-6);
        // Declination sigma = sqrt(0.26^2 + (5417 nT deg / H)^2).
        let expect = (0.26f64.powi(2) + (5417.0 / 6523.2f64).powi(2)).sqrt();
        assert!((f.declination_sigma_deg - expect).abs() < 1e-3, "{f:?}");
        let old = match field_at(80.0, 0.0, 0.0, date(2024, Month::December, 31)) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(old.model_epoch_year, 2020);
        // At the north magnetic dip pole (WMM2025 TR Table 4 for 2025.0:
        // 85.762 N, 139.298 E) H collapses: blackout, sigma clamped to 180.
        let pole = match field_at(85.762, 139.298, 0.0, d) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(pole.pole_zone, Some(PoleZone::Blackout), "{pole:?}");
        assert_eq!(pole.declination_sigma_deg, 180.0);
        assert!(pole.horizontal_ut < 0.05, "{pole:?}");
        // South of the caution band at 70 S, 135 E (the crate's own case).
        let caution = match field_at(-70.0, 135.0, 0.1, date(2023, Month::January, 15)) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(caution.pole_zone, Some(PoleZone::Caution), "{caution:?}");
    }
}
