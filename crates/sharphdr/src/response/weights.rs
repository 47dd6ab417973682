//! Weighting functions of codes.
