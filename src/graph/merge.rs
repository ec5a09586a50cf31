//! Frames → place graph (to be written).
