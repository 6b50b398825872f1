//! Trolley survey simulator with known truth.
