//! Relative spatial accuracy metrics over distance (paper section 2).
