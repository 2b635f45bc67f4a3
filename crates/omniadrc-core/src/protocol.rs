//! Module `protocol` (being written).
