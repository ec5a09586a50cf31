//! Optional geographic prior: restrict a search to a radius around a position, or add a
//! distance-weighted bonus that stays a visible, separate part of the score.

use serde::{Deserialize, Serialize};

use crate::geo::Location;
use crate::geo::haversine_m;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum GeoMode {
    /// Only places within `radius_m` (inclusive) are returned.
    #[default]
    Restrict,
    /// Every place is returned; `weight · exp(−½ (d / radius_m)²)` is added to its score.
    Weight,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GeoPrior {
    pub lat: f64,
    pub lon: f64,
    pub radius_m: f64,
    #[serde(default)]
    pub mode: GeoMode,
    /// Weight of the bonus in `weight` mode.
    #[serde(default = "default_weight")]
    pub weight: f64,
}

fn default_weight() -> f64 {
    0.1
}

/// The prior's effect on one place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct GeoEvidence {
    pub distance_m: f64,
    /// `exp(−½ (d / radius_m)²)`, in (0, 1].
    pub prior: f64,
    /// What was added to the score (0 in restrict mode).
    pub part: f64,
}

impl GeoPrior {
    pub fn validate(&self) -> Result<(), String> {
        let position = Location {
            lat: self.lat,
            lon: self.lon,
        };
        if !position.is_valid() {
            return Err(format!(
                "geo: ({}, {}) is not a valid latitude/longitude",
                self.lat, self.lon
            ));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err(format!(
                "geo.radius_m must be positive, got {}",
                self.radius_m
            ));
        }
        if !(self.weight.is_finite() && (0.0..=1.0).contains(&self.weight)) {
            return Err(format!(
                "geo.weight must be within [0, 1], got {}",
                self.weight
            ));
        }
        Ok(())
    }

    pub fn restricts(&self) -> bool {
        self.mode == GeoMode::Restrict
    }

    /// The distance to `location` if the prior admits it.
    pub fn admits(&self, location: Location) -> Option<f64> {
        let d = haversine_m(
            Location {
                lat: self.lat,
                lon: self.lon,
            },
            location,
        );
        match self.mode {
            GeoMode::Restrict => (d <= self.radius_m).then_some(d),
            GeoMode::Weight => Some(d),
        }
    }

    pub fn evidence(&self, distance_m: f64) -> Option<GeoEvidence> {
        let prior = (-0.5 * (distance_m / self.radius_m).powi(2)).exp();
        let part = match self.mode {
            GeoMode::Restrict => 0.0,
            GeoMode::Weight => self.weight * prior,
        };
        Some(GeoEvidence {
            distance_m,
            prior,
            part,
        })
    }
}
