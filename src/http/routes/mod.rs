//! One module per resource.

pub mod health;
pub mod imports;
pub mod places;
pub mod queries;
