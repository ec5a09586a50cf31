//! Shortest-path graph kernel (to be written).
