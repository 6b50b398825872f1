//! Track geometry: chainage, versines, irregularity indicators (paper section 3).
pub mod versine;
