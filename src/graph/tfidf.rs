//! scikit-learn-compatible TF-IDF (to be written).
