//! dhm-data
