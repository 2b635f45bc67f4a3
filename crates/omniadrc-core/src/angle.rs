//! Module `angle` (being written).
