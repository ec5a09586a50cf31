//! Places near each other: a grid over the places' positions, so that the re-ranker can ask
//! how well a candidate's neighbours match too.
//!
//! A traversal stores places every few metres, and a query's true position lies between some
//! of them: where the query was taken, several neighbouring places match, while a place that
//! matches by accident usually stands alone. The grid's cells are `radius` metres wide on a
//! local equirectangular projection, so the places within `radius` of a point lie in the 3×3
//! cells around it; each is then checked by great-circle distance.

use std::collections::HashMap;

use crate::geo::Location;
use crate::geo::haversine_m;

/// Metres per degree of latitude (mean Earth radius).
const M_PER_DEG: f64 = crate::geo::EARTH_RADIUS_M * std::f64::consts::PI / 180.0;

/// Slots by grid cell.
#[derive(Debug, Clone, Default)]
pub struct SpatialGrid {
    radius_m: f64,
    cells: HashMap<(i64, i64), Vec<u32>>,
}

impl SpatialGrid {
    /// A grid for neighbourhoods of `radius_m` (≤ 0 keeps none: nothing has neighbours).
    pub fn new(radius_m: f64) -> Self {
        Self {
            radius_m,
            cells: HashMap::new(),
        }
    }

    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }

    fn cell(&self, at: Location) -> Option<(i64, i64)> {
        if !(self.radius_m > 0.0 && at.is_valid()) {
            return None;
        }
        let y = at.lat * M_PER_DEG / self.radius_m;
        let x = at.lon * at.lat.to_radians().cos() * M_PER_DEG / self.radius_m;
        Some((x.floor() as i64, y.floor() as i64))
    }

    pub fn insert(&mut self, slot: usize, at: Location) {
        if let Some(cell) = self.cell(at) {
            self.cells.entry(cell).or_default().push(slot as u32);
        }
    }

    /// Every slot within `radius_m` of `at` for which `keep` holds (the caller's position
    /// table and liveness), `exclude` left out, in ascending slot order.
    pub fn within(
        &self,
        at: Location,
        exclude: usize,
        location: impl Fn(usize) -> Option<Location>,
    ) -> Vec<usize> {
        let Some((cx, cy)) = self.cell(at) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                let Some(slots) = self.cells.get(&(cx + dx, cy + dy)) else {
                    continue;
                };
                for &slot in slots {
                    let slot = slot as usize;
                    if slot == exclude {
                        continue;
                    }
                    if location(slot).is_some_and(|l| haversine_m(at, l) <= self.radius_m) {
                        out.push(slot);
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// A grid holding only the slots of `keep`, renumbered `0..keep.len()` in that order.
    pub fn compacted(&self, keep: &[usize], location: impl Fn(usize) -> Location) -> Self {
        let mut out = Self::new(self.radius_m);
        for (new_slot, &old) in keep.iter().enumerate() {
            out.insert(new_slot, location(old));
        }
        out
    }

    pub fn bytes(&self) -> usize {
        self.cells.values().map(|v| v.len() * 4 + 48).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_exactly_the_places_within_the_radius() {
        // A street: a place every 11 m northwards, and one across the antimeridian.
        let step = 11.0 / M_PER_DEG;
        let places: Vec<Location> = (0..20)
            .map(|i| Location {
                lat: 40.0 + i as f64 * step,
                lon: -74.0,
            })
            .chain([Location {
                lat: 0.0,
                lon: 179.9999,
            }])
            .collect();
        let mut grid = SpatialGrid::new(25.0);
        for (slot, &at) in places.iter().enumerate() {
            grid.insert(slot, at);
        }
        let loc = |s: usize| places.get(s).copied();
        for (slot, &at) in places.iter().enumerate() {
            let brute: Vec<usize> = (0..places.len())
                .filter(|&o| o != slot && haversine_m(at, places[o]) <= 25.0)
                .collect();
            assert_eq!(grid.within(at, slot, loc), brute, "{slot}");
        }
        assert_eq!(grid.within(places[5], 5, loc), vec![3, 4, 6, 7]);
        // Removed places are the caller's to leave out.
        assert_eq!(
            grid.within(places[5], 5, |s| (s != 4).then(|| places[s])),
            vec![3, 6, 7]
        );
        let none = SpatialGrid::new(0.0);
        assert!(none.within(places[5], 5, loc).is_empty());
        let compact = grid.compacted(&[4, 5, 6], |s| places[s]);
        let kept = [places[4], places[5], places[6]];
        assert_eq!(
            compact.within(kept[1], 1, |s| kept.get(s).copied()),
            vec![0, 2]
        );
    }
}
