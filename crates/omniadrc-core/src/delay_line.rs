//! Module `delay_line` (being written).
