//! Module `predictor` (being written).
