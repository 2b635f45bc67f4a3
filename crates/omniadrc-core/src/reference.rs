//! Module `reference` (being written).
