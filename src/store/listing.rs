//! Listing places: by traversal, around a point, in pages.
//!
//! Pages are ordered by id and the cursor is the last id of the previous page, so pages
//! neither skip nor repeat places while others are inserted or deleted. A radius filter is a
//! bounding box in SQL (served by the `(lat, lon)` index) and the exact haversine distance
//! in Rust; the cursor advances over what SQL returned, so a page that the Rust filter
//! thins out is refilled from further rows rather than returned short.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::{Store, StoreError, dispatch};
use crate::geo::EARTH_RADIUS_M;
use crate::geo::Location;

/// Which places to list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaceFilter {
    pub traversal: Option<String>,
    /// Centre `(lat, lon)` of a radius filter; needs `radius_m`.
    pub near: Option<(f64, f64)>,
    /// Inclusive great-circle radius around `near`, metres.
    pub radius_m: Option<f64>,
    /// Page size, at least 1.
    pub limit: u32,
    /// `next_cursor` of the previous page.
    pub cursor: Option<i64>,
}

/// A place without its graph and frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaceSummary {
    pub id: i64,
    pub traversal: String,
    pub key: String,
    pub lat: f64,
    pub lon: f64,
    pub nodes: i64,
    pub edges: i64,
    pub updated_at: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlacePage {
    pub places: Vec<PlaceSummary>,
    /// Pass as `cursor` for the next page; `None` on the last page.
    pub next_cursor: Option<i64>,
}

/// Rows fetched per round trip when the radius filter may discard some.
pub(super) const SCAN_BATCH: i64 = 512;

pub(super) type SummaryRow = (i64, String, String, f64, f64, i64, i64, i64);

impl Store {
    pub async fn list_places(&self, filter: &PlaceFilter) -> Result<PlacePage, StoreError> {
        dispatch!(self, list_places(filter))
    }
}

/// The validated `(centre, radius)` of the filter, if it has one.
pub(super) fn radius_filter(filter: &PlaceFilter) -> Result<Option<(Location, f64)>, StoreError> {
    match (filter.near, filter.radius_m) {
        (None, None) => Ok(None),
        (Some((lat, lon)), Some(r)) => {
            let centre = Location { lat, lon };
            if !centre.is_valid() {
                return Err(StoreError::Invalid(format!(
                    "invalid centre ({lat}, {lon})"
                )));
            }
            if !(r.is_finite() && r >= 0.0) {
                return Err(StoreError::Invalid(format!("invalid radius {r}")));
            }
            Ok(Some((centre, r)))
        }
        _ => Err(StoreError::Invalid(
            "near and radius_m must be given together".into(),
        )),
    }
}

/// A lat/lon box containing every point within a great-circle radius (Matuschek's method),
/// slightly enlarged so rounding never excludes a point the exact distance would include.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct BoundingBox {
    pub(super) lat_min: f64,
    pub(super) lat_max: f64,
    /// `None` when the circle covers a pole (all longitudes); otherwise `(lo, hi)`, read as
    /// `lon >= lo OR lon <= hi` when `wraps` (the circle crosses the antimeridian).
    pub(super) lon: Option<(f64, f64)>,
    wraps: bool,
}

impl BoundingBox {
    /// The page's statement. Binds, in order: cursor, [traversal], [lat_min, lat_max, [lon
    /// bounds]], batch size.
    pub(super) fn select_sql(by_traversal: bool, bbox: Option<&BoundingBox>) -> String {
        let mut n = 1;
        let mut next = || {
            n += 1;
            format!("${n}")
        };
        let mut sql = String::from(
            "SELECT id, traversal, key, lat, lon, node_count, edge_count, updated_at \
             FROM places WHERE id > $1",
        );
        if by_traversal {
            sql.push_str(&format!(" AND traversal = {}", next()));
        }
        if let Some(bbox) = bbox {
            sql.push_str(&format!(" AND lat BETWEEN {} AND {}", next(), next()));
            match bbox.lon {
                Some(_) if bbox.wraps => {
                    sql.push_str(&format!(" AND (lon >= {} OR lon <= {})", next(), next()));
                }
                Some(_) => sql.push_str(&format!(" AND lon BETWEEN {} AND {}", next(), next())),
                None => {}
            }
        }
        sql.push_str(&format!(" ORDER BY id LIMIT {}", next()));
        sql
    }

