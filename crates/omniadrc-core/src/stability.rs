//! Module `stability` (being written).
