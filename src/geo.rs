//! Great-circle distances: localisation radii, geographic filters, neighbouring places.

use serde::{Deserialize, Serialize};

/// A WGS84 coordinate, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Location {
    pub lat: f64,
    pub lon: f64,
}

impl Location {
    /// Is this a valid WGS84 coordinate?
    pub fn is_valid(&self) -> bool {
        self.lat.is_finite()
            && self.lon.is_finite()
            && (-90.0..=90.0).contains(&self.lat)
            && (-180.0..=180.0).contains(&self.lon)
    }
}

/// Mean Earth radius (IUGG), metres.
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Haversine distance in metres between two WGS84 coordinates.
pub fn haversine_m(a: Location, b: Location) -> f64 {
    let (la1, la2) = (a.lat.to_radians(), b.lat.to_radians());
    let dlat = la2 - la1;
    let dlon = (b.lon - a.lon).to_radians();
    let h = (dlat / 2.0).sin().powi(2) + la1.cos() * la2.cos() * (dlon / 2.0).sin().powi(2);
    2.0 * EARTH_RADIUS_M * h.sqrt().min(1.0).asin()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_distances() {
        let a = Location { lat: 0.0, lon: 0.0 };
        let b = Location { lat: 0.0, lon: 1.0 };
        // One degree of longitude on the equator: 2πR/360.
        let expected = 2.0 * std::f64::consts::PI * EARTH_RADIUS_M / 360.0;
        assert!((haversine_m(a, b) - expected).abs() < 1e-6);
        assert_eq!(haversine_m(a, a), 0.0);
        // Two Street360Loc neighbours, about 11 m apart along a street.
        let p = Location {
            lat: 28.71302138,
            lon: -81.380247,
        };
        let q = Location {
            lat: 28.71302239,
            lon: -81.380139,
        };
        let d = haversine_m(p, q);
        assert!((10.0..12.0).contains(&d), "{d}");
    }
}
