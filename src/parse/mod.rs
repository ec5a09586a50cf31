//! Text → scene graph (to be written).
