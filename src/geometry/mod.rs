//! Track geometry: chainage, versines, irregularity indicators (paper section 3).
pub mod chainage;
pub mod design;
pub mod irregularity;
pub mod versine;
