//! Graph statistics (to be written).