    pub(super) fn around(centre: Location, radius_m: f64) -> Self {
        const MARGIN: f64 = 1.0 + 1e-6;
        const SLACK_DEG: f64 = 1e-9;
        let angle = radius_m / EARTH_RADIUS_M * MARGIN;
        let dlat = angle.to_degrees() + SLACK_DEG;
        let (lat_min, lat_max) = (centre.lat - dlat, centre.lat + dlat);
        if angle >= PI / 2.0 || lat_min <= -90.0 || lat_max >= 90.0 {
            return BoundingBox {
                lat_min: lat_min.max(-90.0),
                lat_max: lat_max.min(90.0),
                lon: None,
                wraps: false,
            };
        }
        let ratio = (angle.sin() / centre.lat.to_radians().cos()).min(1.0);
        let dlon = ratio.asin().to_degrees() + SLACK_DEG;
        let (lo, hi) = (centre.lon - dlon, centre.lon + dlon);
        let (lon, wraps) = if lo < -180.0 {
            ((lo + 360.0, hi), true)
        } else if hi > 180.0 {
            ((lo, hi - 360.0), true)
        } else {
            ((lo, hi), false)
        };
        BoundingBox {
            lat_min,
            lat_max,
            lon: Some(lon),
            wraps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loc(lat: f64, lon: f64) -> Location {
        Location { lat, lon }
    }

    fn contains(b: &BoundingBox, p: Location) -> bool {
        let lat_ok = p.lat >= b.lat_min && p.lat <= b.lat_max;
        let lon_ok = match b.lon {
            None => true,
            Some((lo, hi)) if b.wraps => p.lon >= lo || p.lon <= hi,
            Some((lo, hi)) => p.lon >= lo && p.lon <= hi,
        };
        lat_ok && lon_ok
    }

    #[test]
    fn box_contains_every_point_on_the_circle() {
        for centre in [
            loc(0.0, 0.0),
            loc(47.37, 8.54),
            loc(-33.9, 151.2),
            loc(71.0, 179.99),
        ] {
            for radius in [1.0, 150.0, 5_000.0, 400_000.0] {
                let b = BoundingBox::around(centre, radius);
                // Walk the circle: points at exactly `radius` by bearing.
                for step in 0..360 {
                    let bearing = f64::from(step).to_radians();
                    let d = radius / EARTH_RADIUS_M;
                    let (la, lo) = (centre.lat.to_radians(), centre.lon.to_radians());
                    let lat2 = (la.sin() * d.cos() + la.cos() * d.sin() * bearing.cos()).asin();
                    let lon2 = lo
                        + (bearing.sin() * d.sin() * la.cos())
                            .atan2(d.cos() - la.sin() * lat2.sin());
                    let mut lon2 = lon2.to_degrees();
                    if lon2 > 180.0 {
                        lon2 -= 360.0;
                    }
                    if lon2 < -180.0 {
                        lon2 += 360.0;
                    }
                    let p = loc(lat2.to_degrees(), lon2);
                    assert!(
                        contains(&b, p),
                        "{centre:?} r={radius} missed {p:?} in {b:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn box_wraps_at_the_antimeridian_and_opens_at_poles() {
        let b = BoundingBox::around(loc(10.0, 179.999), 10_000.0);
        assert!(b.wraps);
        assert!(contains(&b, loc(10.0, -179.99)));
        assert!(!contains(&b, loc(10.0, 0.0)));
        let p = BoundingBox::around(loc(89.99, 0.0), 10_000.0);
        assert_eq!(p.lon, None);
    }

    #[test]
    fn the_page_statement_numbers_its_parameters_in_bind_order() {
        let wrapping = BoundingBox::around(loc(10.0, 179.999), 10_000.0);
        assert_eq!(
            BoundingBox::select_sql(true, Some(&wrapping)),
            "SELECT id, traversal, key, lat, lon, node_count, edge_count, updated_at \
             FROM places WHERE id > $1 AND traversal = $2 AND lat BETWEEN $3 AND $4 \
             AND (lon >= $5 OR lon <= $6) ORDER BY id LIMIT $7"
        );
        assert!(
            BoundingBox::select_sql(false, None).ends_with("WHERE id > $1 ORDER BY id LIMIT $2")
        );
    }

    #[test]
    fn radius_needs_a_centre() {
        let f = PlaceFilter {
            traversal: None,
            near: None,
            radius_m: Some(5.0),
            limit: 10,
            cursor: None,
        };
        assert!(matches!(radius_filter(&f), Err(StoreError::Invalid(_))));
    }
}
