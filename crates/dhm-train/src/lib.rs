//! dhm-train
